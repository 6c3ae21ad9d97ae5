"""Benchmark dispatcher: ``python benchmarks/run.py NAME [--json] [ARGS...]``.

Runs ``benchmarks/bench_<NAME>.py``'s ``run(args) -> dict`` (``args`` are the remaining command-line
words, e.g. ``--seeds 0 1 2``), prints the figures as a table and, with ``--json``, one JSON object
as the last line of standard output. Benchmarks are never collected by pytest.

``python benchmarks/run.py --list`` names the available benchmarks.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _available() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    rows: list[tuple[str, object]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _flatten(v, key + ".")
        else:
            rows.append((key, v))
    return rows


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and len(v) > 8:
        return f"[{len(v)} values]"
    return str(v)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "--list"):
        print(__doc__)
        print("available:", " ".join(_available()))
        return 0
    name, rest = argv[0], argv[1:]
    as_json = "--json" in rest
    rest = [a for a in rest if a != "--json"]
    path = HERE / f"bench_{name}.py"
    if not path.is_file():
        print(f"error: no benchmark '{name}'; available: {' '.join(_available())}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE.parent))
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    t0 = time.perf_counter()
    result = module.run(rest)
    result = {"benchmark": name, **result, "wall_seconds": round(time.perf_counter() - t0, 3)}
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"benchmark {name}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for k, v in _flatten(result):
        table.add_row(k, _fmt(v))
    Console(stderr=as_json).print(table)
    if as_json:
        print(json.dumps(result, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

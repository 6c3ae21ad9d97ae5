"""Write the JSON Schemas of the pipeline files (docs/schemas/) and the file-format tables of
docs/architecture.md from the models of ``leafprobe.artifacts``.

Run after changing a model: ``.venv/bin/python scripts/generate_schemas.py``;
``tests/test_artifacts_docs.py`` fails while either is stale.
"""

from __future__ import annotations

import sys
from pathlib import Path

from leafprobe.artifacts import replace_tables, schema_files

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    out = ROOT / "docs" / "schemas"
    out.mkdir(parents=True, exist_ok=True)
    wanted = schema_files()
    for stale in set(p.name for p in out.glob("*.schema.json")) - set(wanted):
        (out / stale).unlink()
    for name, text in wanted.items():
        (out / name).write_text(text, encoding="utf-8")
    doc = ROOT / "docs" / "architecture.md"
    doc.write_text(replace_tables(doc.read_text(encoding="utf-8")), encoding="utf-8")
    sys.stdout.write(f"wrote {len(wanted)} schemas to {out} and the tables of {doc}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

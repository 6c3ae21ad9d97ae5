"""Fuzz every command with mangled scan files and configuration (hypothesis, derandomized).

A small simulated scan is taken through every stage once. Each example copies it, mangles one
input a user or an attacker controls (``files.json``, the scan, fileset or file metadata,
``plan.json``, ``leaves.json``, the TOML configuration) and runs one command through typer's
CliRunner. Every case must end with exit code 0, or exit code 2 and one ``error:`` line; never a
traceback, and nothing outside the scan may change (a victim file beside the database, and the
database's other contents).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.fluorescence import analyze
from leafprobe.artifacts import read_plan
from leafprobe.perception import reconstruct
from leafprobe.perception._segment import segment
from leafprobe.planning import plan
from leafprobe.acquisition import run_probe
from leafprobe.store import open_scan
from leafprobe.testing import make_test_scan

QUARTER = {"width": 410, "height": 308, "fx": 325.0, "fy": 325.0, "cx": 204.625, "cy": 153.625}
#: Quarter-resolution images and 3 mm voxels, so that a stage that gets valid input runs in seconds.
CFG = Config.model_validate({"rig": {"intrinsics": QUARTER}, "probe": {"locations": 1, "settle_s": 0.0},
                             "reconstruct": {"voxel_mm": 3.0}, "segment": {"hdbscan_max_points": 1000}})
TOML = ("[rig.intrinsics]\n" + "".join(f"{k} = {v}\n" for k, v in QUARTER.items())
        + "[probe]\nlocations = 1\nsettle_s = 0.0\n[reconstruct]\nvoxel_mm = 3.0\n"
        + "[segment]\nhdbscan_max_points = 1000\n")

TARGETS = {
    "files.json": "files.json",
    "scan metadata": "metadata/metadata.json",
    "fileset metadata": "metadata/images.json",
    "file metadata": "metadata/images/00000_rgb.json",
    "plan.json": "plan/plan.json",
    "leaves.json": "leaves/leaves.json",
    "trace": "measurements/{trace}.json",
    "config": "../../cfg.toml",
}
COMMANDS = ["ls", "import", "reconstruct", "segment", "plan", "probe", "analyze", "evaluate", "config"]

#: Values a mangled JSON document gets at a random place.
BAD_VALUES = [None, 0, -1, 1e308, math.nan, math.inf, "x", "", "../../../victim.txt", "/etc/passwd", [], {},
              True, [[[[[]]]]], 2 ** 70, {"id": "../x"}]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A simulated scan through every stage (8 views at quarter resolution)."""
    root = tmp_path_factory.mktemp("fuzz")
    path = make_test_scan(root, "pilea", 0, views=8, scale=0.25)
    scan = open_scan(path)
    reconstruct(scan, CFG, rig_from="scan")
    segment(scan, CFG)
    plan(scan, CFG, leaves_from="ground_truth")
    leaf = read_plan(scan).targets[0].leaf_id
    run_probe(path, CFG, leaves=[leaf])
    analyze(scan, CFG)
    trace = next(f for f in scan.get_fileset("measurements").list_files() if "_loc" in f)
    return path, leaf, trace


def _walk(doc):
    """All (container, key) places of a JSON document."""
    places = []

    def go(node):
        if isinstance(node, dict):
            for k in node:
                places.append((node, k))
                go(node[k])
        elif isinstance(node, list):
            for i in range(len(node)):
                places.append((node, i))
                go(node[i])

    go(doc)
    return places


@st.composite
def mangling(draw):
    target = draw(st.sampled_from(sorted(TARGETS)))
    kind = draw(st.sampled_from(["value", "delete", "bytes", "truncate", "empty"]))
    return {
        "target": target,
        "kind": kind,
        "place": draw(st.integers(0, 10_000)),
        "value": draw(st.sampled_from(range(len(BAD_VALUES)))),
        "bytes": draw(st.binary(max_size=64)),
        "cut": draw(st.floats(0.0, 1.0)),
        "command": draw(st.sampled_from(COMMANDS)),
    }


def _mangle(path: Path, m: dict) -> None:
    if not path.exists():
        return
    data = path.read_bytes()
    if m["kind"] == "bytes":
        path.write_bytes(m["bytes"])
    elif m["kind"] == "truncate":
        path.write_bytes(data[: int(len(data) * m["cut"])])
    elif m["kind"] == "empty":
        path.write_bytes(b"")
    elif path.suffix == ".toml":
        lines = data.decode().splitlines()
        i = m["place"] % len(lines)
        if "=" in lines[i] and m["kind"] == "value":
            key = lines[i].split("=")[0]
            bad = ["nan", "inf", "-inf", '"x"', "-1", "1e999", "[1, 2]", "{a = 1}"][m["value"] % 8]
            lines[i] = f"{key}= {bad}"
        else:
            del lines[i]
        path.write_text("\n".join(lines) + "\n")
    else:
        doc = json.loads(data)
        places = _walk(doc)
        if not places:
            path.write_text(json.dumps(BAD_VALUES[m["value"]]))
            return
        node, key = places[m["place"] % len(places)]
        if m["kind"] == "delete":
            del node[key]
        else:
            node[key] = BAD_VALUES[m["value"]]
        path.write_text(json.dumps(doc))  # NaN and Infinity as the tokens Python's json reads back


def _digest(root: Path, skip: set[Path]) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        if any(p == s or s in p.parents for s in skip):
            continue
        out[str(p.relative_to(root))] = hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return out


def _args(cmd: str, scan: Path, cfg: Path, leaf: int, work: Path) -> list[str]:
    c = ["--config", str(cfg)]
    return {
        "ls": ["ls", str(scan.parent), "--json"],
        "import": ["import", str(scan), str(work / "db2" / "copy"), "--json"],
        "reconstruct": ["reconstruct", str(scan), "--json"] + c,
        "segment": ["segment", str(scan), "--json"] + c,
        "plan": ["plan", str(scan), "--leaves-from", "ground_truth", "--json"] + c,
        "probe": ["probe", str(scan), "--leaves", str(leaf), "--json"] + c,
        "analyze": ["analyze", str(scan), "--json"] + c,
        "evaluate": ["evaluate", str(scan), "--json"],
        "config": ["config", "show", "--json"] + c,
    }[cmd]


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(m=mangling())
@example(m={"target": "files.json", "kind": "value", "place": 1, "value": 8, "bytes": b"", "cut": 0.0, "command": "probe"})
@example(m={"target": "files.json", "kind": "delete", "place": 1, "value": 0, "bytes": b"", "cut": 0.0, "command": "ls"})
@example(m={"target": "plan.json", "kind": "value", "place": 40, "value": 4, "bytes": b"", "cut": 0.0, "command": "probe"})
@example(m={"target": "config", "kind": "value", "place": 1, "value": 1, "bytes": b"", "cut": 0.0, "command": "reconstruct"})
@example(m={"target": "leaves.json", "kind": "value", "place": 3, "value": 6, "bytes": b"", "cut": 0.0, "command": "plan"})
@example(m={"target": "scan metadata", "kind": "truncate", "place": 0, "value": 0, "bytes": b"", "cut": 0.5, "command": "reconstruct"})
@example(m={"target": "trace", "kind": "value", "place": 5, "value": 5, "bytes": b"", "cut": 0.0, "command": "analyze"})
@example(m={"target": "files.json", "kind": "value", "place": 3, "value": 9, "bytes": b"", "cut": 0.0, "command": "import"})
def test_mangled_inputs_never_crash_a_command(base, m):
    scan0, leaf, trace = base
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        shutil.copytree(scan0.parent, work / "a" / "db")
        scan = work / "a" / "db" / scan0.name
        (work / "a" / "cfg.toml").write_text(TOML)
        (work / "victim.txt").write_text("precious")
        target = scan / TARGETS[m["target"]].format(trace=trace)
        _mangle(target.resolve() if m["target"] == "config" else target, m)
        outside = _digest(work, skip={scan, work / "a" / "db" / ".locks", work / "db2"})
        r = CliRunner().invoke(app, _args(m["command"], scan, work / "a" / "cfg.toml", leaf, work))
        assert r.exit_code in (0, 2), (m, r.exit_code, r.output, r.exception)
        assert "Traceback" not in r.output, (m, r.output)
        if r.exit_code == 2:
            errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
            assert len(errors) == 1, (m, r.stderr)
        assert _digest(work, skip={scan, work / "a" / "db" / ".locks", work / "db2"}) == outside, m
        assert (work / "victim.txt").read_text() == "precious"

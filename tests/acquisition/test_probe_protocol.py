"""``leafprobe probe --protocol NAME|FILE.toml`` on the twin: every built-in protocol runs."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.fluorescence import load_protocol
from leafprobe.fluorescence._protocols import builtin_protocols
from leafprobe.planning import plan
from leafprobe.store import MEASUREMENTS, open_scan
from leafprobe.artifacts import read_plan
from leafprobe.testing import make_test_scan

CONFIG_TOML = """
[probe]
locations = 1
settle_s = 0.0
protocol = "stress"
[rig.intrinsics]
width = 410
height = 308
fx = 325.0
fy = 325.0
cx = 204.625
cy = 153.625
"""
runner = CliRunner()


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe-protocol")
    (root / "rig.toml").write_text(CONFIG_TOML)
    cfg = Config.model_validate({"probe": {"locations": 1}, "rig": {"intrinsics": {
        "width": 410, "height": 308, "fx": 325.0, "fy": 325.0, "cx": 204.625, "cy": 153.625}}})
    path = make_test_scan(root, "pilea", 0, views=8, scale=0.25)
    plan(open_scan(path), cfg, leaves_from="ground_truth")
    return path, root / "rig.toml"


def _probe(planned, tmp_path, *args):
    path, config = planned
    db = tmp_path / "db"
    shutil.copytree(path.parent, db)
    scan = db / path.name
    leaf = read_plan(open_scan(scan)).targets[0].leaf_id
    result = runner.invoke(app, ["probe", str(scan), "--leaves", str(leaf), "--config", str(config), "--json", *args])
    return result, open_scan(scan), leaf


@pytest.mark.parametrize("name", builtin_protocols())
def test_every_builtin_protocol_runs_on_the_rig(planned, tmp_path, name):
    result, scan, leaf = _probe(planned, tmp_path, "--protocol", name)
    assert result.exit_code == 0, result.output
    f = scan.get_fileset(MEASUREMENTS).get_file(f"leaf{leaf}_loc0")
    assert f.get_metadata()["protocol"] == name  # not the config's "stress"
    trace = json.loads(f.read_raw())
    assert len(trace["time_s"]) == sum(load_protocol(name).points())


def test_a_protocol_file_and_bad_values(planned, tmp_path):
    own = tmp_path / "quick.toml"
    own.write_text('name = "quick"\n[[phases]]\nname = "dark"\nkind = "dark"\nduration_s = 1.0\nactinic_umol = 0.0\n'
                   'rate_hz = 10.0\n[[phases]]\nname = "flash"\nkind = "flash"\nduration_s = 0.5\n'
                   'actinic_umol = 4000.0\nrate_hz = 50.0\n')
    load_protocol(own)  # the file is a valid protocol
    result, scan, leaf = _probe(planned, tmp_path, "--protocol", str(own))
    assert result.exit_code == 0, result.output
    assert scan.get_fileset(MEASUREMENTS).get_file(f"leaf{leaf}_loc0").get_metadata()["protocol"] == "quick"
    result, _, _ = _probe(planned, tmp_path / "b", "--protocol", "no-such-protocol")
    assert result.exit_code == 2 and "neither a built-in protocol" in result.output

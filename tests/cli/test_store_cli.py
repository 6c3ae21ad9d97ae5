"""`leafprobe import`, `ls` and `config show` through the CLI."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from leafprobe.cli import app

runner = CliRunner()


def _last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def test_import_then_ls(shared_data, tmp_path):
    db = tmp_path / "db"
    r = runner.invoke(app, ["import", str(shared_data / "romi-real_plant"), str(db / "real"), "--json"])
    assert r.exit_code == 0, r.output
    assert _last_json(r.stdout)["images"] == 60
    assert (db / "real" / "images" / "00000_rgb.jpg").is_file()
    r = runner.invoke(app, ["ls", str(db), "--json"])
    assert r.exit_code == 0, r.output
    scans = _last_json(r.stdout)["scans"]
    assert [s["id"] for s in scans] == ["real"] and scans[0]["stages"] == ["scan"]


def test_errors_are_one_line_without_traceback(shared_data, tmp_path):
    db = tmp_path / "db"
    runner.invoke(app, ["import", str(shared_data / "romi-real_plant"), str(db / "real")])
    r = runner.invoke(app, ["import", str(shared_data / "romi-real_plant"), str(db / "real")])
    assert r.exit_code == 2
    assert "already exists" in r.stderr and "Traceback" not in r.output
    assert len(r.stderr.strip().splitlines()) == 1
    r = runner.invoke(app, ["ls", str(tmp_path / "missing")])
    assert r.exit_code == 2 and "does not exist" in r.stderr


def test_config_show_json(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[scan]\nradius_m = 0.28\n")
    r = runner.invoke(app, ["config", "show", "--config", str(f), "--json"])
    assert r.exit_code == 0, r.output
    assert _last_json(r.stdout)["scan"]["radius_m"] == 0.28
    f.write_text("[scan]\nradius_mm = 3\n")
    r = runner.invoke(app, ["config", "show", "--config", str(f)])
    assert r.exit_code == 2 and "unknown key 'scan.radius_mm'" in r.stderr

"""``leafprobe scan`` through typer's CliRunner: files on disk, the --json line, clear errors."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.store import open_scan

runner = CliRunner()


def write_config(tmp_path):
    cfg = tmp_path / "small.toml"
    cfg.write_text("[rig.intrinsics]\nwidth = 410\nheight = 308\nfx = 325.0\nfy = 325.0\ncx = 204.5\ncy = 153.5\n")
    return cfg


def test_scan_json(tmp_path):
    cfg = write_config(tmp_path)
    out = tmp_path / "db" / "cheno-1"
    r = runner.invoke(app, ["scan", str(out), "--plant", "chenopodium", "--seed", "1", "--leaves", "6",
                            "--views", "4", "--config", str(cfg), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["views"] == 4 and info["plant"] == "chenopodium" and info["leaves"] == 6
    assert info["width"] == 410 and info["scan"] == str(out.absolute())
    scan = open_scan(out)
    assert scan.list_filesets() == ["ground_truth", "images"]
    assert len(list((out / "images").glob("*_rgb.jpg"))) == 4
    assert len(list((out / "ground_truth").glob("*_leafid.png"))) == 4
    assert (tmp_path / "db" / "romidb").is_file()
    md = scan.get_metadata("leafprobe")
    assert md["plant"] == {"kind": "chenopodium", "seed": 1, "leaves": 6}
    # a second run with the same id is refused and leaves the first untouched
    r = runner.invoke(app, ["scan", str(out), "--views", "2", "--config", str(cfg)])
    assert r.exit_code == 2
    assert "already exists" in r.output and "Traceback" not in r.output
    assert len(list((out / "images").glob("*_rgb.jpg"))) == 4


def test_unknown_plant_creates_nothing(tmp_path):
    r = runner.invoke(app, ["scan", str(tmp_path / "db" / "x"), "--plant", "rose"])
    assert r.exit_code == 2
    assert "unknown plant type 'rose'" in r.output and "pilea" in r.output
    assert not (tmp_path / "db").exists()


def test_bad_leaves_and_views(tmp_path):
    r = runner.invoke(app, ["scan", str(tmp_path / "db" / "x"), "--leaves", "99"])
    assert r.exit_code == 2 and "--leaves" in r.output
    r = runner.invoke(app, ["scan", str(tmp_path / "db" / "x"), "--views", "0"])
    assert r.exit_code == 2 and "--views" in r.output
    assert not (tmp_path / "db").exists()


def test_unwritable_db(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    cfg = write_config(tmp_path)
    r = runner.invoke(app, ["scan", str(blocker / "db" / "x"), "--views", "2", "--config", str(cfg)])
    assert r.exit_code == 2
    assert "cannot create database" in r.output and "writable" in r.output
    assert blocker.read_text() == "not a folder"


def test_failed_scan_is_removed(tmp_path):
    """A scan path outside the CNC workspace fails after the database exists: no scan is left."""
    cfg = tmp_path / "far.toml"
    cfg.write_text("[rig.intrinsics]\nwidth = 200\nheight = 150\nfx = 160.0\nfy = 160.0\ncx = 99.5\ncy = 74.5\n"
                   "[scan]\nradius_m = 0.5\n")
    (tmp_path / "db").mkdir()
    (tmp_path / "db" / "romidb").touch()
    r = runner.invoke(app, ["scan", str(tmp_path / "db" / "x"), "--views", "2", "--config", str(cfg)])
    assert r.exit_code == 2 and "outside the CNC workspace" in r.output
    assert sorted(p.name for p in (tmp_path / "db").iterdir() if not p.name.startswith(".")) == ["romidb"]

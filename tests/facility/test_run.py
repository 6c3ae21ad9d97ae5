"""``leafprobe run``: the stages of one scan in order, each skipped when up to date, decided from the
parameters and inputs its output was made from."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from leafprobe.artifacts import LeavesFile, read_leaves, write_leaves
from leafprobe.cli import app
from leafprobe.config import Config
from leafprobe.pipeline import run, stage_status
from leafprobe.store import open_scan
from leafprobe.testing import make_test_scan


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory):
    """A small simulated pilea (40 views at quarter resolution), reconstructed to the plan once."""
    path = make_test_scan(tmp_path_factory.mktemp("run"), "pilea", 1, views=40, scale=0.25)
    run(path, Config(), from_="reconstruct", to="plan")
    return path


def _statuses(result):
    return {r["stage"]: r["status"] for r in result["stages"]}


def test_a_second_run_skips_what_is_up_to_date(small_scan, tmp_path):
    path = tmp_path / "db" / small_scan.name
    shutil.copytree(small_scan.parent, tmp_path / "db")
    cfg = Config()
    assert {s: stage_status(open_scan(path), s, cfg) for s in ("reconstruct", "segment", "plan", "analyze")} == {
        "reconstruct": "up to date", "segment": "up to date", "plan": "up to date", "analyze": "missing"}
    again = run(path, cfg, from_="reconstruct", to="plan")
    assert _statuses(again) == {"reconstruct": "skipped", "segment": "skipped", "plan": "skipped"}
    forced = run(path, cfg, from_="segment", to="segment", force=True)
    assert _statuses(forced) == {"segment": "done"}


def test_a_changed_parameter_reruns_that_stage_and_what_depends_on_it(small_scan, tmp_path):
    shutil.copytree(small_scan.parent, tmp_path / "db")
    path = tmp_path / "db" / small_scan.name
    cfg = Config.model_validate({"segment": {"min_leaf_area_cm2": 8.0}})
    scan = open_scan(path)
    assert stage_status(scan, "reconstruct", cfg) == "up to date"
    assert stage_status(scan, "segment", cfg) == "stale"
    before = open_scan(path).get_fileset("leaves").get_file("leaves").read_raw()
    result = run(path, cfg, from_="reconstruct", to="plan")
    st = _statuses(result)
    assert st["reconstruct"] == "skipped" and st["segment"] == "done"
    after = open_scan(path).get_fileset("leaves").get_file("leaves").read_raw()
    # the plan was made from the old leaves: it runs again exactly when the leaves changed
    assert st["plan"] == ("done" if after != before else "skipped")


def test_an_output_rewritten_by_a_stand_alone_command_is_stale(small_scan, tmp_path):
    shutil.copytree(small_scan.parent, tmp_path / "db")
    path = tmp_path / "db" / small_scan.name
    cfg = Config()
    r = CliRunner().invoke(app, ["segment", str(path)])
    assert r.exit_code == 0, r.output
    leaves = read_leaves(open_scan(path))
    # the stand-alone command wrote the same leaves: the plan made from them is still up to date
    assert stage_status(open_scan(path), "plan", cfg) == "up to date"
    scan = open_scan(path)
    with scan.write_fileset("leaves") as w:  # another program rewrites the leaves
        write_leaves(w, LeavesFile(leaves=leaves.leaves[:1]))
    assert stage_status(open_scan(path), "segment", cfg) == "stale"
    assert stage_status(open_scan(path), "plan", cfg) == "stale"


def test_cli_run_json_and_bad_stage_names(small_scan, tmp_path):
    shutil.copytree(small_scan.parent, tmp_path / "db")
    path = tmp_path / "db" / small_scan.name
    runner = CliRunner()
    r = runner.invoke(app, ["run", str(path), "--from", "reconstruct", "--to", "plan", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert [s["stage"] for s in out["stages"]] == ["reconstruct", "segment", "plan"]
    assert set(out["seconds"]) == {"reconstruct", "segment", "plan"}
    for args, word in ((["--from", "carve"], "unknown stage"), (["--from", "plan", "--to", "segment"], "comes after")):
        r = runner.invoke(app, ["run", str(path), *args])
        assert r.exit_code == 2 and word in r.stderr and "Traceback" not in r.output
    r = runner.invoke(app, ["run", str(tmp_path / "db" / "nothing"), "--from", "segment"])
    assert r.exit_code == 2 and "leafprobe scan" in r.stderr

"""Whole-stage locks and the robot lock, with real processes.

A first ``leafprobe`` run is frozen with SIGSTOP as soon as its lock file names it (so the test
does not depend on how long the stage takes); a second run of the same stage must then fail at
once, exit 2 and name the holder (pid, host, since). The first run then continues and succeeds.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from leafprobe.acquisition._journal import read_events
from leafprobe.config import Config, RigConfig
from leafprobe.errors import ScanLockedError
from leafprobe.locks import rig_key, rig_lock
from leafprobe.planning import plan
from leafprobe.store import open_scan
from leafprobe.testing import make_test_scan

CLI = [sys.executable, "-c", "from leafprobe.cli import run; run()"]
QUARTER = {"rig": {"intrinsics": {"width": 410, "height": 308, "fx": 325.0, "fy": 325.0, "cx": 204.625,
                                  "cy": 153.625}}}


def _toml(data: dict, prefix: str = "") -> str:
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {json.dumps(v)}")
    out = (f"[{prefix}]\n" if prefix and lines else "") + "".join(line + "\n" for line in lines)
    for k, v in tables:
        out += _toml(v, f"{prefix}.{k}" if prefix else k)
    return out


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory):
    """8 views at quarter resolution, planned from the ground truth."""
    root = tmp_path_factory.mktemp("locks")
    path = make_test_scan(root, "pilea", 0, views=8, scale=0.25)
    cfg = Config.model_validate({**QUARTER, "probe": {"locations": 2, "settle_s": 0.0}})
    plan(open_scan(path), cfg, leaves_from="ground_truth")
    (root / "cfg.toml").write_text(_toml({**QUARTER, "probe": {"locations": 2, "settle_s": 0.0}}))
    return path, root / "cfg.toml"


@pytest.fixture
def scan_copy(small_scan, tmp_path):
    path, cfg = small_scan
    shutil.copytree(path.parent, tmp_path / "db")
    return tmp_path / "db" / path.name, cfg


def _frozen_holder(cmd: list[str], lock_file: Path, env: dict | None = None) -> subprocess.Popen:
    """Start ``cmd`` and SIGSTOP it as soon as ``lock_file`` names it as the holder."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            info = json.loads(lock_file.read_text() or "null")
        except (OSError, ValueError):
            info = None
        if info and info.get("pid") == proc.pid:
            proc.send_signal(signal.SIGSTOP)
            return proc
        if proc.poll() is not None:
            raise AssertionError(f"first run ended before taking its lock: {proc.communicate()}")
        time.sleep(0.01)
    proc.kill()
    raise AssertionError("first run never took its lock")


def _second_is_refused(cmd: list[str], holder: subprocess.Popen, env: dict | None = None) -> str:
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"pid {holder.pid} on host '{socket.gethostname()}' since 20" in err, err
    assert time.monotonic() - t0 < 60
    return err


def _finish(holder: subprocess.Popen) -> None:
    holder.send_signal(signal.SIGCONT)
    out, err = holder.communicate(timeout=300)
    assert holder.returncode == 0, err


@pytest.mark.slow
def test_two_reconstructs_on_one_scan(scan_copy):
    scan_path, cfg = scan_copy
    cmd = CLI + ["reconstruct", str(scan_path), "--json"]
    holder = _frozen_holder(cmd, scan_path.parent / ".locks" / f"{scan_path.name}.stage-reconstruct.lock")
    try:
        err = _second_is_refused(cmd, holder)
        assert "stage 'reconstruct' of scan" in err
        assert not open_scan(scan_path).has_fileset("pointcloud")  # the refused run wrote nothing
    finally:
        _finish(holder)
    scan = open_scan(scan_path)
    assert {"masks", "cameras", "pointcloud"} <= set(scan.list_filesets())


@pytest.mark.slow
def test_two_probes_on_one_scan(scan_copy):
    scan_path, cfg = scan_copy
    cmd = CLI + ["probe", str(scan_path), "--config", str(cfg), "--json"]
    holder = _frozen_holder(cmd, scan_path.parent / ".locks" / f"{scan_path.name}.stage-probe.lock")
    try:
        err = _second_is_refused(cmd, holder)
        assert "stage 'probe' of scan" in err
    finally:
        _finish(holder)
    events = read_events(open_scan(scan_path))
    sessions = {e["session"] for e in events}
    assert len(sessions) == 1  # only the first run drove the robot and wrote the journal
    assert events[0]["step"] == "session-start" and events[-1]["step"] == "session-end"


def test_stage_lock_in_process(scan_copy):
    scan_path, _ = scan_copy
    a, b = open_scan(scan_path), open_scan(scan_path)
    with a.stage_lock("segment"):
        with a.stage_lock("segment"):  # re-entrant within one object
            pass
        with pytest.raises(ScanLockedError, match=r"stage 'segment' .* held by pid \d+ on host .* since 20") as exc:
            with b.stage_lock("segment"):
                pass
        assert exc.value.holder["pid"] == os.getpid() and exc.value.holder["command"] == "segment"
        with b.stage_lock("plan"):  # other stages are independent
            pass
    with b.stage_lock("segment"):  # released
        pass


def test_rig_key():
    serial = RigConfig.model_validate({"cnc": {"backend": "serial", "port": "socket://127.0.0.1:5000"}})
    assert rig_key(serial) == "serial:socket://127.0.0.1:5000"
    rcom = RigConfig.model_validate({"cnc": {"backend": "rcom", "topic": "cnc", "registry": "10.0.0.2:10101"}})
    assert rig_key(rcom) == "rcom:10.0.0.2:10101/cnc"
    assert rig_key(RigConfig()) is None


def test_a_robot_driven_by_one_probe_is_refused_to_another(scan_copy, tmp_path, monkeypatch):
    """Two scans, one real robot (keyed by the CNC's port): the second probe fails before connecting."""
    scan_path, _ = scan_copy
    env = dict(os.environ, LEAFPROBE_STATE_DIR=str(tmp_path / "state"))
    port = "socket://127.0.0.1:9"  # nothing listens: the refused run must not even try to connect
    cfg = tmp_path / "rig.toml"
    cfg.write_text(_toml({**QUARTER, "rig": {**QUARTER["rig"], "cnc": {"backend": "serial", "port": port}}}))
    holder_src = textwrap.dedent(f"""
        import sys
        from leafprobe.config import RigConfig
        from leafprobe.locks import rig_lock
        with rig_lock(RigConfig.model_validate({{"cnc": {{"backend": "serial", "port": {port!r}}}}})):
            print("locked", flush=True)
            sys.stdin.readline()
    """)
    holder = subprocess.Popen([sys.executable, "-c", holder_src], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = subprocess.run(CLI + ["probe", str(scan_path), "--config", str(cfg)], capture_output=True, text=True,
                           env=env, timeout=120)
        assert r.returncode == 2, r.stderr
        assert f"the robot at serial:{port} is busy: held by pid {holder.pid}" in r.stderr
        assert read_events(open_scan(scan_path)) == []
    finally:
        holder.communicate("\n", timeout=20)
    monkeypatch.setenv("LEAFPROBE_STATE_DIR", str(tmp_path / "state"))
    with rig_lock(RigConfig.model_validate({"cnc": {"backend": "serial", "port": port}})) as key:
        assert key == f"serial:{port}"  # free again once the holder is gone


@pytest.mark.parametrize("stage_name", ["reconstruct", "segment", "plan", "analyze", "probe"])
def test_every_stage_runner_takes_its_lock(scan_copy, stage_name):
    """Each runner fails at once, before any work, while another run of its stage holds the lock."""
    from leafprobe.acquisition import probe
    from leafprobe.fluorescence import analyze
    from leafprobe.perception import reconstruct
    from leafprobe.perception._segment import segment

    scan_path, _ = scan_copy
    cfg = Config.model_validate(QUARTER)
    runners = {
        "reconstruct": lambda s: reconstruct(s, cfg, rig_from="scan"),
        "segment": lambda s: segment(s, cfg),
        "plan": lambda s: plan(s, cfg),
        "analyze": lambda s: analyze(s, cfg),
        "probe": lambda s: probe(s, None, kinematics=None, protocol=None),
    }
    before = (scan_path / "files.json").read_bytes()
    with open_scan(scan_path).stage_lock(stage_name):
        with pytest.raises(ScanLockedError, match=rf"stage '{stage_name}' of scan '{scan_path.name}' is busy"):
            runners[stage_name](open_scan(scan_path))
    assert (scan_path / "files.json").read_bytes() == before

"""``leafprobe node cnc --device socket://...`` in front of the byte-level fake grbl: the real grbl
driver behind the node, e-stop (feed hold, then reset) during a motion, and a device that
disappears (reported on every call) and comes back."""

from __future__ import annotations

import threading
import time

import pytest

from leafprobe.rcom import RcomClient, RcomError
from leafprobe.rcom._loop import parse_address
from leafprobe.rcom._process import start_nodes
from leafprobe.sim.firmware import FakeGrbl, ScaledClock, serve_firmware

SPEEDUP = 50.0  # the fake grbl's motion runs 50x faster than real time (homing ~1 s)


def _code(fn, *args, **kwargs) -> int:
    with pytest.raises(RcomError) as info:
        fn(*args, **kwargs)
    return info.value.code


def test_cnc_node_over_fake_grbl():
    grbl = FakeGrbl(clock=ScaledClock(SPEEDUP))
    server_cm = serve_firmware(grbl)
    server = server_cm.__enter__()
    url = server.url
    port = parse_address(url.removeprefix("socket://"))[1]
    try:
        with start_nodes(cnc=("--device", url), gimbal=None, timeout_s=60) as nodes:
            with RcomClient(topic="cnc", registry=nodes.registry, timeout_s=30) as c, \
                    RcomClient(topic="cnc", registry=nodes.registry, timeout_s=10) as side:
                assert _code(c.call, "cnc-moveto", {"x": 0.1}) == 2  # grbl needs $H first
                c.call("cnc-homing", timeout_s=60)
                c.call("cnc-moveto", {"x": 0.30, "y": 0.20, "z": -0.05, "speed": 1.0})
                assert c.call("cnc-get-position") == pytest.approx({"x": 0.30, "y": 0.20, "z": -0.05}, abs=1e-3)
                # refused by the node before a byte reaches grbl
                sent = len(grbl.received_lines)
                assert _code(c.call, "cnc-moveto", {"x": 0.9}) == -32602
                assert _code(c.call, "cnc-travel", {"path": [[0.3, 0.2, -0.05], [0.3, 0.2, 0.2]]}) == -32602
                assert len(grbl.received_lines) == sent
                assert c.call("cnc-get-position") == pytest.approx({"x": 0.30, "y": 0.20, "z": -0.05}, abs=1e-3)

                # e-stop during a slow motion (0.4 m at 1 mm/s, 8 s of wall time): answered at once,
                # the motion ends in an error
                outcome: dict = {}

                def slow_move() -> None:
                    try:
                        c.call("cnc-moveto", {"x": 0.30, "y": 0.60, "speed": 0.01})
                        outcome["result"] = "finished"
                    except RcomError as err:
                        outcome["result"] = err.code

                mover = threading.Thread(target=slow_move, daemon=True)
                mover.start()
                time.sleep(0.5)
                t0 = time.perf_counter()
                assert side.call("cnc-estop") == {"stopped": True}
                assert time.perf_counter() - t0 < 3.0
                mover.join(10)
                assert not mover.is_alive() and time.perf_counter() - t0 < 5.0  # did not run to the end
                assert outcome.get("result") != "finished"
                assert side.call("cnc-is-homed") == {"value": False}
                c.call("cnc-homing", timeout_s=60)
                assert c.call("cnc-is-homed") == {"value": True}

                # the controller disappears: every call says so, until it is back
                server_cm.__exit__(None, None, None)
                server_cm = None
                codes = [_code(c.call, m) for m in ("cnc-get-position", "cnc-get-position", "cnc-is-homed",
                                                    "cnc-homing")]
                assert codes[0] in (2, 3) and codes[1:] == [3, 3, 3]
                with pytest.raises(RcomError, match="lost its cnc device"):
                    c.call("cnc-moveto", {"x": 0.2})
                grbl2 = FakeGrbl(clock=ScaledClock(SPEEDUP))
                server_cm = serve_firmware(grbl2, port=port)
                server_cm.__enter__()
                deadline = time.monotonic() + 15
                while True:
                    try:
                        assert c.call("cnc-is-homed") == {"value": False}  # back, but must re-home
                        break
                    except RcomError as err:
                        assert err.code == 3
                        assert time.monotonic() < deadline, "the node did not recover its device"
                        time.sleep(0.3)
                c.call("cnc-homing", timeout_s=60)
                c.call("cnc-moveto", {"x": 0.1, "speed": 1.0})
                assert c.call("cnc-get-position")["x"] == pytest.approx(0.1, abs=1e-3)
    finally:
        if server_cm is not None:
            server_cm.__exit__(None, None, None)

"""``leafprobe node cnc --device socket://...`` in front of the byte-level fake grbl: the real grbl
driver behind the node, a node started before its device, refusals before a byte is sent, e-stop
(feed hold, then reset) during a motion, and a device that disappears (reported on every call)
and comes back.

The node (topic ``grbl``) is started by the ``robot_nodes`` fixture, before the fake grbl exists.
"""

from __future__ import annotations

import threading
import time

import pytest

from leafprobe.rcom import RcomClient, RcomError
from leafprobe.sim.firmware import FakeGrbl, ScaledClock, serve_firmware

SPEEDUP = 50.0  # the fake grbl's motion runs 50x faster than real time (homing ~1 s)


def _code(fn, *args, **kwargs) -> int:
    with pytest.raises(RcomError) as info:
        fn(*args, **kwargs)
    return info.value.code


def _wait_device(c: RcomClient, timeout_s: float = 20.0) -> None:
    """Poll until the node has its device again (code 3 until then)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            c.call("cnc-is-homed")
            return
        except RcomError as err:
            assert err.code == 3, err
            assert time.monotonic() < deadline, "the node did not recover its device"
            time.sleep(0.3)


def test_cnc_node_over_fake_grbl(robot_nodes, grbl_port):
    with RcomClient(topic="grbl", registry=robot_nodes.registry, timeout_s=30) as c, \
            RcomClient(topic="grbl", registry=robot_nodes.registry, timeout_s=10) as side:
        # no controller yet: the node is up and says its device is lost, on every call
        for method in ("cnc-get-position", "cnc-homing", "cnc-is-homed"):
            assert _code(c.call, method) == 3
        assert c.call("cnc-get-range") == [[0.0, 0.75], [0.0, 0.75], [-0.315, 0.0]]

        grbl = FakeGrbl(clock=ScaledClock(SPEEDUP))
        server = serve_firmware(grbl, port=grbl_port)
        server.__enter__()
        try:
            _wait_device(c)
            assert c.call("cnc-is-homed") == {"value": False}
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
        finally:
            # the controller disappears (cable pulled)
            server.__exit__(None, None, None)

        # the first call that touches the port finds it gone; from then on every call says so
        codes = [_code(c.call, m) for m in ("cnc-get-position", "cnc-get-position", "cnc-is-homed", "cnc-homing")]
        assert codes[0] in (2, 3) and codes[1:] == [3, 3, 3]
        with pytest.raises(RcomError, match="lost its cnc device"):
            c.call("cnc-moveto", {"x": 0.2})

        # ... and comes back: the node reconnects; the position must be homed again
        with serve_firmware(FakeGrbl(clock=ScaledClock(SPEEDUP)), port=grbl_port):
            _wait_device(c)
            assert c.call("cnc-is-homed") == {"value": False}
            c.call("cnc-homing", timeout_s=60)
            c.call("cnc-moveto", {"x": 0.30, "y": 0.20, "z": -0.05, "speed": 1.0})
            assert c.call("cnc-get-position")["x"] == pytest.approx(0.30, abs=1e-3)

            # e-stop during a slow motion (0.4 m at 1 mm/s, 8 s of wall time): answered at once, the
            # motion ends in an error instead of running to its end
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
            assert not mover.is_alive() and time.perf_counter() - t0 < 5.0
            assert outcome["result"] == 2  # position lost: grbl was reset
            assert side.call("cnc-is-homed") == {"value": False}
            assert _code(c.call, "cnc-moveto", {"x": 0.2}) == 2


def test_gimbal_node_over_fake_feather(robot_nodes, feather_port):
    from leafprobe.sim.firmware.fake_gimbal import FakeGimbal

    with RcomClient(topic="feather", registry=robot_nodes.registry, timeout_s=30) as g:
        assert _code(g.call, "gimbal-get-position") == 3  # no gimbal on the port yet
        with serve_firmware(FakeGimbal(clock=ScaledClock(SPEEDUP)), port=feather_port):
            deadline = time.monotonic() + 20
            while True:
                try:
                    g.call("gimbal-homing", timeout_s=30)
                    break
                except RcomError as err:
                    assert err.code == 3 and time.monotonic() < deadline, err
                    time.sleep(0.3)
            g.call("gimbal-moveto", {"pan": 120.0, "tilt": -35.0})
            g.call("gimbal-moveto", {"pan": -45.0})
            pos = g.call("gimbal-get-position")
            assert pos["pan"] == pytest.approx(-45.0, abs=0.5) and pos["tilt"] == pytest.approx(-35.0, abs=0.5)
            assert _code(g.call, "gimbal-moveto", {"tilt": 400.0}) == -32602
            assert g.call("gimbal-get-position") == pos
            assert _code(g.call, "camera:grab-jpeg-binary") == -32601  # --camera none: not served

"""The nodes' method tables over the simulated devices, served in-process: refusals before motion,
e-stop beside a motion in progress, a lost device reported on every call, the twin's camera placed
by the CNC node's position."""

from __future__ import annotations

import io
import math
import threading
import time

import numpy as np
import pytest
from PIL import Image

from leafprobe.clock import SimClock
from leafprobe.config import Config
from leafprobe.devices.camera.sim import SimCamera
from leafprobe.devices.camera.frontend import Camera
from leafprobe.devices.cnc.frontend import CNC
from leafprobe.devices.cnc.sim import SimCNC
from leafprobe.devices.gimbal.frontend import Gimbal
from leafprobe.devices.gimbal.sim import SimGimbal
from leafprobe.geometry import Workspace
from leafprobe.rcom import RcomClient, RcomError, RegistryServer
from leafprobe.devices.node_openers import RcomPositionSource
from leafprobe.rcom.nodes import DeviceGuard, cnc_methods, gimbal_methods, local_node
from leafprobe.sim.twin import DigitalTwin

WS = Workspace()


@pytest.fixture()
def registry():
    with RegistryServer(port=0) as reg:
        yield reg.address


def _code(fn, *args, **kwargs) -> int:
    with pytest.raises(RcomError) as info:
        fn(*args, **kwargs)
    return info.value.code


class CncNode:
    """A CNC node over a SimCNC, with a switch to unplug the device."""

    def __init__(self, registry: str, *, clock=None) -> None:
        self.plugged = True
        self.devices: list[SimCNC] = []
        self.clock = clock

        def opener() -> CNC:
            if not self.plugged:
                raise OSError("[Errno 2] could not open port /dev/ttyUSB0: No such file or directory")
            cnc = SimCNC(workspace=WS, max_speed_m_s=0.5, clock=self.clock or SimClock())
            self.devices.append(cnc)
            return CNC(cnc, workspace=WS)

        self.guard = DeviceGuard("cnc", opener, retry_s=0.2)
        self.guard.open()
        self.methods = cnc_methods(self.guard, workspace=WS, max_speed_m_s=0.5)

    @property
    def device(self) -> SimCNC:
        return self.devices[-1]


@pytest.fixture()
def cnc_node(registry):
    node = CncNode(registry)
    with local_node(node.methods, topic="cnc", registry=registry):
        with RcomClient(topic="cnc", registry=registry, timeout_s=5) as client:
            yield node, client
    node.guard.close()


def test_cnc_methods_in_metres(cnc_node):
    node, c = cnc_node
    assert c.call("cnc-get-range") == [[0.0, 0.75], [0.0, 0.75], [-0.315, 0.0]]
    assert c.call("cnc-is-homed") == {"value": False}
    assert _code(c.call, "cnc-moveto", {"x": 0.1}) == 2  # not homed: position lost, nothing moved
    c.call("cnc-homing")
    c.call("cnc-moveto", {"x": 0.3, "y": 0.2, "z": -0.1, "speed": 0.5})
    c.call("cnc-moveto", {"y": 0.4})  # missing axes unchanged
    assert c.call("cnc-get-position") == pytest.approx({"x": 0.3, "y": 0.4, "z": -0.1})
    c.call("cnc-travel", {"path": [[0.35, 0.4, -0.1], [0.4, 0.45, -0.12]], "speed": 1.0})
    assert c.call("cnc-get-position") == pytest.approx({"x": 0.4, "y": 0.45, "z": -0.12})
    assert c.call("cnc-synchronize", {"timeout": 5}) is None
    assert c.call("cnc-is-idle") == {"value": True}
    info = c.call("cnc-get-info")
    assert info["max-speed"] == 0.5 and info["homed"] is True


@pytest.mark.parametrize(
    "method, params",
    [
        ("cnc-moveto", {"x": 0.8}),
        ("cnc-moveto", {"z": 0.01}),
        ("cnc-moveto", {"x": "0.3"}),
        ("cnc-moveto", {"x": True}),
        ("cnc-moveto", {}),
        ("cnc-moveto", {"x": 0.3, "speed": 0.0}),
        ("cnc-moveto", {"x": 0.3, "speed": 1.5}),
        ("cnc-travel", {"path": [[0.3, 0.3, -0.1], [0.3, 0.3, -0.4]]}),
        ("cnc-travel", {"path": [[0.3, 0.3]]}),
        ("cnc-travel", {"path": []}),
        ("cnc-travel", {"path": "0.3,0.3,-0.1"}),
        ("cnc-synchronize", {"timeout": -1}),
    ],
)
def test_cnc_refuses_before_motion(cnc_node, method, params):
    node, c = cnc_node
    c.call("cnc-homing")
    before = c.call("cnc-get-position")
    travelled = node.device.distance_m
    assert _code(c.call, method, params) == -32602
    assert c.call("cnc-get-position") == before
    assert node.device.distance_m == travelled


def test_refusal_not_queued_behind_motion_and_estop(registry):
    # real-time motion: 0.3 m at 0.2 m/s = 1.5 s on the wall clock
    node = CncNode(registry, clock=SimClock(speedup=1.0))
    with local_node(node.methods, topic="cnc", registry=registry):
        with RcomClient(topic="cnc", registry=registry, timeout_s=10) as mover, \
                RcomClient(topic="cnc", registry=registry, timeout_s=5) as other:
            mover.call("cnc-homing", timeout_s=10)
            done = threading.Event()
            threading.Thread(target=lambda: (mover.call("cnc-moveto", {"x": 0.3, "speed": 0.4}), done.set()),
                             daemon=True).start()
            time.sleep(0.3)
            t0 = time.perf_counter()
            assert _code(other.call, "cnc-moveto", {"x": 3.0}) == -32602
            assert other.call("cnc-is-idle") == {"value": False}
            assert other.call("cnc-estop") == {"stopped": True}
            assert time.perf_counter() - t0 < 1.0 and not done.is_set()  # neither waited for the motion
            assert done.wait(10)
            # after the e-stop the position is lost: motions are refused until homed again
            assert other.call("cnc-is-homed") == {"value": False}
            assert _code(other.call, "cnc-moveto", {"x": 0.1}) == 2
    node.guard.close()


def test_lost_device_reported_on_every_call_until_it_recovers(cnc_node):
    node, c = cnc_node
    c.call("cnc-homing")
    node.plugged = False
    node.device.close()  # the cable is pulled: the driver's port is gone
    for method, params in [("cnc-get-position", None), ("cnc-moveto", {"x": 0.2}), ("cnc-homing", None),
                           ("cnc-is-homed", None), ("cnc-get-position", None)]:
        with pytest.raises(RcomError) as info:
            c.call(method, params)
        assert info.value.code == 3, method
        assert "lost its cnc device" in str(info.value)
    time.sleep(0.25)  # past retry_s: the next call tries to reopen, fails, and still says so
    with pytest.raises(RcomError, match="No such file or directory") as info:
        c.call("cnc-get-position")
    assert info.value.code == 3
    node.plugged = True
    time.sleep(0.25)
    assert c.call("cnc-is-homed") == {"value": False}  # a fresh connection: re-home before moving
    c.call("cnc-homing")
    c.call("cnc-moveto", {"x": 0.2})
    assert c.call("cnc-get-position")["x"] == pytest.approx(0.2)


def test_node_started_without_device_reports_lost(registry):
    node = CncNode(registry)
    node.guard.close()
    node.plugged = False
    node.guard.open()
    with local_node(node.methods, topic="cnc", registry=registry):
        with RcomClient(topic="cnc", registry=registry, timeout_s=5) as c:
            assert _code(c.call, "cnc-get-position") == 3
            assert c.call("cnc-get-range") == WS.bounds.tolist()  # configuration still answers


def test_gimbal_node_camera_follows_cnc_node(registry, cnc_node):
    _, cnc = cnc_node
    cfg = Config()
    source = RcomPositionSource("cnc", registry)
    twin = DigitalTwin.from_config(cfg, seed=0, scale=0.1, position_source=source)
    gimbal = DeviceGuard("gimbal", lambda: Gimbal(SimGimbal(twin)))
    camera = DeviceGuard("camera", lambda: Camera(SimCamera(twin)))
    gimbal.open(), camera.open()
    with local_node(gimbal_methods(gimbal, camera), topic="gimbal", registry=registry):
        with RcomClient(topic="gimbal", registry=registry, timeout_s=10) as g:
            g.call("gimbal-homing")
            g.call("gimbal-moveto", {"pan": 90.0, "tilt": -30.0})
            g.call("gimbal-moveto", {"tilt": -20.0})
            assert g.call("gimbal-get-position") == pytest.approx({"pan": 90.0, "tilt": -20.0})
            assert twin.current_angles() == pytest.approx((math.radians(90), math.radians(-20)))
            for params in ({"pan": 400.0}, {"tilt": -300.0}, {"pan": "left"}, {}):
                assert _code(g.call, "gimbal-moveto", params) == -32602
            assert g.call("gimbal-get-position") == pytest.approx({"pan": 90.0, "tilt": -20.0})
            assert _code(g.call_binary, "camera:grab-jpeg-binary", {"quality": 0}) == -32602

            info = g.call("camera:get-camera-info")
            cnc.call("cnc-homing")
            cnc.call("cnc-moveto", {"x": 0.375, "y": 0.05, "z": -0.1})
            np.testing.assert_allclose(twin.current_position(), [0.375, 0.05, -0.1])
            img1 = np.asarray(Image.open(io.BytesIO(g.call_binary("camera:grab-jpeg-binary"))))
            assert img1.shape == (info["height"], info["width"], 3)
            cnc.call("cnc-moveto", {"x": 0.7})
            img2 = np.asarray(Image.open(io.BytesIO(g.call_binary("camera:grab-jpeg-binary"))))
            # the render moved with the CNC node's position
            assert np.abs(img1.astype(int) - img2.astype(int)).mean() > 2
    source.close()


def test_serve_node_registers_keeps_alive_and_unregisters():
    from leafprobe.rcom import Method, RegistryClient
    from leafprobe.rcom._process import free_port
    from leafprobe.rcom.nodes import advertised_address, serve_node

    port = free_port()
    registry = f"127.0.0.1:{port}"
    first = RegistryServer(port=port).__enter__()
    stop = threading.Event()
    ready: list[str] = []
    t = threading.Thread(target=serve_node, args=([Method("ping", lambda p: "pong")],),
                         kwargs=dict(topic="probe", registry=registry, stop=stop, on_ready=ready.append,
                                     heartbeat_s=0.1), daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 10
        while not ready:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        reg = RegistryClient(registry)
        assert reg.get("probe") == ready[0]
        # another client cannot take the topic of a live node away
        with pytest.raises(RcomError, match="live node"):
            reg.unregister("probe")
        with pytest.raises(RcomError, match="live node"):
            reg.register("probe", "127.0.0.1:9")
        assert reg.get("probe") == ready[0]
        # the registry restarts and forgets everything: the node registers again by itself
        first.stop()
        with RegistryServer(port=port):
            deadline = time.monotonic() + 10
            while reg.get("probe") != ready[0]:
                assert time.monotonic() < deadline, "the node did not register again"
                time.sleep(0.05)
            with RcomClient(topic="probe", registry=registry, timeout_s=2) as c:
                assert c.call("ping") == "pong"
            stop.set()
            t.join(5)
            assert not t.is_alive() and reg.get("probe") is None
    finally:
        stop.set()
        first.stop()
    # a wildcard bind is registered under this host's address on the route to the registry
    assert advertised_address("0.0.0.0:4321", "127.0.0.1:10101") == "127.0.0.1:4321"
    assert advertised_address("192.168.1.20:4321", "127.0.0.1:10101") == "192.168.1.20:4321"

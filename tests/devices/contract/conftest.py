"""Every backend of a device, behind its frontend, for the contract tests of this folder.

Each fixture is parametrised over the backends of one device and yields a :class:`Bench`: a
factory of a new, *not connected* frontend, and the true state of the machine read from below the
driver (the in-process simulator, the byte-level firmware simulator, or the device behind the
RCOM node), so that a test can check that a refused command moved nothing.

- ``sim``: the in-process simulated backend.
- ``serial``: the real serial driver against its firmware simulator on a ``socket://`` URL.
- ``rcom``: the RCOM backend, through a node (real websockets on 127.0.0.1) that serves the
  simulated device behind its own frontend, as ``leafprobe node`` does; ``rcom-serial`` (CNC): the
  same node serving the grbl driver against its firmware simulator.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest

from leafprobe.clock import SimClock
from leafprobe.config import Config
from leafprobe.devices.ambit.frontend import Fluorometer
from leafprobe.devices.camera.frontend import Camera
from leafprobe.devices.cnc.frontend import CNC
from leafprobe.devices.gimbal.frontend import Gimbal
from leafprobe.geometry import Workspace
from leafprobe.rcom import RegistryServer
from leafprobe.rcom.nodes import DeviceGuard, cnc_methods, gimbal_methods, local_node
from leafprobe.sim.firmware import FakeAmbit, FakeGrbl, serve_firmware
from leafprobe.sim.firmware.fake_gimbal import FakeGimbal
from leafprobe.sim.twin import DigitalTwin

#: The workspace of every CNC backend here (the X-Carve's, = the fake grbl's travel), metres.
WORKSPACE = Workspace()
#: grbl's machine zero in the world frame (the workspace's upper corner), metres.
GRBL_ORIGIN = WORKSPACE.bounds[:, 1]


@dataclass
class Bench:
    """One backend of a device, ready for a contract test.

    Attributes
    ----------
    kind : str
        ``"sim"``, ``"serial"`` or ``"rcom"``.
    make : callable
        ``make()`` -> a new frontend over this backend, not connected.
    truth : callable
        ``truth()`` -> the device's true state read below the driver (CNC: (3,) metres; gimbal:
        (pan, tilt) radians).
    """

    kind: str
    make: Callable[[], Any]
    truth: Callable[[], Any]


@pytest.fixture(scope="module")
def registry():
    with RegistryServer(port=0) as reg:
        yield reg.address


def _closed_at_exit(stack: contextlib.ExitStack, new: Callable[[], Any]) -> Callable[[], Any]:
    """``make()`` -> ``new()``; every device made is closed when ``stack`` unwinds."""
    made: list[Any] = []

    def make() -> Any:
        made.append(new())
        return made[-1]

    stack.callback(lambda: [d.close() for d in made])
    return make


def _serve(stack: contextlib.ExitStack, registry: str, topic: str, methods, *guards: DeviceGuard) -> None:
    """Open ``guards`` (the node's devices) and serve ``methods`` under ``topic`` until ``stack`` unwinds."""
    for guard in guards:
        guard.open()
        stack.callback(guard.close)
    stack.enter_context(local_node(methods, topic=topic, registry=registry))


# ------------------------------------------------------------------------------------- CNC
def _sim_cnc_backend(clock=None):
    from leafprobe.devices.cnc.sim import SimCNC

    return SimCNC(workspace=WORKSPACE, clock=clock or SimClock())


@pytest.fixture(params=["sim", "serial", "rcom", "rcom-serial"])
def cnc_bench(request, registry):
    from leafprobe.devices.cnc.grbl import GrblCNC
    from leafprobe.devices.cnc.rcom import RcomCNC

    kind = request.param
    with contextlib.ExitStack() as stack:
        if kind == "sim":
            backend = _sim_cnc_backend()
            yield Bench(kind, lambda: CNC(backend, workspace=WORKSPACE), backend.get_position)
        elif kind == "serial":
            clock = SimClock()
            fake = FakeGrbl(clock=clock)
            server = stack.enter_context(serve_firmware(fake))
            make = _closed_at_exit(stack, lambda: CNC(GrblCNC(server.url, workspace=WORKSPACE, clock=clock,
                                                              timeout_s=0.05, read_timeout_s=0.005),
                                                      workspace=WORKSPACE))
            yield Bench(kind, make, lambda: GRBL_ORIGIN + fake.true_position_mm / 1000.0)
        else:  # the node serves the simulated CNC, or grbl against its firmware simulator
            node_cnc: list[CNC] = []
            if kind == "rcom":
                def backend():
                    return _sim_cnc_backend()

                def truth():
                    return node_cnc[-1].backend.get_position()

                max_speed = 0.2  # the simulated CNC's
            else:
                clock = SimClock()
                fake = FakeGrbl(clock=clock)
                server = stack.enter_context(serve_firmware(fake))

                def backend():
                    return GrblCNC(server.url, workspace=WORKSPACE, clock=clock, timeout_s=0.05, read_timeout_s=0.005)

                def truth():
                    return GRBL_ORIGIN + fake.true_position_mm / 1000.0

                max_speed = 0.12  # within grbl's fastest axis (8000 mm/min)

            def opener() -> CNC:
                node_cnc.append(CNC(backend(), workspace=WORKSPACE))
                return node_cnc[-1]

            guard = DeviceGuard("cnc", opener)
            _serve(stack, registry, "cnc", cnc_methods(guard, workspace=WORKSPACE, max_speed_m_s=max_speed), guard)
            yield Bench(kind, _closed_at_exit(stack, lambda: CNC(RcomCNC(topic="cnc", registry=registry, timeout_s=5.0),
                                                                 workspace=WORKSPACE)), truth)


# ---------------------------------------------------------------------------------- gimbal
def _twin(**kw) -> DigitalTwin:
    return DigitalTwin.from_config(Config(), seed=0, scale=0.05, noise_sigma=0.0, **kw)


@pytest.fixture(params=["sim", "serial", "rcom"])
def gimbal_bench(request, registry):
    from leafprobe.devices.gimbal.feather import FeatherGimbal
    from leafprobe.devices.gimbal.rcom import RcomGimbal
    from leafprobe.devices.gimbal.sim import SimGimbal

    kind = request.param
    with contextlib.ExitStack() as stack:
        if kind == "sim":
            backend = SimGimbal(clock=SimClock())
            yield Bench(kind, lambda: Gimbal(backend), lambda: (backend._pan, backend._tilt))
        elif kind == "serial":
            clock = SimClock()
            fake = FakeGimbal(clock=clock)
            server = stack.enter_context(serve_firmware(fake))
            make = _closed_at_exit(stack, lambda: Gimbal(FeatherGimbal(server.url, clock=clock, timeout_s=0.05,
                                                                       read_timeout_s=0.005, pan_homing=True)))
            yield Bench(kind, make, lambda: tuple(math.radians(a) for a in fake.true_angles_deg))
        else:
            twin = _twin()
            guard = DeviceGuard("gimbal", lambda: Gimbal(SimGimbal(twin)))
            _serve(stack, registry, "gimbal", gimbal_methods(guard), guard)
            make = _closed_at_exit(stack, lambda: Gimbal(RcomGimbal(topic="gimbal", registry=registry, timeout_s=5.0)))
            yield Bench(kind, make, twin.current_angles)


# ---------------------------------------------------------------------------------- camera
@pytest.fixture(params=["sim", "rcom"])
def camera_bench(request, registry):
    from leafprobe.devices.camera.rcom import RcomCamera
    from leafprobe.devices.camera.sim import SimCamera
    from leafprobe.devices.gimbal.sim import SimGimbal

    kind = request.param
    twin = _twin()
    twin.set_position([0.375, 0.05, -0.1])
    twin.set_angles(math.pi / 2, -0.3)
    with contextlib.ExitStack() as stack:
        if kind == "sim":
            yield Bench(kind, lambda: Camera(SimCamera(twin)), lambda: twin)
        else:
            gimbal = DeviceGuard("gimbal", lambda: Gimbal(SimGimbal(twin)))
            camera = DeviceGuard("camera", lambda: Camera(SimCamera(twin)))
            _serve(stack, registry, "gimbal", gimbal_methods(gimbal, camera), gimbal, camera)
            make = _closed_at_exit(stack, lambda: Camera(RcomCamera(topic="gimbal", registry=registry, timeout_s=10.0)))
            yield Bench(kind, make, lambda: twin)


# ----------------------------------------------------------------------------- fluorometer
@pytest.fixture(params=["sim", "serial", "rcom"])
def fluorometer_bench(request, registry):
    from leafprobe.devices.ambit.rcom import RcomFluorometer
    from leafprobe.devices.ambit.serial import AmbitSensor
    from leafprobe.devices.ambit.sim import SimFluorometer
    from leafprobe.devices.gimbal.sim import SimGimbal

    kind = request.param
    twin = _twin()
    with contextlib.ExitStack() as stack:
        if kind == "sim":
            yield Bench(kind, lambda: Fluorometer(SimFluorometer(twin)), lambda: twin)
        elif kind == "serial":
            clock = SimClock()
            server = stack.enter_context(serve_firmware(FakeAmbit(clock=clock)))
            make = _closed_at_exit(stack, lambda: Fluorometer(AmbitSensor(server.url, clock=clock, timeout_s=0.2,
                                                                          settle_s=0.0, read_timeout_s=0.005)))
            yield Bench(kind, make, lambda: None)
        else:
            gimbal = DeviceGuard("gimbal", lambda: Gimbal(SimGimbal(twin)))
            fluo = DeviceGuard("fluorometer", lambda: Fluorometer(SimFluorometer(twin)))
            _serve(stack, registry, "gimbal", gimbal_methods(gimbal, None, fluo), gimbal, fluo)
            make = _closed_at_exit(stack, lambda: Fluorometer(RcomFluorometer(topic="gimbal", registry=registry,
                                                                              timeout_s=10.0)))
            yield Bench(kind, make, lambda: twin)


def assert_unmoved(before, after) -> None:
    np.testing.assert_allclose(np.asarray(after, dtype=float), np.asarray(before, dtype=float), atol=1e-9)

"""Byte-level firmware simulators: grbl, the Feather M0 gimbal, the Ambit sensor.

Each simulator speaks its firmware's own bytes and is served on a pyserial URL, so the real
drivers run against it unchanged::

    from leafprobe.sim.firmware import FaultConfig, serve_fake_grbl

    with serve_fake_grbl(faults=FaultConfig(rate=0.05, seed=1)) as url:
        ...  # CNC(GrblCNC(url)), or `leafprobe node cnc --device <url>` in a subprocess

``serve_fake_grbl``/``serve_fake_gimbal``/``serve_fake_ambit`` yield the URL
(``socket://127.0.0.1:PORT`` on a free port, or a pty path with ``pty=True``); the simulator's
motion runs ``speedup`` times faster than real time (its own clock), which suits a driver in
another process on wall time. For in-process tests that need the simulator's true state, build
the simulator yourself, share a :class:`~leafprobe.clock.SimClock` with the driver, and use
:func:`serve_firmware`, which yields the server (``server.url``, ``server.sim``).
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

from leafprobe.sim.firmware._base import FirmwareSim, ScaledClock
from leafprobe.sim.firmware._faults import FAULT_KINDS, FaultConfig, FaultInjector
from leafprobe.sim.firmware.fake_ambit import FakeAmbit
from leafprobe.sim.firmware.fake_gimbal import FakeGimbal
from leafprobe.sim.firmware.fake_grbl import FakeGrbl
from leafprobe.sim.firmware.server import FirmwareServer, serve_firmware

__all__ = [
    "FAULT_KINDS",
    "FakeAmbit",
    "FakeGimbal",
    "FakeGrbl",
    "FaultConfig",
    "FaultInjector",
    "FirmwareServer",
    "FirmwareSim",
    "ScaledClock",
    "serve_fake_ambit",
    "serve_fake_gimbal",
    "serve_fake_grbl",
    "serve_firmware",
]


@contextlib.contextmanager
def _serve(sim: FirmwareSim, *, pty: bool, port: int) -> Iterator[str]:
    with serve_firmware(sim, pty=pty, port=port) as server:
        yield server.url


def serve_fake_grbl(
    *, faults: FaultConfig | None = None, speedup: float = 50.0, pty: bool = False, port: int = 0, **kwargs: Any
) -> contextlib.AbstractContextManager[str]:
    """Serve a :class:`FakeGrbl` for a ``with`` block; yields its pyserial URL.

    Parameters
    ----------
    faults : FaultConfig, optional
        Fault injection (default: none).
    speedup : float
        Simulated seconds per real second for the motion.
    pty : bool
        Serve on a pseudo-terminal instead of ``socket://127.0.0.1:PORT``.
    port : int
        TCP port (0: a free one).
    **kwargs
        Passed to :class:`FakeGrbl` (``settings``, ``start_position_mm``).
    """
    return _serve(FakeGrbl(faults=faults, clock=ScaledClock(speedup), **kwargs), pty=pty, port=port)


def serve_fake_gimbal(
    *, faults: FaultConfig | None = None, speedup: float = 50.0, pty: bool = False, port: int = 0, **kwargs: Any
) -> contextlib.AbstractContextManager[str]:
    """Serve a :class:`FakeGimbal` for a ``with`` block; yields its pyserial URL.

    Parameters
    ----------
    faults, speedup, pty, port
        As :func:`serve_fake_grbl`.
    **kwargs
        Passed to :class:`FakeGimbal` (``pan_switch``, ``start_steps``, stepper geometry).
    """
    return _serve(FakeGimbal(faults=faults, clock=ScaledClock(speedup), **kwargs), pty=pty, port=port)


def serve_fake_ambit(
    *, faults: FaultConfig | None = None, speedup: float = 50.0, pty: bool = False, port: int = 0, **kwargs: Any
) -> contextlib.AbstractContextManager[str]:
    """Serve a :class:`FakeAmbit` for a ``with`` block; yields its pyserial URL.

    Parameters
    ----------
    faults, speedup, pty, port
        As :func:`serve_fake_grbl`.
    **kwargs
        Passed to :class:`FakeAmbit` (``physiology``, ``seed``, ``calibration``, ``model``).
    """
    return _serve(FakeAmbit(faults=faults, clock=ScaledClock(speedup), **kwargs), pty=pty, port=port)

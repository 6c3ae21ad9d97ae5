"""Test utilities that ship with leafprobe (they have tests of their own in tests/test_testing.py).

- :func:`fake_serial`: an autospecced stand-in for ``serial.Serial`` for unit tests of framing.
- :func:`make_test_scan`: a simulated scan in a temporary database, in the spirit of plantdb's
  ``dummy_db``; :func:`make_measured_scan`: one taken through every stage (``FAST_CONFIG``).
"""

from __future__ import annotations

import time as _time
from typing import Callable
from unittest import mock as _mock

from leafprobe.config import Config


def fake_serial(
    *,
    incoming: bytes = b"",
    on_write: Callable[[bytes], bytes | None] | None = None,
    port: str = "FAKE",
    read_timeout: float = 1.0,
):
    """A stand-in for an open ``serial.Serial``, autospecced with ``spec_set=True``.

    Only the byte transport is configured: ``write`` (answered through ``on_write``), ``read``,
    ``readline``, ``read_until``, ``in_waiting``, ``reset_input_buffer``, ``reset_output_buffer``,
    ``flush``, ``close``, ``open`` and the ``is_open``/``port``/``timeout`` attributes. Every other
    method raises :class:`NotImplementedError` naming it: protocol encoding and response framing
    belong in the test, not in the fake.

    Parameters
    ----------
    incoming : bytes
        Bytes the device has already sent (read first).
    on_write : callable, optional
        ``on_write(data) -> bytes | None``, called with every write; the bytes it returns are
        appended to what the device sends. Default: the device never answers.
    port : str
        The ``port`` attribute.
    read_timeout : float
        Seconds a read waits (once, sleeping) when nothing is buffered, like a serial timeout;
        keep it small in tests.

    Returns
    -------
    unittest.mock.NonCallableMagicMock
        Specced from ``serial.Serial``; assigning an attribute ``Serial`` does not have raises
        ``AttributeError``. ``fake.write.call_args_list`` records the writes.

    Examples
    --------
    >>> ser = fake_serial(on_write=lambda data: b"ok\\r\\n" if data.endswith(b"\\n") else None)
    >>> ser.write(b"G4 P0\\n")
    6
    >>> ser.readline()
    b'ok\\r\\n'
    >>> ser.send_break()
    Traceback (most recent call last):
    ...
    NotImplementedError: fake_serial: Serial.send_break() is not configured; protocol encoding and response framing belong in the test
    """
    import serial

    fake = _mock.create_autospec(serial.Serial, instance=True, spec_set=True)
    buffer = bytearray(incoming)
    state = {"open": True}

    for name in dir(serial.Serial):
        if name.startswith("_"):
            continue
        attr = getattr(serial.Serial, name, None)
        if callable(attr) and not isinstance(attr, property):

            def unconfigured(*args, _name=name, **kwargs):
                raise NotImplementedError(
                    f"fake_serial: Serial.{_name}() is not configured; "
                    "protocol encoding and response framing belong in the test"
                )

            getattr(fake, name).side_effect = unconfigured

    def _wait_for_data() -> None:
        if not buffer:
            _time.sleep(read_timeout)

    def write(data: bytes) -> int:
        if not state["open"]:
            raise serial.PortNotOpenError()
        data = bytes(data)
        if on_write is not None:
            reply = on_write(data)
            if reply:
                buffer.extend(reply)
        return len(data)

    def read(size: int = 1) -> bytes:
        if not state["open"]:
            raise serial.PortNotOpenError()
        _wait_for_data()
        out = bytes(buffer[:size])
        del buffer[:size]
        return out

    def read_until(expected: bytes = b"\n", size: int | None = None) -> bytes:
        if not state["open"]:
            raise serial.PortNotOpenError()
        _wait_for_data()
        i = buffer.find(expected)
        end = len(buffer) if i < 0 else i + len(expected)
        if size is not None:
            end = min(end, size)
        out = bytes(buffer[:end])
        del buffer[:end]
        return out

    def close() -> None:
        state["open"] = False

    def open_() -> None:
        state["open"] = True

    fake.write.side_effect = write
    fake.read.side_effect = read
    fake.readline.side_effect = lambda size=-1: read_until(b"\n", None if size is None or size < 0 else size)
    fake.read_until.side_effect = read_until
    fake.reset_input_buffer.side_effect = buffer.clear
    fake.reset_output_buffer.side_effect = lambda: None
    fake.flush.side_effect = lambda: None
    fake.close.side_effect = close
    fake.open.side_effect = open_
    type(fake).in_waiting = _mock.PropertyMock(side_effect=lambda: len(buffer))
    type(fake).is_open = _mock.PropertyMock(side_effect=lambda: state["open"])
    fake.port = port
    fake.timeout = read_timeout
    return fake


def make_test_scan(tmp_path, plant: str = "pilea", seed: int = 0, *, leaves: int | None = None,
                   views: int | None = None, scale: float = 1.0, scan_id: str | None = None,
                   variation: bool | None = None):
    """Acquire a simulated scan into a new database under ``tmp_path``; return the scan folder.

    Parameters
    ----------
    tmp_path : str or Path
        Folder in which the database ``db/`` is created.
    plant : {"pilea", "chenopodium"}
        Plant of the digital twin.
    seed : int
        Seed of the plant and of the sensor noise.
    leaves : int, optional
        Leaf count (default: the plant's).
    views : int, optional
        Total views (default: the configured path, 80).
    scale : float
        Image scale; < 1 renders smaller pictures with intrinsics scaled to match (0.5 gives
        820 x 616 and halves fx, fy, cx, cy).
    scan_id : str, optional
        Default ``f"{plant}-{seed}"``.
    variation : bool, optional
        Randomised lighting, noise and camera-pose error (default: per plant kind, see
        :meth:`leafprobe.sim.twin.DigitalTwin.from_config`).

    Returns
    -------
    Path
        ``tmp_path / "db" / scan_id``, with filesets ``images`` and ``ground_truth``.
    """
    from pathlib import Path

    from leafprobe.acquisition import acquire_scan

    path = Path(tmp_path) / "db" / (scan_id or f"{plant}-{seed}")
    acquire_scan(path, Config(), plant=plant, seed=seed, leaves=leaves, views=views, scale=scale,
                 variation=variation)
    return path


#: A fast configuration of the simulated rig: half-resolution camera, two locations per leaf, no settling.
FAST_CONFIG = {
    "rig": {"intrinsics": {"width": 820, "height": 616, "fx": 650.0, "fy": 650.0, "cx": 409.75, "cy": 307.75}},
    "probe": {"locations": 2, "settle_s": 0},
}


def make_measured_scan(tmp_path, plant: str = "pilea", seed: int = 0, *, views: int = 40,
                       scan_id: str | None = None):
    """A simulated scan taken through every stage (scan to analyze) with :data:`FAST_CONFIG`.

    Parameters
    ----------
    tmp_path : str or Path
        Folder in which the database ``db/`` is created (or reused).
    plant, seed : str, int
        The simulated plant.
    views : int
        Views of the scan.
    scan_id : str, optional
        Default ``f"{plant}-{seed}"``.

    Returns
    -------
    Path
        ``tmp_path / "db" / scan_id``.
    """
    from pathlib import Path

    from leafprobe.pipeline import run

    path = Path(tmp_path) / "db" / (scan_id or f"{plant}-{seed}")
    run(path, Config.model_validate(FAST_CONFIG), scan_options={"plant": plant, "seed": seed, "views": views})
    return path

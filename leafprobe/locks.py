"""Exclusive locks between processes: one scan's writer, one stage of a scan, one robot.

A lock is an ``flock`` on a small file; while it is held the file records who holds it (pid, host,
start time, what for), so that the second process is refused at once with a
:class:`~leafprobe.errors.ScanLockedError` naming the holder. The kernel drops the lock when its
holder dies (even by SIGKILL), so a crash never leaves a stale lock behind; lock files themselves
are never deleted (deleting a lock file while another process opens it would split the lock).

=====================  ==================================================  ======================
lock                   file                                                taken by
=====================  ==================================================  ======================
scan writer            ``DB/.locks/SCAN.write.lock``                       every store write
stage of a scan        ``DB/.locks/SCAN.stage-STAGE.lock``                 :func:`stage` runners
robot (rig)            ``STATE/locks/rig-HASH.lock`` (:func:`state_dir`)   ``probe`` on a real rig
=====================  ==================================================  ======================

A rig is keyed by its CNC's address (:func:`rig_key`): the serial port (``/dev`` links resolved)
or the RCOM registry and topic. A simulated CNC lives inside its own process and needs no lock.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import logging
import os
import socket
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from leafprobe.errors import ScanLockedError

logger = logging.getLogger(__name__)

__all__ = ["hold", "holder_of", "rig_key", "rig_lock", "state_dir", "STATE_DIR_ENV"]

#: Environment variable naming the folder of leafprobe's machine-wide state (rig locks).
STATE_DIR_ENV = "LEAFPROBE_STATE_DIR"
_POLL_S = 0.05


def state_dir() -> Path:
    """leafprobe's machine-wide state folder: ``$LEAFPROBE_STATE_DIR``, else ``$XDG_CACHE_HOME/leafprobe``,
    else ``~/.cache/leafprobe``.
    """
    env = os.environ.get(STATE_DIR_ENV)
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "leafprobe"


def _describe(info: dict[str, Any] | None) -> str:
    if not info:
        return "another process"
    return (f"pid {info.get('pid')} on host '{info.get('host')}' since {info.get('since')}"
            + (f" ({info['command']})" if info.get("command") else ""))


def holder_of(path: Path) -> dict[str, Any] | None:
    """What the lock file at ``path`` says about its holder (None if free or unreadable).

    Parameters
    ----------
    path : Path
        A lock file.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
        return json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def hold(path: Path, *, what: str, fix: str, timeout_s: float = 0.0,
         command: str | None = None) -> Iterator[dict[str, Any]]:
    """Hold the exclusive lock ``path`` for the duration of the block.

    Parameters
    ----------
    path : Path
        The lock file (created, with its folder, if missing).
    what : str
        What the lock protects, for the error message ("stage 'reconstruct' of scan 'x'").
    fix : str
        What the user should do when it is held.
    timeout_s : float
        How long to wait for a busy lock, seconds (0: refuse at once).
    command : str, optional
        Recorded with the holder (e.g. the stage name).

    Yields
    ------
    dict
        The holder record written into the lock file (pid, host, since, command).

    Raises
    ------
    ScanLockedError
        Another process (or another open of the same lock in this process) holds it; the message
        and ``err.holder`` name that holder.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise ScanLockedError(f"cannot create the lock file '{path}' for {what}: {err.strerror}; "
                              "check that the folder is writable") from None
    try:
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as err:
                if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                if time.monotonic() >= deadline:
                    info = holder_of(path)
                    raise ScanLockedError(f"{what} is busy: held by {_describe(info)}; {fix}",
                                          holder=info) from None
                time.sleep(_POLL_S)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "since": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "command": command,
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode("utf-8"), 0)
        try:
            yield info
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def rig_key(rig_config: Any) -> str | None:
    """The address that identifies the robot of a rig configuration (None for a simulated CNC).

    ``serial:<port>`` (a ``/dev`` path with its links resolved, so ``/dev/serial/by-id/...`` and
    ``/dev/ttyACM0`` are the same robot) or ``rcom:<registry>/<topic>``.

    Parameters
    ----------
    rig_config : RigConfig
        The rig.
    """
    cnc = rig_config.cnc
    if cnc.backend == "serial":
        port = os.path.realpath(cnc.port) if cnc.port.startswith("/") else cnc.port
        return f"serial:{port}"
    if cnc.backend == "rcom":
        return f"rcom:{cnc.registry}/{cnc.topic}"
    return None


@contextlib.contextmanager
def rig_lock(rig_config: Any, *, command: str = "probe") -> Iterator[str | None]:
    """Hold the robot of ``rig_config`` for the block (no-op for a simulated CNC).

    Parameters
    ----------
    rig_config : RigConfig
        The rig whose robot is held.
    command : str
        The command that holds it, recorded in the lock file.

    Yields
    ------
    str or None
        The rig key (:func:`rig_key`).

    Raises
    ------
    ScanLockedError
        Another process drives that robot.
    """
    key = rig_key(rig_config)
    if key is None:
        yield None
        return
    digest = hashlib.sha1(key.encode("utf-8")).hexdigest()[:16]
    path = state_dir() / "locks" / f"rig-{digest}.lock"
    with hold(path, what=f"the robot at {key}", command=command,
              fix="wait for that run to finish (or stop it) before driving the robot again"):
        yield key

"""The one tree of leafprobe errors.

Every error a user can cause or meet derives from :class:`LeafprobeError`; the command line
catches that class in one place, prints its message on one line and exits non-zero. Messages
name the object and the fix ("scan 'pilea-001' has no fileset 'masks'; run `leafprobe
reconstruct DB/pilea-001` first"). Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "LeafprobeError",
    "ConfigError",
    "StoreError",
    "ScanNotFoundError",
    "ScanExistsError",
    "FilesetMissingError",
    "ScanLockedError",
    "InputDataError",
    "ArtifactError",
    "DeviceError",
    "DeviceNotConnectedError",
    "DeviceTimeoutError",
    "FirmwareError",
    "PositionLostError",
    "WorkspaceLimitError",
    "PlanningError",
    "NoCollisionFreePathError",
    "ProtocolError",
    "TraceError",
]


class LeafprobeError(Exception):
    """Base class of every error leafprobe raises on purpose."""


class ConfigError(LeafprobeError, ValueError):
    """A configuration value or a command-line option is not allowed."""


class InputDataError(LeafprobeError, ValueError):
    """Input data (images, poses, point clouds, traces) cannot be used as given."""


class ArtifactError(InputDataError):
    """A pipeline file (``leaves.json``, ``plan.json``, ...) does not follow its schema, or carries a
    schema version this leafprobe cannot read (``leafprobe.artifacts``).
    """


class StoreError(LeafprobeError):
    """A problem with the scan database."""


class ScanNotFoundError(StoreError):
    """The scan folder does not exist or is not a scan."""


class ScanExistsError(StoreError):
    """A scan with that id already exists and would be overwritten."""


class FilesetMissingError(StoreError):
    """A stage needs a fileset that an earlier stage has not written yet."""


class ScanLockedError(StoreError):
    """Another process holds a lock (a scan's writer, a stage of a scan, a robot).

    ``holder`` is what the lock file says about its holder: ``pid``, ``host``, ``since`` (ISO
    8601 UTC) and ``command``, or None when unknown.

    Parameters
    ----------
    message : str
        What is locked and how to fix it.
    holder : dict, optional
        What the lock file says about its holder (pid, host, command, since).
    """

    def __init__(self, message: str, *, holder: dict | None = None) -> None:
        super().__init__(message)
        self.holder = holder


class DeviceError(LeafprobeError):
    """A device (CNC, gimbal, camera, fluorometer) failed or refused a command."""


class DeviceNotConnectedError(DeviceError):
    """A device was used before ``connect()`` (or after ``close()``)."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer within its timeout."""


class FirmwareError(DeviceError):
    """The firmware answered with an error code.

    Parameters
    ----------
    message : str
        What went wrong and how to fix it.
    code : int, optional
        The firmware's error code.
    """

    def __init__(self, message: str, *, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class PositionLostError(DeviceError):
    """An alarm, reset or reconnect means the machine position is unknown: re-home."""


class WorkspaceLimitError(DeviceError, ValueError):
    """A target lies outside the configured workspace; nothing was moved."""


class PlanningError(LeafprobeError):
    """The planner cannot produce a safe plan for a request."""


class NoCollisionFreePathError(PlanningError):
    """No collision-free path exists between two poses."""


class ProtocolError(LeafprobeError, ValueError):
    """A fluorescence protocol is invalid or exceeds a device's limits."""


class TraceError(LeafprobeError, ValueError):
    """A fluorescence trace cannot be read or analysed."""

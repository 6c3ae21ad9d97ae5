"""The fluorometer interface (the JII Ambit sensor and its simulator)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

from leafprobe.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError, ProtocolError

if TYPE_CHECKING:  # the fluorescence package owns the protocol and trace types
    from leafprobe.fluorescence import FluorescenceProtocol, Trace

__all__ = ["Fluorometer", "DeviceError", "DeviceNotConnectedError", "DeviceTimeoutError", "ProtocolError"]


@runtime_checkable
class Fluorometer(Protocol):
    """A chlorophyll fluorescence sensor that runs a light protocol and returns a raw trace."""

    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Fluorometer": ...

    def __exit__(self, *exc: object) -> None: ...

    def identify(self) -> str:
        """The device's identification string (model, firmware version, serial)."""
        ...

    def run(self, protocol: "FluorescenceProtocol") -> "Trace":
        """Run ``protocol`` now and return the measured trace. Raises ProtocolError if the protocol
        exceeds the device's limits and cannot be split."""
        ...

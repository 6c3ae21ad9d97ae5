"""Lifecycle shared by every device backend: connect/close, context manager, connected check."""

from __future__ import annotations

import functools
import logging
from typing import Any, Callable, TypeVar

from leafprobe.errors import DeviceNotConnectedError

__all__ = ["DeviceBase", "require_connected"]

F = TypeVar("F", bound=Callable[..., Any])


def require_connected(method: F) -> F:
    """Decorator: raise :class:`DeviceNotConnectedError` when the device is not connected."""

    @functools.wraps(method)
    def wrapper(self: "DeviceBase", *args: Any, **kwargs: Any) -> Any:
        if not self.connected:
            raise DeviceNotConnectedError(
                f"{self.name}: not connected; call connect() first (or use it as a context manager)"
            )
        return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class DeviceBase:
    """Base class giving a backend its name, logger, ``connected`` flag and ``with`` support.

    Subclasses implement ``_connect()`` and ``_close()``.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.log = logging.LoggerAdapter(logging.getLogger(type(self).__module__), {"device": name})
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Open the connection to the device (idempotent)."""
        if not self._connected:
            self._connect()
            self._connected = True

    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._connected:
            try:
                self._close()
            finally:
                self._connected = False

    def _connect(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

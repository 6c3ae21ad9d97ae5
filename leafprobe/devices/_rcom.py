"""Shared plumbing of the RCOM device backends (``devices/*/rcom.py``)."""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

from leafprobe.devices._base import DeviceBase
from leafprobe.errors import DeviceNotConnectedError
from leafprobe.rcom import (RcomAuthError, RcomClient, RcomConnectionError, RcomError, client_token,
                            device_error_from)
from leafprobe.rcom import methods as M

__all__ = ["RcomDevice", "translate_errors", "IDEMPOTENT_METHODS"]

#: Methods a backend may send again after the link dropped mid-call (reads only, §10).
IDEMPOTENT_METHODS = frozenset({
    M.CNC_GET_POSITION, M.CNC_GET_RANGE, M.CNC_GET_INFO, M.CNC_IS_HOMED, M.CNC_IS_IDLE,
    M.GIMBAL_GET_POSITION, M.CAMERA_GET_INFO, M.FLUO_IDENTIFY, M.FLUO_GET_STATUS, M.CAMERA_GRAB_JPEG,
})


@contextlib.contextmanager
def translate_errors() -> Iterator[None]:
    """Re-raise an :class:`RcomError` as the leafprobe device error the node named in it."""
    try:
        yield
    except RcomError as err:
        translated = device_error_from(err)
        if translated is err:
            raise
        raise translated from err


class RcomDevice(DeviceBase):
    """A device backend talking to an RCOM node found through the registry.

    Parameters
    ----------
    topic : str
        Registry topic of the node (``"cnc"``, ``"gimbal"``).
    registry : str
        Registry ``HOST:PORT``.
    timeout_s : float
        Default per-call timeout, seconds (motions get an estimate-based timeout on top).
    name : str
        Device name for logs and messages.
    token : str, optional
        The rig's RCOM token (default: the default token file's, when it exists; see
        :func:`leafprobe.rcom._auth.client_token`).

    A call whose link was lost (the node restarted) is sent once more on a new connection, with the
    topic looked up again, when it is a read (:data:`IDEMPOTENT_METHODS`); a motion never is.
    """

    def __init__(self, *, topic: str, registry: str, timeout_s: float, name: str, token: str | None = None) -> None:
        super().__init__(name)
        self.topic = topic
        self.registry = registry
        self.timeout_s = float(timeout_s)
        self.token = token if token is not None else client_token(None)
        self._client: RcomClient | None = None

    def with_token_file(self, token_file: str | None) -> "RcomDevice":
        """Use the token of ``token_file`` (``[rig.rcom] token_file``; None: keep the default); returns self."""
        if token_file is not None:
            self.token = client_token(token_file)
        return self

    def new_client(self, address: str | None = None, *, timeout_s: float | None = None,
                   client_id: str | None = None) -> RcomClient:
        """A client of this device's node (by ``address``, else by topic) holding the rig's token."""
        t = self.timeout_s if timeout_s is None else timeout_s
        if address is not None:
            return RcomClient(address, timeout_s=t, client_id=client_id or self.name, token=self.token)
        return RcomClient(topic=self.topic, registry=self.registry, timeout_s=t, client_id=client_id or self.name,
                          token=self.token)

    def _connect(self) -> None:
        client = self.new_client()
        with translate_errors():
            client.connect()
        self._client = client
        try:
            self._on_connect()
        except BaseException:
            client.close()
            self._client = None
            raise

    def _on_connect(self) -> None:
        """Hook: read what the backend needs from the node once connected."""

    def _close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()

    def _call(self, method: str, params: dict | None = None, *, timeout_s: float | None = None) -> Any:
        if self._client is None:
            raise DeviceNotConnectedError(f"{self.name}: not connected; call connect() first")
        with translate_errors():
            try:
                return self._client.call(method, params, timeout_s=timeout_s)
            except RcomConnectionError as err:
                # the link dropped (node restarted, Wi-Fi hiccup): reads are safe to ask again once,
                # on a fresh connection (looked up again in the registry); motions never are
                if method not in IDEMPOTENT_METHODS or isinstance(err, RcomAuthError):
                    raise
                self.log.warning("%s: link to the node lost; asking again", method)
                return self._client.call(method, params, timeout_s=timeout_s)

    def _call_binary(self, method: str, params: dict | None = None, *, timeout_s: float | None = None) -> bytes:
        if self._client is None:
            raise DeviceNotConnectedError(f"{self.name}: not connected; call connect() first")
        with translate_errors():
            try:
                return self._client.call_binary(method, params, timeout_s=timeout_s)
            except RcomConnectionError as err:
                if method not in IDEMPOTENT_METHODS or isinstance(err, RcomAuthError):
                    raise
                self.log.warning("%s: link to the node lost; asking again", method)
                return self._client.call_binary(method, params, timeout_s=timeout_s)

    @property
    def address(self) -> str | None:
        """The node's ``HOST:PORT`` (after :meth:`connect`)."""
        return self._client.address if self._client is not None else None

"""RCOM error codes (librcom's JSON-RPC table plus leafprobe's application codes) and errors.

Codes below zero are librcom's (``RPCError.h``); codes above zero are application codes, as the
ROMI CNC uses ``1``. A node may add ``"data": {"type": "<leafprobe error class>"}`` to an error
object so that a leafprobe client can re-raise the precise device error (librcom clients ignore
the extra key).
"""

from __future__ import annotations

from typing import Any

from leafprobe import errors as _lp_errors
from leafprobe.errors import DeviceError, DeviceTimeoutError, LeafprobeError

__all__ = [
    "PARSE_ERROR",
    "INVALID_REQUEST",
    "METHOD_NOT_FOUND",
    "INVALID_PARAMS",
    "SEND_ERROR",
    "RECEIVE_ERROR",
    "RECEIVE_TIMEOUT",
    "LINK_CLOSED",
    "INTERNAL_ERROR",
    "NULL_METHOD",
    "INVALID_RESPONSE",
    "DEVICE_ERROR",
    "POSITION_LOST",
    "DEVICE_LOST",
    "DEVICE_TIMEOUT",
    "RcomError",
    "RcomTimeoutError",
    "RcomConnectionError",
    "RcomAuthError",
    "RcomInvalidParamsError",
    "RcomMethodNotFoundError",
    "RcomRemoteError",
    "RcomDeviceLostError",
    "error_from_response",
    "device_error_from",
]

# librcom (JSON-RPC) codes
PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
SEND_ERROR = -32603
RECEIVE_ERROR = -32604
RECEIVE_TIMEOUT = -32605  #: librcom ``kReceiveTimeout``
LINK_CLOSED = -32606
INTERNAL_ERROR = -32607
NULL_METHOD = -32000
INVALID_RESPONSE = -32001

# leafprobe application codes (> 0; ROMI's CNC uses 1 for its device errors)
DEVICE_ERROR = 1  #: the device refused or failed the command (firmware error)
POSITION_LOST = 2  #: alarm, reset or reconnect: the CNC must be homed again
DEVICE_LOST = 3  #: the node has lost its device (unplugged, port closed); reported until it recovers
DEVICE_TIMEOUT = 4  #: the device did not finish the command within the node's timeout


class RcomError(DeviceError):
    """An RCOM call failed. ``code`` is the RCOM/JSON-RPC error code, ``method`` the method called.

    Parameters
    ----------
    message : str
        What failed.
    code : int
        RCOM/JSON-RPC error code.
    method : str, optional
        The method called.
    data : object, optional
        The error's ``data`` field (e.g. the leafprobe error type a node named).
    """

    def __init__(self, message: str, *, code: int, method: str | None = None, data: Any = None) -> None:
        super().__init__(message)
        self.code = code
        self.method = method
        self.data = data


class RcomTimeoutError(RcomError, DeviceTimeoutError):
    """No answer within the call's timeout (librcom ``kReceiveTimeout``, -32605)."""


class RcomConnectionError(RcomError):
    """The end-point cannot be reached, the link closed, or the registry does not know the topic."""


class RcomAuthError(RcomConnectionError):
    """The end-point refused the handshake: no or wrong token (HTTP 401), a browser ``Origin``
    (403), or too many connections (503). ``status`` is the HTTP status.

    Parameters
    ----------
    message : str
        Why the handshake was refused.
    status : int
        The HTTP status of the refusal.
    code : int
        RCOM error code.
    method : str, optional
        The method called, if any.
    """

    def __init__(self, message: str, *, status: int, code: int = -32606, method: str | None = None) -> None:
        super().__init__(message, code=code, method=method)
        self.status = status


class RcomInvalidParamsError(RcomError, ValueError):
    """The node refused the parameters (-32602); nothing was done."""


class RcomMethodNotFoundError(RcomError):
    """The node does not serve that method (-32601)."""


class RcomDeviceLostError(RcomError):
    """The node has lost its device (application code 3); it says so until the device is back."""


class RcomRemoteError(RcomError):
    """Any other error reported by the node."""


_BY_CODE: dict[int, type[RcomError]] = {
    INVALID_PARAMS: RcomInvalidParamsError,
    METHOD_NOT_FOUND: RcomMethodNotFoundError,
    RECEIVE_TIMEOUT: RcomTimeoutError,
    LINK_CLOSED: RcomConnectionError,
    DEVICE_LOST: RcomDeviceLostError,
}


def error_from_response(method: str | None, error: Any) -> RcomError:
    """Build the :class:`RcomError` for a response's ``error`` object ``{code, message[, data]}``."""
    if not isinstance(error, dict):
        return RcomRemoteError(
            f"{method}: malformed error object {error!r}", code=INVALID_RESPONSE, method=method
        )
    try:
        code = int(error.get("code", INTERNAL_ERROR))
    except (TypeError, ValueError):
        code = INVALID_RESPONSE
    message = str(error.get("message", ""))
    cls = _BY_CODE.get(code, RcomRemoteError)
    text = message if method and message.startswith(f"{method}:") else f"{method}: {message}"
    return cls(f"{text} (RCOM code {code})", code=code, method=method, data=error.get("data"))


#: leafprobe error classes a node may name in ``error.data.type``.
_DEVICE_ERRORS = {
    name: getattr(_lp_errors, name)
    for name in (
        "DeviceError",
        "DeviceNotConnectedError",
        "DeviceTimeoutError",
        "FirmwareError",
        "PositionLostError",
        "WorkspaceLimitError",
        "ProtocolError",
    )
}


def device_error_from(err: RcomError) -> LeafprobeError:
    """Translate an :class:`RcomError` into the leafprobe device error the node named, if any.

    A node adds ``data.type`` (e.g. ``"WorkspaceLimitError"``, ``"PositionLostError"``) to its
    errors; a device backend re-raises that class so callers see the same errors as with a local
    device. Without a known type the :class:`RcomError` itself is returned.

    Parameters
    ----------
    err : RcomError
        The failed call's error.
    """
    kind = err.data.get("type") if isinstance(err.data, dict) else None
    cls = _DEVICE_ERRORS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        return err
    if cls is _lp_errors.FirmwareError:
        fw = err.data.get("firmware_code") if isinstance(err.data, dict) else None
        return cls(str(err), code=fw if isinstance(fw, int) else None)
    return cls(str(err))


def is_timeout(err: BaseException) -> bool:
    """Whether ``err`` is a timeout of any kind."""
    return isinstance(err, (TimeoutError, DeviceTimeoutError))

"""RCOM: ROMI's librcom wire protocol (registry + JSON-RPC over WebSocket), re-implemented.

Wire-compatible with librcom (``reference/robotics.md`` §6): a registry on port 10101 maps topics
to ``HOST:PORT`` (``register``, ``get``, ``unregister``); a node serves JSON requests
``{"id", "method", "params"}`` answered with ``result`` or ``error`` ``{code, message}`` (JSON-RPC
codes, see :mod:`leafprobe.rcom._errors`), and binary frames for JPEG images. The method names
of the robot's nodes are the constants of :mod:`leafprobe.rcom.methods`.

- :class:`RcomServer` + :class:`Method`: a method table served in a background thread.
- :class:`RcomClient`: a synchronous client (its event loop runs in a thread) with per-call
  timeouts, by address or by topic through the registry.
- :class:`RegistryServer`, :class:`RegistryClient`: the registry and its client;
  :func:`discover_registry`: librcom's UDP discovery (``who-has-the-registry-ip``).
- :class:`RegistrySession`: a node's registration kept alive by a heartbeat (leafprobe
  extension; the registry drops a node within seconds of its death).
- :class:`AccessPolicy` (:mod:`leafprobe.rcom._auth`): who may connect, checked at the handshake
  (browser ``Origin`` refused, the rig's token as ``Authorization: Bearer``, a connection cap);
  refusals raise :class:`RcomAuthError`; :func:`server_auth` builds a node's policy from the
  rig's token file, :func:`client_token` reads the token a client presents.
- The two nodes of the robot (``leafprobe node cnc``, ``leafprobe node gimbal``) are built in
  :mod:`leafprobe.rcom.nodes`; the devices they serve are opened by
  :mod:`leafprobe.devices.node_openers`, and the device backends that call them are
  ``leafprobe.devices.*.rcom`` (over :mod:`leafprobe.devices._rcom`).
"""

from leafprobe.rcom._auth import DEFAULT_MAX_CONNECTIONS, AccessPolicy, client_token, is_loopback, server_auth
from leafprobe.rcom._client import RcomClient
from leafprobe.rcom._errors import (
    RcomAuthError,
    RcomConnectionError,
    RcomDeviceLostError,
    RcomError,
    RcomInvalidParamsError,
    RcomMethodNotFoundError,
    RcomRemoteError,
    RcomTimeoutError,
    device_error_from,
)
from leafprobe.rcom._registry import (
    DEFAULT_REGISTRY_PORT,
    RegistryClient,
    RegistryServer,
    RegistrySession,
    discover_registry,
)
from leafprobe.rcom._server import InvalidParams, Method, RcomServer

__all__ = [
    "RcomClient",
    "RcomServer",
    "Method",
    "InvalidParams",
    "RegistryServer",
    "RegistryClient",
    "RegistrySession",
    "AccessPolicy",
    "DEFAULT_MAX_CONNECTIONS",
    "client_token",
    "server_auth",
    "is_loopback",
    "discover_registry",
    "DEFAULT_REGISTRY_PORT",
    "RcomError",
    "RcomTimeoutError",
    "RcomConnectionError",
    "RcomAuthError",
    "RcomInvalidParamsError",
    "RcomMethodNotFoundError",
    "RcomDeviceLostError",
    "RcomRemoteError",
    "device_error_from",
]

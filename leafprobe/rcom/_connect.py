"""Opening a WebSocket to an RCOM end-point (a node or the registry), as librcom peers expect it."""

from __future__ import annotations

import asyncio
from typing import Any

from leafprobe.rcom._auth import auth_headers
from leafprobe.rcom._errors import LINK_CLOSED, RECEIVE_TIMEOUT, RcomAuthError, RcomConnectionError, RcomTimeoutError
from leafprobe.rcom._loop import ws_uri
from leafprobe.rcom._server import MAX_FRAME_BYTES

__all__ = ["connect_ws"]


async def connect_ws(address: str, timeout_s: float, *, token: str | None = None) -> Any:
    """Open a WebSocket to ``HOST:PORT`` as librcom peers expect it (no compression, no proxy),
    with the ``Authorization: Bearer`` header when ``token`` is given.

    Raises
    ------
    RcomAuthError
        The end-point refused the handshake (token, Origin, connection cap); the message says why.
    """
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    uri = ws_uri(address)
    try:
        return await asyncio.wait_for(
            connect(uri, compression=None, proxy=None, ping_interval=None, max_size=MAX_FRAME_BYTES,
                    open_timeout=timeout_s, user_agent_header=None, additional_headers=auth_headers(token)),
            timeout_s,
        )
    except InvalidStatus as err:
        status = err.response.status_code
        reason = err.response.body.decode("utf-8", "replace").strip()[:300] if err.response.body else ""
        raise RcomAuthError(f"{uri} refused the connection (HTTP {status}): {reason or err}", status=status,
                            code=LINK_CLOSED) from None
    except asyncio.TimeoutError:
        raise RcomTimeoutError(f"connecting to {uri} timed out after {timeout_s:.1f} s",
                               code=RECEIVE_TIMEOUT) from None
    except OSError as err:
        raise RcomConnectionError(f"cannot connect to {uri}: {err}", code=LINK_CLOSED) from None
    except Exception as err:  # websockets.InvalidHandshake, InvalidURI, ...
        raise RcomConnectionError(f"cannot open a WebSocket to {uri}: {err}", code=LINK_CLOSED) from None

"""Who may talk to an RCOM end-point: the shared-secret token, the Origin check, the connection cap.

Every leafprobe RCOM server (the registry and each node) checks the WebSocket opening handshake
*before* any frame is read:

- **Origin.** A browser always sends ``Origin`` on a WebSocket handshake; librcom, PyPI ``rcom``
  and leafprobe's own clients never do. A handshake with an ``Origin`` not listed with
  ``--allow-origin`` is refused with HTTP 403, so a web page open on the controller cannot reach
  the robot through ``ws://127.0.0.1:10101``.
- **Token.** When the server has a token and requires it, the handshake must carry the header
  ``Authorization: Bearer <token>``, else HTTP 401. A browser cannot set that header on a
  WebSocket, a second guard against web pages.
- **Connection cap.** Beyond ``max_connections`` open connections a handshake gets HTTP 503.

When a token is required (see :func:`server_auth`): binding beyond loopback always requires one
(generated at first start into a 0600 file), unless ``--no-auth``; on loopback a token is required
only when one is configured explicitly (``--token-file`` or ``[rig.rcom] token_file``).
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from leafprobe.errors import ConfigError

logger = logging.getLogger(__name__)

__all__ = ["AccessPolicy", "ServerAuth", "server_auth", "client_token", "default_token_path", "ensure_token",
           "read_token", "is_loopback", "auth_headers", "AUTH_HEADER", "DEFAULT_MAX_CONNECTIONS"]

#: The handshake header that carries the token (``Bearer <token>``).
AUTH_HEADER = "Authorization"
#: Open connections a node accepts at most (the registry: twice that).
DEFAULT_MAX_CONNECTIONS = 32
#: Shortest token accepted from a file (characters).
_MIN_TOKEN_CHARS = 16


def default_token_path() -> Path:
    """``$XDG_CONFIG_HOME/leafprobe/rcom.token`` (``~/.config/leafprobe/rcom.token``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "leafprobe" / "rcom.token"


def read_token(path: str | Path) -> str:
    """The token stored in ``path``.

    Raises
    ------
    ConfigError
        The file is missing, readable by group or others, empty or too short.
    """
    p = Path(path).expanduser()
    try:
        st = p.stat()
        text = p.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise ConfigError(f"RCOM token file '{p}' does not exist; start a node bound beyond 127.0.0.1 once to "
                          "generate it, or copy it from the controller (mode 0600)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read the RCOM token file '{p}': {err}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"RCOM token file '{p}' is readable by other users (mode {stat.S_IMODE(st.st_mode):o}); "
                          f"run `chmod 600 {p}`")
    if len(text) < _MIN_TOKEN_CHARS or any(c.isspace() for c in text):
        raise ConfigError(f"RCOM token file '{p}' does not hold a token (one word of at least {_MIN_TOKEN_CHARS} "
                          "characters); delete it to have a new one generated")
    return text


def ensure_token(path: str | Path) -> str:
    """The token in ``path``, generated first (random, mode 0600, folder 0700) when it does not exist."""
    p = Path(path).expanduser()
    if not p.exists():
        p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(secrets.token_urlsafe(32) + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.link(tmp, p)  # appears complete or not at all; fails if another node made it first
            logger.warning("generated a new RCOM token in %s; give it to every client and node of this rig "
                           "(copy the file, mode 0600, or point [rig.rcom] token_file at it)", p)
        except FileExistsError:
            pass
        except OSError as err:
            raise ConfigError(f"cannot create the RCOM token file '{p}': {err.strerror}; pass --token-file") from None
        finally:
            tmp.unlink(missing_ok=True)
    return read_token(p)


def client_token(token_file: str | Path | None) -> str | None:
    """The token a client sends: from ``token_file`` if given (it must exist), else from the
    default file if it exists, else None (no token: fine against a loopback end-point without one).

    Parameters
    ----------
    token_file : str or Path, optional
        The token file (None: the default token file, if it exists).
    """
    if token_file is not None:
        return read_token(token_file)
    path = default_token_path()
    return read_token(path) if path.exists() else None


def auth_headers(token: str | None) -> dict[str, str]:
    """The handshake headers of a client holding ``token``."""
    return {AUTH_HEADER: f"Bearer {token}"} if token else {}


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the end-point on this machine.

    Parameters
    ----------
    host : str
        Host name or address.
    """
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _presented_token(headers: Mapping[str, Any]) -> str | None:
    value = headers.get(AUTH_HEADER)
    if not value:
        return None
    scheme, _, token = str(value).partition(" ")
    return token.strip() if scheme.lower() == "bearer" else None


@dataclass(frozen=True)
class AccessPolicy:
    """What a server accepts at the handshake.

    Parameters
    ----------
    token : str, optional
        The shared secret; a client presenting it "holds the token".
    require_token : bool
        Refuse handshakes without the token (HTTP 401).
    allow_origins : tuple of str
        ``Origin`` values accepted (exact match); any other ``Origin`` gets HTTP 403.
    max_connections : int
        Open connections at most (HTTP 503 beyond).
    """

    token: str | None = None
    require_token: bool = False
    allow_origins: tuple[str, ...] = ()
    max_connections: int = DEFAULT_MAX_CONNECTIONS

    def __post_init__(self) -> None:
        if self.require_token and not self.token:
            raise ValueError("require_token needs a token")
        if self.max_connections < 1:
            raise ValueError(f"max_connections must be >= 1, got {self.max_connections}")

    def holds_token(self, headers: Mapping[str, Any]) -> bool:
        """Whether the handshake ``headers`` carry this policy's token (constant-time compare)."""
        presented = _presented_token(headers)
        if self.token is None or presented is None:
            return False
        return hmac.compare_digest(presented.encode(), self.token.encode())

    def refusal(self, headers: Mapping[str, Any], open_connections: int) -> tuple[int, str] | None:
        """``(HTTP status, reason)`` if the handshake must be refused, else None."""
        origin = headers.get("Origin")
        if origin is not None and origin not in self.allow_origins:
            return 403, (f"Origin {origin!r} is not allowed: browsers may not drive the robot; start the node "
                         "with --allow-origin ORIGIN to allow one page")
        if self.require_token and not self.holds_token(headers):
            why = "a wrong token" if _presented_token(headers) else "no token"
            return 401, (f"this RCOM end-point requires the rig's token and the handshake carried {why}; "
                         "set [rig.rcom] token_file (or copy the token file to ~/.config/leafprobe/rcom.token)")
        if open_connections >= self.max_connections:
            return 503, f"too many connections ({open_connections}, at most {self.max_connections}); try again later"
        return None


@dataclass(frozen=True)
class ServerAuth:
    """The start-up decision of :func:`server_auth`: the policy and what to say about it."""

    policy: AccessPolicy
    token_file: Path | None
    notice: str | None = None


def server_auth(host: str, *, token_file: str | Path | None = None, no_auth: bool = False,
                allow_origins: tuple[str, ...] = (), max_connections: int = DEFAULT_MAX_CONNECTIONS) -> ServerAuth:
    """Decide whether a server bound to ``host`` requires the token.

    Parameters
    ----------
    host : str
        The interface the server binds.
    token_file : path, optional
        An explicitly configured token file (``--token-file``, ``[rig.rcom] token_file``): the token
        is then required even on loopback (generated if the file does not exist).
    no_auth : bool
        ``--no-auth``: require no token (ROMI's own clients cannot send one); a token file that
        exists is still read, so that only its holders may replace a registered topic.
    allow_origins, max_connections
        See :class:`AccessPolicy`.

    Returns
    -------
    ServerAuth
        ``notice`` is the loud start-up warning of ``--no-auth``.
    """
    explicit = token_file is not None
    path = Path(token_file).expanduser() if explicit else default_token_path()
    common = {"allow_origins": tuple(allow_origins), "max_connections": max_connections}
    if no_auth:
        token = read_token(path) if path.exists() else None
        notice = (f"RCOM AUTHENTICATION IS OFF (--no-auth): any program that can reach {host} may move the robot. "
                  "Use it only for ROMI's own clients on a closed network.")
        return ServerAuth(AccessPolicy(token, False, **common), path if token else None, notice)
    if is_loopback(host) and not explicit:
        return ServerAuth(AccessPolicy(None, False, **common), None)
    token = ensure_token(path)
    return ServerAuth(AccessPolicy(token, True, **common), path)

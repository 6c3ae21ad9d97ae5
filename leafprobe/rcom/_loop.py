"""An asyncio event loop running in a background thread, for the synchronous RCOM classes."""

from __future__ import annotations

import asyncio
import threading
from typing import Any, Coroutine, TypeVar

T = TypeVar("T")

__all__ = ["LoopThread", "close_server", "parse_address", "ws_uri"]


class LoopThread:
    """Own one event loop in a daemon thread; run coroutines on it from ordinary code.

    Parameters
    ----------
    name : str
        Thread name (shows up in logs and debuggers).
    """

    def __init__(self, name: str) -> None:
        self.loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self._thread.start()
        self._ready.wait()

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.call_soon(self._ready.set)
        self.loop.run_forever()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and not self.loop.is_closed()

    def run(self, coro: Coroutine[Any, Any, T], timeout: float | None = None) -> T:
        """Run ``coro`` on the loop and wait for its result (``timeout`` seconds, None = forever)."""
        if threading.current_thread() is self._thread:
            coro.close()
            raise RuntimeError("LoopThread.run() called from its own loop thread (would deadlock)")
        future = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return future.result(timeout)
        except BaseException:
            future.cancel()
            raise

    def stop(self) -> None:
        """Cancel what is left on the loop, stop it and join the thread (idempotent)."""
        if self.loop.is_closed():
            return
        if self._thread.is_alive():

            async def _shutdown() -> None:
                tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
                for t in tasks:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)

            try:
                asyncio.run_coroutine_threadsafe(_shutdown(), self.loop).result(5.0)
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(5.0)
        if not self._thread.is_alive():
            self.loop.close()


def close_server(loop: LoopThread, server: Any, *, before: Any = None, wait_s: float = 3.0) -> None:
    """Close a websockets ``server`` running on ``loop`` (best effort), then stop the loop.

    ``before`` (a callable, e.g. closing a UDP transport) runs on the loop first. Errors during
    shutdown are swallowed: closing must not hide the error that led to it.
    """

    async def _close() -> None:
        if before is not None:
            before()
        server.close()
        try:
            await asyncio.wait_for(server.wait_closed(), wait_s)
        except asyncio.TimeoutError:
            pass

    try:
        loop.run(_close(), timeout=wait_s + 2.0)
    except Exception:  # noqa: BLE001 - shutdown is best effort
        pass
    loop.stop()


def parse_address(address: str, *, default_port: int | None = None) -> tuple[str, int]:
    """Split ``"HOST:PORT"`` (or ``"ws://HOST:PORT"``) into host and port.

    Raises
    ------
    ValueError
        The address has no valid port.
    """
    text = address.strip()
    for prefix in ("ws://", "wss://"):
        if text.startswith(prefix):
            text = text[len(prefix):]
    text = text.rstrip("/")
    host, sep, port = text.rpartition(":")
    if not sep:
        if default_port is None:
            raise ValueError(f"address {address!r} has no port; write HOST:PORT")
        return text, default_port
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"address {address!r} has an invalid port {port!r}; write HOST:PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"address {address!r}: port {p} is outside 0-65535")
    return host.strip("[]") or "127.0.0.1", p


def ws_uri(address: str) -> str:
    """``"HOST:PORT"`` -> ``"ws://HOST:PORT"``."""
    host, port = parse_address(address)
    if ":" in host:
        host = f"[{host}]"
    return f"ws://{host}:{port}"

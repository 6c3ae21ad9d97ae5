"""Start RCOM nodes as subprocesses (``leafprobe node ... --json``) and stop them cleanly.

Used by the end-to-end tests and the benchmark; also handy to bring a simulated robot up from a
script::

    with start_nodes(extra_cnc=["--device", "sim"]) as nodes:
        ... RcomCNC(registry=nodes.registry) ...
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Iterator, Sequence

from leafprobe.errors import DeviceTimeoutError, LeafprobeError

__all__ = ["NodeProcess", "spawn_node", "wait_ready", "start_node", "RobotNodes", "start_nodes", "free_port"]


@dataclass
class NodeProcess:
    """A running ``leafprobe node`` subprocess and the address it announced."""

    kind: str
    process: subprocess.Popen
    address: str

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait (then SIGKILL); returns the exit code."""
        p = self.process
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for stream in (p.stdout, p.stderr):
            if stream is not None:
                stream.close()
        return p.returncode


def _command() -> list[str]:
    return [sys.executable, "-c", "from leafprobe.cli import run; run()"]


def spawn_node(kind: str, args: Sequence[str] = (), *, env: dict | None = None) -> subprocess.Popen:
    """Start ``leafprobe node KIND ARGS --json`` without waiting (see :func:`wait_ready`)."""
    cmd = _command() + ["node", kind, *args, "--json"]
    full_env = dict(os.environ if env is None else env)
    full_env.setdefault("PYTHONUNBUFFERED", "1")
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=full_env, text=True)


def wait_ready(kind: str, p: subprocess.Popen, *, timeout_s: float = 60.0) -> NodeProcess:
    """Wait for a spawned node's ready line ``{"address": ...}``.

    Raises
    ------
    DeviceTimeoutError
        The node did not announce itself within ``timeout_s`` (it is killed).
    LeafprobeError
        The node exited before it was ready (its stderr is in the message).
    """
    sel = selectors.DefaultSelector()
    assert p.stdout is not None
    sel.register(p.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                p.kill()
                p.wait(5)
                raise DeviceTimeoutError(f"`leafprobe node {kind}` did not become ready within {timeout_s:.0f} s: "
                                         f"{(p.stderr.read() if p.stderr else '')[-2000:]}")
            if not sel.select(min(remaining, 0.5)):
                if p.poll() is not None:
                    break
                continue
            line = p.stdout.readline()
            if not line:
                break
            try:
                info = json.loads(line)
            except ValueError:
                continue
            if isinstance(info, dict) and "address" in info:
                return NodeProcess(kind, p, info["address"])
        p.wait(5)
        err = p.stderr.read() if p.stderr else ""
        raise LeafprobeError(f"`leafprobe node {kind}` exited with code {p.returncode} before it was ready: "
                             f"{err[-2000:]}")
    finally:
        sel.close()


def start_node(kind: str, args: Sequence[str] = (), *, timeout_s: float = 60.0,
               env: dict | None = None) -> NodeProcess:
    """Start ``leafprobe node KIND ARGS --json`` and wait for its ready line (see :func:`wait_ready`)."""
    return wait_ready(kind, spawn_node(kind, args, env=env), timeout_s=timeout_s)


@dataclass
class RobotNodes:
    """The registry and the nodes started by :func:`start_nodes` (``processes`` by name)."""

    registry: str
    processes: dict[str, NodeProcess]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now (bind to 0, read it, release it)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def start_nodes(*, cnc: Sequence[str] | None = ("--device", "sim"),
                gimbal: Sequence[str] | None = ("--device", "sim"),
                extra: dict[str, tuple[str, Sequence[str]]] | None = None, timeout_s: float = 60.0,
                env: dict | None = None) -> Iterator[RobotNodes]:
    """Start a registry and the CNC and gimbal nodes on 127.0.0.1; stop them on exit.

    All processes start in parallel: the registry gets a free port chosen here and the nodes wait
    for it (``--registry-wait``). Give ``None`` for a node not to start it; ``extra`` adds more
    nodes as ``{name: (kind, args)}`` (e.g. a second CNC node under another ``--topic``).
    """
    port = free_port()
    registry = f"127.0.0.1:{port}"
    wanted: dict[str, tuple[str, Sequence[str]]] = {}
    if cnc is not None:
        wanted["cnc"] = ("cnc", cnc)
    if gimbal is not None:
        wanted["gimbal"] = ("gimbal", gimbal)
    wanted.update(extra or {})
    spawned: dict[str, tuple[str, subprocess.Popen]] = {"registry": ("registry", spawn_node(
        "registry", ["--port", str(port)], env=env))}
    for name, (kind, args) in wanted.items():
        spawned[name] = (kind, spawn_node(kind, ["--registry", registry, "--registry-wait", str(timeout_s), *args],
                                          env=env))
    procs: dict[str, NodeProcess] = {}
    try:
        for name, (kind, p) in spawned.items():
            procs[name] = wait_ready(kind, p, timeout_s=timeout_s)
        yield RobotNodes(registry, procs)
    finally:
        for name in reversed(list(spawned)):
            if name in procs:
                procs[name].stop()
            else:
                p = spawned[name][1]
                if p.poll() is None:
                    p.kill()
                    p.wait(5)
                for stream in (p.stdout, p.stderr):
                    if stream is not None:
                        stream.close()

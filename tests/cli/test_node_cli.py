"""``leafprobe node ...`` error paths through CliRunner (the running nodes are tested in tests/rcom)."""

from __future__ import annotations

import socket

from typer.testing import CliRunner

from leafprobe.cli import app

runner = CliRunner()


def test_node_help_lists_the_three_nodes():
    result = runner.invoke(app, ["node", "--help"])
    assert result.exit_code == 0
    for name in ("registry", "cnc", "gimbal"):
        assert name in result.output


def test_bad_device_is_refused():
    result = runner.invoke(app, ["node", "cnc", "--device", "none"])
    assert result.exit_code == 2
    assert "must be 'sim' or a pyserial URL" in result.output


def test_registry_port_in_use():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        result = runner.invoke(app, ["node", "registry", "--port", str(port)])
    assert result.exit_code == 2
    assert "cannot bind the registry" in result.output


def test_node_without_registry_fails_cleanly():
    with socket.socket() as s:  # a port with nothing behind it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    result = runner.invoke(app, ["node", "cnc", "--registry", f"127.0.0.1:{port}", "--registry-wait", "0.3"])
    assert result.exit_code == 2
    assert "is not reachable" in result.output

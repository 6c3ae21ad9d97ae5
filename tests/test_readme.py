"""The README stays true: its configuration example loads, its commands exist."""

from __future__ import annotations

import re
from pathlib import Path

from typer.testing import CliRunner

from leafprobe.cli import app
from leafprobe.config import load_config

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_configuration_example_is_valid(tmp_path):
    block = re.search(r"```toml\n(.*?)```", README.read_text(), re.S).group(1)
    f = tmp_path / "rig.toml"
    f.write_text(block)
    cfg = load_config(f)
    assert cfg.rig.cnc.backend == "serial" and cfg.rig.camera.backend == "rcom"
    assert not cfg.rig.simulated


def test_every_command_in_the_readme_table_exists():
    commands = set(re.findall(r"^\| `leafprobe ([a-z]+)", README.read_text(), re.M))
    assert {"scan", "reconstruct", "segment", "plan", "probe", "analyze", "view", "demo"} <= commands
    for name in commands:
        r = CliRunner().invoke(app, [name, "--help"])
        assert r.exit_code == 0, (name, r.output)

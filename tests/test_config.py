"""Configuration: defaults, TOML loading, and errors that name the key."""

from __future__ import annotations

import pytest

from leafprobe.config import Config, load_config
from leafprobe.errors import ConfigError


def test_defaults_are_a_simulated_rig():
    cfg = Config()
    assert cfg.rig.simulated
    assert cfg.scan.views == 80
    assert cfg.rig.workspace.to_workspace().contains([[0.375, 0.35, -0.1]]).all()


def test_load_from_file_and_cwd(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text('[rig.cnc]\nbackend = "serial"\nport = "socket://127.0.0.1:5000"\n[scan]\nradius_m = 0.25\n')
    cfg = load_config(f)
    assert cfg.rig.cnc.backend == "serial" and cfg.rig.cnc.port.startswith("socket://")
    assert cfg.scan.radius_m == 0.25
    assert not cfg.rig.simulated
    (tmp_path / "leafprobe.toml").write_text("[scan]\nsettle_s = 2.0\n")
    assert load_config(cwd=tmp_path).scan.settle_s == 2.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("[scan]\nradius = 1\n", r"unknown key 'scan.radius'"),
        ("[scan]\nradius_m = -1\n", r"invalid value for 'scan.radius_m': -1"),
        ('[rig.cnc]\nbackend = "usb"\n', r"rig.cnc"),
        ("[rig.workspace]\nx_m = [1.0, 0.0]\n", r"min < max"),
        ("version = '7'\n", r"version"),
        ("not toml ===", r"not valid TOML"),
    ],
)
def test_bad_values_name_the_key(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(f)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")

"""The device factory (leafprobe/devices/factory.py)."""

from __future__ import annotations

from leafprobe.config import Config, RigConfig
from leafprobe.devices.camera.frontend import Camera
from leafprobe.devices.cnc.frontend import CNC
from leafprobe.devices.cnc.sim import SimCNC
from leafprobe.devices.gimbal.frontend import Gimbal
from leafprobe.devices.factory import open_cnc, open_rig
from leafprobe.devices.gimbal.sim import SimGimbal


def test_sim_rig_shares_one_twin():
    rig = open_rig(RigConfig(), fluorometer=False)
    assert isinstance(rig.cnc, CNC) and isinstance(rig.gimbal, Gimbal) and isinstance(rig.camera, Camera)
    assert isinstance(rig.cnc.backend, SimCNC) and isinstance(rig.gimbal.backend, SimGimbal)
    assert rig.twin is not None and rig.cnc.backend.twin is rig.twin and rig.camera.backend.twin is rig.twin
    assert rig.clock is rig.twin.clock and rig.ambit is None
    with rig:
        assert all(d.connected for d in rig.devices)
        rig.cnc.home()
        rig.cnc.move_to([0.1, 0.2, -0.05])
        assert list(rig.twin.current_position()) == [0.1, 0.2, -0.05]
    assert not any(d.connected for d in rig.devices)


def test_sim_cnc_uses_the_rig_config():
    cfg = Config.model_validate({"rig": {"speed_m_s": 0.02, "workspace": {"x_m": [0.0, 0.5]}}}).rig
    cnc = open_cnc(cfg)
    assert cnc.speed_m_s == 0.02 and cnc.workspace.x_m == (0.0, 0.5)
    with cnc:  # the simulated machine reaches the configured workspace
        assert cnc.workspace.x_m == (0.0, 0.5) and cnc.max_speed_m_s == 0.2


def test_open_rig_assembles_the_twin_of_the_plant_asked_for():
    """The one rig builder places the asked plant on the configured scan path and moves its leaves."""
    import numpy as np

    from leafprobe.devices.factory import SimPlant, open_twin

    cfg = Config.model_validate({"scan": {"center_m": [0.4, 0.35]}})
    rig = open_rig(cfg, plant=SimPlant("chenopodium", seed=3, leaves=5, scale=0.25), fluorometer=False)
    plant = rig.twin.plant
    assert plant.kind == "chenopodium" and len(plant.leaves) == 5
    assert rig.camera.backend.twin is rig.twin and rig.twin.intrinsics.width == round(cfg.rig.intrinsics.width * 0.25)
    assert np.allclose(plant.center_m, [0.4, 0.35])
    still = open_twin(cfg, SimPlant("chenopodium", seed=3, leaves=5))
    moved = open_twin(cfg, SimPlant("chenopodium", seed=3, leaves=5, leaf_shift_m=0.01, movement_seed=1))
    assert np.array_equal(still.plant.mesh.vertices, plant.mesh.vertices)
    assert not np.array_equal(moved.plant.mesh.vertices, still.plant.mesh.vertices)


def test_a_real_rig_has_no_twin():
    cfg = Config.model_validate({"rig": {"cnc": {"backend": "serial", "port": "loop://"},
                                         "gimbal": {"backend": "serial", "port": "loop://"},
                                         "camera": {"backend": "rcom", "topic": "camera"}}})
    rig = open_rig(cfg, fluorometer=False)
    assert rig.twin is None

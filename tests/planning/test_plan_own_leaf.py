"""The head never presses into the target leaf itself: the pilea-500 case of ``bench_reach``.

On twin pilea seed 500 (8 leaves) the segmentation put the petiole under the blade's centre into
leaf 2 (true leaf 1), and the leaf is an umbrella tilted 23 degrees: the measurement location
down the slope had its sensor body reach 4-6 mm into the blade's centre and the petiole's top
under it, hidden from the planner because the whole leaf (and the petiole with it) was exempt.
The planner's inputs are those of that scan: the leaf's record of ``leaves.json``
(``data/pilea500_leaf2.json``), the occupancy (``pointcloud/voxels.npz`` pooled to 4 mm) and the
leaf's segmented points (``data/pilea500_scan.npz``, 10 um units); the truth is the twin's mesh.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from leafprobe.config import Config
from leafprobe.planning import Occupancy, PlannerSettings, plan_leaves
from leafprobe.planning._core import LeafGeometry
from leafprobe.planning._occupancy import densify

DATA = Path(__file__).parent / "data" / "pilea500_leaf2.json"
SCAN = Path(__file__).parent / "data" / "pilea500_scan.npz"


@pytest.fixture(scope="module")
def case():
    import trimesh

    from leafprobe.sim.plants import generate_plant

    cfg = Config()
    plant = generate_plant("pilea", seed=500, leaves=8, center_m=cfg.scan.center_m, base_z_m=cfg.scan.plant_base_z_m)
    pts, face = trimesh.sample.sample_surface(plant.mesh, 40000, seed=0)
    ids = np.asarray(plant.face_leaf_id)[face]
    leaf = json.loads(DATA.read_text())
    surface = np.asarray(leaf["surface_m"])
    true_leaf = int(ids[ids >= 0][np.argmin(np.linalg.norm(pts[ids >= 0] - surface, axis=1))])
    scan = np.load(SCAN)
    leaf_points = scan["leaf_points_10um"] * 1e-5
    # the segmented leaf's points that lie on the true petiole (not on the blade)
    from scipy.spatial import cKDTree

    nearest = cKDTree(pts).query(leaf_points)[1]
    petiole_end = leaf_points[ids[nearest] < 0]
    geom = LeafGeometry(np.array([q["point_m"] for q in leaf["locations"]]),
                        np.array([q["normal"] for q in leaf["locations"]]), np.asarray(leaf["outline_m"]),
                        leaf_points)
    kin = cfg.rig.kinematics.to_kinematics()
    s = PlannerSettings.from_params(cfg.plan, center_xy=cfg.scan.center_m, speed_m_s=cfg.rig.speed_m_s,
                                    optic_offset_m=kin.optic_offset_m)
    return dict(pts=pts, ids=ids, true_leaf=true_leaf, leaf=leaf, geom=geom, kin=kin, s=s,
                ws=cfg.rig.workspace.to_workspace(), occ=Occupancy(scan["occupied_10um"] * 1e-5, cell_m=float(scan["cell_m"])),
                petiole_end=petiole_end)


def _plan(case, s):
    leaf = case["leaf"]
    return plan_leaves([leaf["id"]], [leaf["surface_m"]], [leaf["normal"]], settings=s, workspace=case["ws"],
                       kinematics=case["kin"], occupancy=case["occ"], geometry=[case["geom"]])


def _closest_to_truth(case, plan):
    """Smallest gap (metres) of the turning bodies, over the sensor leg and every location's pose and
    hop, to the true plant with and without the target's blade: the benchmark's count."""
    s = case["s"]
    (t,) = plan["targets"]
    seg = next(g for g in plan["segments"] if g["to_pose"] == "sensor")
    locs = np.array([q["position"] for q in t["locations"]])
    axis = np.asarray(t["sensor"]["position"]) - np.asarray(t["surface_m"])
    axis /= np.linalg.norm(axis)
    at = np.concatenate([densify(np.asarray(seg["waypoints"]), 0.002), locs, locs + t["hop_mm"] / 1000.0 * axis])
    pan, tilt = np.full(len(at), t["sensor"]["pan"]), np.full(len(at), t["sensor"]["tilt"])
    others = case["pts"][case["ids"] != case["true_leaf"]]
    return (float(s.head.points_clearance(others, at, pan, tilt).min()),
            float(s.head.points_clearance(case["pts"], at, pan, tilt).min()))


def test_the_segmented_petiole_is_in_the_leaf(case):
    # the set-up holds what made the case: the petiole's end lies right under the blade's centre
    assert len(case["petiole_end"]) > 100
    assert np.ptp(case["petiole_end"][:, 2]) > 0.005


def test_the_head_keeps_off_the_target_leaf_and_its_petiole(case):
    plan = _plan(case, case["s"])
    assert len(plan["targets"]) == 1, plan["unreachable"]
    others, whole = _closest_to_truth(case, plan)
    assert others >= 0.0  # the benchmark's collision test: the true plant without the target's blade
    assert whole >= 0.0  # nor into the blade itself
    # without the check on the leaf's own sheet (the whole leaf exempt, as before) the head did
    # reach into it: the set-up would catch the old planner
    loose = _plan(case, dataclasses.replace(case["s"], leaf_clearance_m=-1.0))
    assert min(_closest_to_truth(case, loose)) < 0.0

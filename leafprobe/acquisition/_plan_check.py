"""The plan is checked before the robot moves: a ``plan.json`` is untrusted input.

:func:`check_plan` looks at every waypoint of every segment before the probe's first move and
refuses the whole plan, naming the leaf and the segment, if any waypoint is

- not a finite number (NaN, infinity, a string, a wrong shape),
- outside the CNC workspace once mapped through the head kinematics (``HeadKinematics.cnc_position``),
- too close to the plant: the planner's own occupancy (``planning.read_occupancy``). A ``global``
  leg must keep the head sphere's clearance (``head_radius_m + clearance_m``, as the planner's
  ``check_waypoints``) and stay out of the keep-out cylinder; an ``approach``/``retreat`` leg may
  enter the keep-out and come near its own leaf, but its gimbal centre must stay
  ``[plan.head] body_radius_m`` from every part of the plant outside that leaf's exempt ball
  (``target_exempt_radius_m`` around the leaf centroid), the core of the planner's final-leg test.

The targets' poses (photo and sensor position, pan and tilt) must be finite too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from leafprobe.errors import InputDataError
from leafprobe.geometry import HeadKinematics, Workspace
from leafprobe.config import PlanParams
from leafprobe.store import LEAVES, PLAN

__all__ = ["check_plan"]


def _where(k: int, seg: dict) -> str:
    kind, to_pose = seg.get("kind"), seg.get("to_pose")
    leaf = seg.get("to_leaf") if kind == "global" else seg.get("from_leaf")
    what = f"leaf {leaf}" if leaf is not None else "the final move"
    return f"segment {k} ({kind} to {to_pose}) of {what}"


def _finite_array(value: Any, shape: tuple[int, ...] | None, what: str, scan_id: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputDataError(f"plan of scan '{scan_id}': {what} is not numeric; nothing was moved, re-run `leafprobe plan`") from None
    if shape is not None and (arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape))):
        raise InputDataError(f"plan of scan '{scan_id}': {what} has shape {list(arr.shape)}, expected "
                             f"{['N' if s is None else s for s in shape]}; nothing was moved, re-run `leafprobe plan`")
    if not np.all(np.isfinite(arr)):
        raise InputDataError(f"plan of scan '{scan_id}': {what} is not finite (NaN or infinity); "
                             "nothing was moved, re-run `leafprobe plan`")
    return arr


def check_plan(plan: Any, *, scan_id: str, workspace: Workspace, kinematics: HeadKinematics,
               occupancy: Any = None, keepout: Any = None, required_m: float = 0.045,
               near_leaf_m: float = 0.02, exempt_radius_m: float = 0.06, step_m: float = 0.005) -> None:
    """Refuse a plan the robot must not execute (see the module docstring); nothing is moved here.

    Parameters
    ----------
    plan : dict
        The parsed ``plan.json``.
    scan_id : str
        For the messages.
    workspace : Workspace
        The CNC workspace (CNC frame, metres).
    kinematics : HeadKinematics
        Maps the plan's gimbal-centre waypoints to CNC positions.
    occupancy : Occupancy, optional
        The plant (``planning.read_occupancy``); without it only finiteness and workspace are checked.
    keepout : KeepOut, optional
        The plant's keep-out cylinder; ``global`` legs must not cross it.
    required_m : float
        Clearance of a ``global`` leg's gimbal centre from the plant, metres.
    near_leaf_m : float
        Clearance of an ``approach``/``retreat`` leg's gimbal centre from the plant outside the
        target leaf's exempt ball, metres.
    exempt_radius_m : float
        Radius of that ball around the target leaf's centroid, metres.
    step_m : float
        Sampling step along each leg, metres.

    Raises
    ------
    InputDataError
        The plan is malformed or unsafe; the message names the leaf and the segment.
    """
    from leafprobe.planning import crosses_exact, densify

    if not isinstance(plan, dict) or not isinstance(plan.get("segments", []), list) \
            or not isinstance(plan.get("targets", []), list):
        raise InputDataError(f"plan of scan '{scan_id}' is not a plan (needs lists 'targets' and 'segments'); "
                             "re-run `leafprobe plan`")
    centroids: dict[Any, np.ndarray] = {}
    for t in plan.get("targets", []):
        if not isinstance(t, dict) or not isinstance(t.get("leaf_id"), int) or isinstance(t.get("leaf_id"), bool):
            raise InputDataError(f"plan of scan '{scan_id}': a target has no integer leaf_id; re-run `leafprobe plan`")
        lid = t["leaf_id"]
        for pose in ("photo", "sensor"):
            p = t.get(pose)
            if not isinstance(p, dict):
                raise InputDataError(f"plan of scan '{scan_id}': leaf {lid} has no {pose} pose; re-run `leafprobe plan`")
            _finite_array(p.get("position"), (3,), f"the {pose} position of leaf {lid}", scan_id)
            _finite_array([p.get("pan"), p.get("tilt")], (2,), f"the {pose} angles of leaf {lid}", scan_id)
        if t.get("centroid_m") is not None:
            centroids[lid] = _finite_array(t["centroid_m"], (3,), f"the centroid of leaf {lid}", scan_id)
    for k, seg in enumerate(plan.get("segments", [])):
        if not isinstance(seg, dict):
            raise InputDataError(f"plan of scan '{scan_id}': segment {k} is not an object; re-run `leafprobe plan`")
        where = _where(k, seg)
        w = _finite_array(seg.get("waypoints"), (None, 3), f"the waypoints of {where}", scan_id)
        if len(w) == 0:
            raise InputDataError(f"plan of scan '{scan_id}': {where} has no waypoint; re-run `leafprobe plan`")
        cnc = np.array([kinematics.cnc_position(p) for p in w])
        outside = np.flatnonzero(~workspace.contains(cnc))
        if len(outside):
            i = int(outside[0])
            raise InputDataError(
                f"plan of scan '{scan_id}': waypoint {i} of {where} puts the CNC at "
                f"{np.round(cnc[i] * 1000, 1).tolist()} mm, outside the workspace "
                f"{np.round(workspace.bounds * 1000, 1).tolist()} mm; nothing was moved, re-run `leafprobe plan`")
        if occupancy is None or not len(occupancy):
            continue
        pts = densify(w, step_m) if len(w) > 1 else w
        if seg.get("kind") == "global":
            occ, need = occupancy, required_m
            if keepout is not None:
                for i, (p, q) in enumerate(zip(w[:-1], w[1:])):
                    if crosses_exact(p, q, keepout):
                        raise InputDataError(
                            f"plan of scan '{scan_id}': {where} crosses the plant's keep-out cylinder between "
                            f"waypoints {i} and {i + 1}; nothing was moved, re-run `leafprobe plan`")
        else:
            leaf = seg.get("from_leaf")
            c = centroids.get(leaf)
            occ = occupancy.excluding(c, exempt_radius_m) if c is not None else occupancy
            need = near_leaf_m
        if occ is None or not len(occ):
            continue
        d = occ.distance(pts, upper_m=need + 0.01)
        if float(d.min()) < need:
            i = int(np.argmin(d))
            raise InputDataError(
                f"plan of scan '{scan_id}': {where} passes {d[i] * 1000:.0f} mm from the plant at "
                f"{np.round(pts[i] * 1000, 1).tolist()} mm (the head needs {need * 1000:.0f} mm); nothing was "
                "moved, re-run `leafprobe plan`")


def check_scan_plan(scan: Any, plan: Any, *, workspace: Workspace, kinematics: HeadKinematics,
                    params: Any = None) -> None:
    """:func:`check_plan` with the scan's own occupancy, leaf centroids and keep-out (what ``probe`` runs).

    Parameters
    ----------
    scan : Scan
        The planned scan (its point cloud or voxels, its ``leaves`` as the plan's metadata names).
    plan : dict
        The parsed ``plan.json``.
    workspace, kinematics
        The rig's CNC workspace and head kinematics.
    params : PlanParams, optional
        Head sizes and keep-out (default: the defaults of ``[plan]``).

    Raises
    ------
    InputDataError
        The plan is malformed or unsafe; nothing was moved.
    """
    from leafprobe.planning import KeepOut, keepout_center, read_leaves, read_occupancy

    params = params or PlanParams()
    leaves_from = scan.get_fileset(PLAN).get_metadata("leaves_from", LEAVES)
    if not isinstance(leaves_from, str) or not scan.has_fileset(leaves_from):
        leaves_from = LEAVES
    centroids: dict[int, list[float]] = {}
    if scan.has_fileset(leaves_from):
        ids, cs, _ = read_leaves(scan, leaves_from)
        centroids = {int(i): c.tolist() for i, c in zip(ids, cs) if np.all(np.isfinite(c))}
    if isinstance(plan, dict) and isinstance(plan.get("targets"), list):
        plan = dict(plan)
        plan["targets"] = [dict(t, centroid_m=centroids.get(t.get("leaf_id"))) if isinstance(t, dict) else t
                           for t in plan["targets"]]
    occupancy, _, _ = read_occupancy(scan, cell_m=params.occupancy_cell_m)
    keepout = KeepOut(keepout_center(scan, params), params.keepout_radius_m, tuple(params.keepout_z_m))
    check_plan(plan, scan_id=scan.id, workspace=workspace, kinematics=kinematics, occupancy=occupancy,
               keepout=keepout, required_m=params.head_radius_m + params.clearance_m,
               near_leaf_m=params.head.body_radius_m, exempt_radius_m=params.target_exempt_radius_m,
               step_m=params.check_step_m)

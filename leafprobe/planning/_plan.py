"""Stage runner of ``leafprobe plan``: read leaves and occupancy, plan, write fileset ``plan``."""

from __future__ import annotations

import io as _io
import logging
from typing import Any, Callable

import numpy as np

from leafprobe import io
from leafprobe.config import Config, PlanParams, RigConfig
from leafprobe.artifacts import (PlanFile, PlanSummary, Voxels, has_artifact, jsonable, read_leaf_records, read_scan_record,
                                 read_voxels, write_plan)
from leafprobe.errors import ArtifactError
from leafprobe.geometry import HeadKinematics, Workspace
from leafprobe.planning._core import LeafGeometry, PlannerSettings, plan_leaves
from leafprobe.planning._occupancy import Occupancy
from leafprobe.store import GROUND_TRUTH, LEAVES, PLAN, POINTCLOUD, File, Fileset, Scan, stage

logger = logging.getLogger(__name__)

__all__ = ["plan", "scan_router", "scan_replanner", "read_leaves", "read_leaf_geometry", "read_occupancy", "PLAN_KEYS"]

#: The keys of ``plan.json``, exactly (the fields of :class:`~leafprobe.artifacts.PlanFile`).
PLAN_KEYS = tuple(f.alias or name for name, f in PlanFile.model_fields.items())
_DEFAULT_CENTER = (0.375, 0.35)


def _find(fs: Fileset, file_id: str, filename: str) -> File | None:
    for f in fs.get_files():
        if f.id == file_id or f.filename == filename:
            return f
    return None


def read_leaves(scan: Scan, fileset_id: str = LEAVES) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The leaves to plan for, from ``fileset_id/leaves.json`` (``leaves`` or ``ground_truth``).

    Returns
    -------
    ids : list of int
    aims : (K, 3) ndarray
        Where to aim on each leaf (``surface_m`` when given, else ``centroid_m``), m, world frame.
    normals : (K, 3) ndarray
        Leaf normals, world frame (a zero or non-finite normal is reported by the planner).

    Parameters
    ----------
    scan : Scan
        The scan.
    fileset_id : str
        The fileset holding ``leaves.json``.

    Raises
    ------
    FilesetMissingError
        The scan has no such fileset, or it holds no ``leaves.json``.
    ArtifactError
        ``leaves.json`` does not follow its schema.
    """
    leaves = read_leaf_records(scan, fileset_id)
    ids = [leaf.id for leaf in leaves]
    return ids, np.reshape([leaf.aim_m() for leaf in leaves], (-1, 3)).astype(float), \
        np.reshape([leaf.normal for leaf in leaves], (-1, 3)).astype(float)


def read_leaf_geometry(scan: Scan, fileset_id: str = LEAVES) -> dict[int, LeafGeometry]:
    """Per leaf id: its measurement locations and outline from ``leaves.json`` (where given and
    finite; otherwise the leaf is measured at its target only)."""
    out: dict[int, LeafGeometry] = {}
    for leaf in read_leaf_records(scan, fileset_id):
        locs = getattr(leaf, "locations", None) or []
        outline = getattr(leaf, "outline_m", None)
        X = np.asarray([q.point_m for q in locs], dtype=float).reshape(-1, 3)
        Nl = np.asarray([q.normal for q in locs], dtype=float).reshape(-1, 3)
        ol = np.asarray(outline, dtype=float).reshape(-1, 3) if outline else None
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Nl)) and (ol is None or np.all(np.isfinite(ol)))):
            continue
        out[leaf.id] = LeafGeometry(X if len(X) else None, Nl if len(Nl) else None, ol)
    # the leaves' own points (segmented.ply: per-point instance = leaf id), for the target exemption
    seg = _find(scan.get_fileset(fileset_id), "segmented", "segmented.ply")
    if seg is not None:
        try:
            cloud = io.read_point_cloud(seg)
        except Exception as err:  # noqa: BLE001 - an unreadable cloud only loses the exact exemption
            logger.warning("scan '%s': %s unreadable (%s); the target leaf is exempted by its outline", scan.id,
                           seg.path, err)
            return out
        inst = cloud.get("instance")
        if inst is not None:
            inst = np.asarray(inst).astype(np.int64)
            for lid, g in list(out.items()):
                pts = cloud["points"][inst == lid]
                if len(pts):
                    out[lid] = LeafGeometry(g.locations, g.location_normals, g.outline, pts)
    return out


def read_occupancy(scan: Scan, *, cell_m: float = 0.004) -> tuple[Occupancy | None, str, np.ndarray | None]:
    """The plant's occupancy: ``pointcloud/voxels.npz``, else ``PointCloud.ply``, else the
    ground-truth mesh of a simulated scan, else None.

    Parameters
    ----------
    scan : Scan
        The scan.
    cell_m : float
        Voxel size of an occupancy built from points, metres.

    Returns
    -------
    occupancy : Occupancy or None
    source : str
        Where it came from (``"voxels"``, ``"pointcloud"``, ``"ground_truth"``, ``"none"``).
    cloud : (M, 3) ndarray or None
        Points for plotting, metres.
    """
    if scan.has_fileset(POINTCLOUD):
        fs = scan.get_fileset(POINTCLOUD)
        ply = _find(fs, "PointCloud", "PointCloud.ply")
        cloud = io.read_point_cloud(ply)["points"] if ply is not None else None
        if has_artifact(scan, Voxels):
            try:
                vox = read_voxels(scan)
                occ = Occupancy.from_voxels(vox.occupancy, np.asarray(vox.origin_m), vox.voxel_m, cell_m=cell_m)
                return occ, "voxels", cloud if cloud is not None else occ.points
            except ArtifactError as err:
                logger.warning("scan '%s': %s; using the point cloud", scan.id, err)
        if cloud is not None:
            return Occupancy.from_points(cloud, cell_m=cell_m), "pointcloud", cloud
    if scan.has_fileset(GROUND_TRUTH):
        f = _find(scan.get_fileset(GROUND_TRUTH), "mesh", "mesh.ply")
        if f is not None:
            pts = _mesh_samples(f.read_raw())
            return Occupancy.from_points(pts, cell_m=cell_m), "ground_truth", pts
    return None, "none", None


def _mesh_samples(data: bytes) -> np.ndarray:
    """Vertices plus area-uniform surface samples of a PLY mesh (units by its header: mm default)."""
    import trimesh

    pts = io.decode_point_cloud(data, name="mesh.ply")["points"]
    try:
        mesh = trimesh.load(_io.BytesIO(data), file_type="ply", process=False)
        scale = len(pts) and float(np.median(np.linalg.norm(pts, axis=1)) /
                                   max(np.median(np.linalg.norm(mesh.vertices, axis=1)), 1e-12))
        samples, _ = trimesh.sample.sample_surface(mesh, 40000, seed=0)
        return np.concatenate([pts, samples * scale])
    except Exception:  # noqa: BLE001 - a point-only PLY has no faces to sample
        return pts


def _center(scan: Scan, params: PlanParams) -> tuple[float, float]:
    """The keep-out cylinder's axis (x, y), metres: ``[plan] keepout_center_m``, else the centre of
    the scan path recorded with the scan, else the default scan centre (public as
    :func:`leafprobe.planning.keepout_center`).

    Parameters
    ----------
    scan : Scan
        The scan (its recorded scan path).
    params : PlanParams
        The ``[plan]`` parameters.
    """
    if params.keepout_center_m is not None:
        return tuple(params.keepout_center_m)
    sp = read_scan_record(scan).scan_path
    if sp is not None and sp.get("center_m") is not None:
        return tuple(float(v) for v in sp["center_m"])
    return _DEFAULT_CENTER


def scan_router(scan: Scan, params: PlanParams, rig_config: RigConfig
                ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A global-move planner for a scan: ``route(start_m, goal_m) -> (N, 3)`` waypoints.

    Uses the same keep-out, avoidance circle, occupancy and head clearance as :func:`plan`, so
    that a sequence (e.g. the probe resuming after a restart) can join a plan from wherever the
    robot is. Positions are gimbal centres, world frame, metres.

    Parameters
    ----------
    scan : Scan
        The scan (its plant's occupancy and keep-out).
    params : PlanParams
        The ``[plan]`` parameters.
    rig_config : RigConfig
        The rig (its workspace).

    Raises
    ------
    NoCollisionFreePathError
        (from the returned function) No collision-free move exists.
    """
    from leafprobe.planning._head import ColumnMap
    from leafprobe.planning._keepout import KeepOut
    from leafprobe.planning._paths import route

    occupancy, _, _ = read_occupancy(scan, cell_m=params.occupancy_cell_m)
    keepout = KeepOut(_center(scan, params), params.keepout_radius_m, tuple(params.keepout_z_m))
    workspace = rig_config.workspace.to_workspace()
    column = ColumnMap(occupancy, params.head.mount_radius_m + params.clearance_m) if occupancy is not None else None

    def router(start_m: np.ndarray, goal_m: np.ndarray) -> np.ndarray:
        return route(start_m, goal_m, keepout=keepout, workspace=workspace, avoid_radius_m=params.avoid_radius_m,
                     raise_m=params.mid_raise_m, n_waypoints=params.waypoints_per_segment, occupancy=occupancy,
                     required_m=params.head_radius_m + params.clearance_m, step_m=params.check_step_m,
                     column=column).waypoints

    return router


def scan_replanner(scan: Scan, params: PlanParams, kinematics: HeadKinematics, workspace: Workspace
                   ) -> Callable[[dict, np.ndarray], tuple[dict, np.ndarray] | None]:
    """A re-planner of moved leaves for a scan: ``replan(target, shifts_m)`` (see
    :func:`~leafprobe.planning._core.replan_moved_leaf`), with the occupancy, the leaf geometry
    and the settings :func:`plan` uses. The occupancy and geometry are read on the first call.

    Parameters
    ----------
    scan : Scan
        The scan (its occupancy and segmented leaves).
    params : PlanParams
        The ``[plan]`` parameters (head model, margins, tolerance).
    kinematics : HeadKinematics
        The head kinematics of the rig.
    workspace : Workspace
        The CNC workspace the new approach must stay in.
    """
    from leafprobe.planning._core import replan_moved_leaf

    kin = kinematics
    settings = PlannerSettings.from_params(params, center_xy=_center(scan, params), speed_m_s=0.05,
                                           optic_offset_m=kin.optic_offset_m)
    cache: dict[str, Any] = {}

    def replan(target: dict, shifts_m: np.ndarray) -> tuple[dict, np.ndarray] | None:
        if not cache:
            cache["occ"] = read_occupancy(scan, cell_m=params.occupancy_cell_m)[0]
            cache["geo"] = read_leaf_geometry(scan) if scan.has_fileset(LEAVES) else {}
        return replan_moved_leaf(target, shifts_m, settings=settings, workspace=workspace, kinematics=kin,
                                 occupancy=cache["occ"], geometry=cache["geo"].get(int(target["leaf_id"])))

    return replan


@stage("plan")
def plan(scan: Scan, config: Config, *, order: str = "optimal", plot: bool = False, leaves_from: str = LEAVES,
         progress: Callable[[int, int], None] | None = None) -> PlanSummary:
    """Plan the leaf visits of a scan and write ``plan.json`` (and ``plan.png``) into fileset ``plan``.

    Parameters
    ----------
    scan : Scan
        The scan; reads fileset ``leaves`` (or ``leaves_from``) and, for the occupancy,
        ``pointcloud`` (``voxels.npz``, else ``PointCloud.ply``) or a simulated scan's ground truth.
    config : Config
        The effective configuration: ``[plan]``, and the rig's workspace, head kinematics and
        CNC feed.
    order : {"optimal", "baseline", "azimuth"}
        Leaf order (see :func:`~leafprobe.planning.plan_leaves`).
    plot : bool
        Also write ``plan.png``.
    leaves_from : str
        Fileset holding ``leaves.json`` (``"ground_truth"`` plans from a simulated scan's truth).
    progress : callable, optional
        ``progress(done, total)`` over the steps of the stage.

    Returns
    -------
    PlanSummary
        What was planned (``read_plan`` gives the whole ``plan.json``).

    Raises
    ------
    FilesetMissingError
        No leaves fileset.
    NoCollisionFreePathError
        The home position lies in the keep-out, or two reachable leaves cannot be joined.
    """
    params, rig_config = config.plan, config.rig
    report = progress or (lambda done, total: None)
    report(0, 3)
    ids, cs, ns = read_leaves(scan, leaves_from)
    if not ids:
        logger.warning("scan '%s': %s/leaves.json lists no leaves; the plan has no targets", scan.id, leaves_from)
    occ, source, cloud = read_occupancy(scan, cell_m=params.occupancy_cell_m)
    if occ is None:
        logger.warning("scan '%s' has no point cloud or voxels: the plan avoids only the keep-out cylinder, "
                       "not the plant itself; run `leafprobe reconstruct %s` first for a safe plan",
                       scan.id, scan.path)
    report(1, 3)
    center = _center(scan, params)
    kin = rig_config.kinematics.to_kinematics()
    settings = PlannerSettings.from_params(params, center_xy=center, speed_m_s=rig_config.speed_m_s,
                                           optic_offset_m=kin.optic_offset_m)
    geometry = read_leaf_geometry(scan, leaves_from)
    result = plan_leaves(ids, cs, ns, settings=settings, workspace=rig_config.workspace.to_workspace(),
                         kinematics=kin, occupancy=occ, order=order, geometry=[geometry.get(i) for i in ids])
    report(2, 3)
    meta = {"order": order, "occupancy_source": source, "leaves_from": leaves_from,
            "keepout_center_m": list(center), "params": params.model_dump(mode="json"),
            "frame": "positions: gimbal centres, world (CNC) frame, metres; angles: world pan/tilt, radians"}
    doc = PlanFile.model_validate(jsonable(result))
    with scan.write_fileset(PLAN, metadata=meta) as w:
        write_plan(w, doc)
        if plot:
            from leafprobe.planning._plot import plot_plan

            png = plot_plan(result, centroids=cs, normals=ns, keepout_center_xy=center,
                            keepout_radius_m=params.keepout_radius_m, keepout_z_m=params.keepout_z_m,
                            avoid_radius_m=params.avoid_radius_m, cloud=cloud)
            w.write_raw("plan.png", png, "")  # file id "plan.png": plan.json already has id "plan"
    report(3, 3)
    logger.info("scan '%s': %d targets, %d unreachable, %.2f m, %.0f s", scan.id, len(result["targets"]),
                len(result["unreachable"]), result["path_length_m"], result["estimated_seconds"])
    return PlanSummary.of(doc)

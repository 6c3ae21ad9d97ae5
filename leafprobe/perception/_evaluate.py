"""``evaluate``: found leaves against the ground truth of a simulated scan.

Found and true leaves are paired by a Hungarian assignment on centroid distance
(:func:`scipy.optimize.linear_sum_assignment`); a pair counts as a match when its centroids are
within ``max_distance_m`` (15 mm). True leaves smaller than ``min_area_m2`` do not count against
recall (they are not in ``leaves_true``), but a found leaf matched to one is not a false positive.
Centroid and normal errors are over the matches whose true leaf is at least ``min_area_m2``; the
normal error is the angle between the two unit normals, signs included (a flipped normal is 180°).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.optimize import linear_sum_assignment

from leafprobe.errors import FilesetMissingError, InputDataError
from leafprobe.artifacts import (CameraRecord, CamerasFile, read_cameras, read_leaves, read_true_cameras,
                                 read_true_leaves, write_cameras)
from leafprobe.geometry import CameraIntrinsics, CameraPose
from leafprobe.io import read_mask
from leafprobe.store import CAMERAS, GROUND_TRUTH, MASKS, Scan

logger = logging.getLogger(__name__)

__all__ = ["match_leaves", "evaluate", "EVALUATION_KEYS", "point_leaf_from_mesh", "ground_truth_point_leaf",
           "write_true_cameras", "target_mask_support"]

#: Keys of the evaluation summary, in order.
EVALUATION_KEYS = ("leaves_true", "leaves_found", "matched", "precision", "recall", "f1",
                   "centroid_error_mm_median", "centroid_error_mm_max",
                   "normal_error_deg_median", "normal_error_deg_max")


def _array(leaves: list[dict], key: str) -> np.ndarray:
    try:
        return np.array([leaf[key] for leaf in leaves], dtype=float).reshape(len(leaves), -1)
    except (KeyError, TypeError, ValueError) as err:
        raise InputDataError(f"a leaf record lacks a valid {key!r} ({err})") from None


def match_leaves(found: list[dict], truth: list[dict], *, max_distance_m: float = 0.015,
                 min_area_m2: float = 4.0e-4) -> dict:
    """Match found leaves to true leaves and summarise (see the module docstring).

    Parameters
    ----------
    found, truth : list of dict
        ``leaves.json`` records (``centroid_m``, ``normal``; ``area_m2`` in ``truth``), metres.
    max_distance_m : float
        Largest centroid distance of a match, metres.
    min_area_m2 : float
        True leaves below this one-sided area do not count against recall.

    Returns
    -------
    dict
        The :data:`EVALUATION_KEYS` (errors ``None`` when nothing matched) plus ``pairs``: a list
        of ``{"found", "true", "centroid_error_mm", "normal_error_deg", "area_m2", "counted"}``.
    """
    nf, nt = len(found), len(truth)
    counted = np.array([float(t.get("area_m2", np.inf)) >= min_area_m2 for t in truth], dtype=bool)
    pairs: list[dict] = []
    if nf and nt:
        cf, ct = _array(found, "centroid_m"), _array(truth, "centroid_m")
        nfv, ntv = _array(found, "normal"), _array(truth, "normal")
        dist = np.linalg.norm(cf[:, None, :] - ct[None, :, :], axis=2)
        cost = np.where(dist <= max_distance_m, dist, 1e3 + dist)
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows, cols):
            if dist[i, j] > max_distance_m:
                continue
            a = nfv[i] / np.linalg.norm(nfv[i])
            b = ntv[j] / np.linalg.norm(ntv[j])
            pairs.append({
                "found": int(found[i].get("id", i)), "true": int(truth[j].get("id", j)),
                "centroid_error_mm": float(dist[i, j] * 1000.0),
                "normal_error_deg": float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0)))),
                "area_m2": float(truth[j].get("area_m2", np.nan)), "counted": bool(counted[j]),
            })
    leaves_true = int(counted.sum())
    matched = sum(1 for p in pairs if p["counted"])
    precision = len(pairs) / nf if nf else (1.0 if leaves_true == 0 else 0.0)
    recall = matched / leaves_true if leaves_true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    ce = [p["centroid_error_mm"] for p in pairs if p["counted"]]
    ne = [p["normal_error_deg"] for p in pairs if p["counted"]]
    return {
        "leaves_true": leaves_true,
        "leaves_found": nf,
        "matched": matched,
        "precision": float(precision),
        "recall": float(recall),
        "f1": float(f1),
        "centroid_error_mm_median": float(np.median(ce)) if ce else None,
        "centroid_error_mm_max": float(np.max(ce)) if ce else None,
        "normal_error_deg_median": float(np.median(ne)) if ne else None,
        "normal_error_deg_max": float(np.max(ne)) if ne else None,
        "pairs": pairs,
    }


def evaluate(scan: Scan, *, min_area_cm2: float = 4.0, max_distance_mm: float = 15.0) -> dict:
    """Evaluate a segmented simulated scan against its ground truth.

    Parameters
    ----------
    scan : Scan
        A scan with the ``leaves`` fileset (``leafprobe segment``) and the ``ground_truth``
        fileset (written by a simulated ``leafprobe scan``).
    min_area_cm2 : float
        True leaves below this area (cm^2) do not count against recall.
    max_distance_mm : float
        Largest centroid distance of a match (mm).

    Returns
    -------
    dict
        See :func:`match_leaves`.

    Raises
    ------
    FilesetMissingError
        No ``leaves`` or no ``ground_truth`` fileset (a real scan has no ground truth).
    """
    if min_area_cm2 < 0:
        raise InputDataError(f"--min-area-cm2 must be >= 0, got {min_area_cm2}")
    found = [leaf.model_dump() for leaf in read_leaves(scan).leaves]
    if not scan.has_fileset(GROUND_TRUTH):
        raise FilesetMissingError(
            f"scan '{scan.id}' has no fileset '{GROUND_TRUTH}': only a simulated scan (`leafprobe scan` on the "
            "simulated rig) has ground truth to evaluate against"
        )
    truth = [leaf.model_dump() for leaf in read_true_leaves(scan).leaves]
    return match_leaves(found, truth, max_distance_m=max_distance_mm * 1e-3, min_area_m2=min_area_cm2 * 1e-4)


def point_leaf_from_mesh(points, vertices, faces, face_leaf_id) -> np.ndarray:
    """Leaf id of the mesh face nearest to each point (by triangle centre), -1 for non-leaf.

    Parameters
    ----------
    points : (N, 3) array_like
        Query points, metres.
    vertices : (V, 3) array_like
        Mesh vertices, metres (same frame).
    faces : (F, 3) array_like of int
        Triangles.
    face_leaf_id : (F,) array_like of int
        Leaf id per face, -1 for stem, pot, soil.

    Returns
    -------
    (N,) int64 ndarray
    """
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    centres = v[f].mean(axis=1)
    _, j = cKDTree(centres).query(np.asarray(points, dtype=float).reshape(-1, 3), k=1)
    return np.asarray(face_leaf_id, dtype=np.int64)[j]


def ground_truth_point_leaf(scan: Scan, points) -> np.ndarray:
    """Per-point true leaf id of a simulated scan's cloud, from ``ground_truth/mesh.ply``.

    Raises
    ------
    FilesetMissingError
        The scan has no ground truth.
    InputDataError
        The mesh has no per-face ``leaf_id``.
    """
    import io

    from plyfile import PlyData

    if not scan.has_fileset(GROUND_TRUTH):
        raise FilesetMissingError(f"scan '{scan.id}' has no fileset '{GROUND_TRUTH}' (not a simulated scan)")
    ply = PlyData.read(io.BytesIO(scan.get_fileset(GROUND_TRUTH).get_file("mesh").read_raw()))
    v = ply["vertex"].data
    scale = 1.0 if any(c.strip() == "units m" for c in ply.comments) else 0.001
    vertices = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(float) * scale
    face = ply["face"].data
    if "leaf_id" not in (face.dtype.names or ()):
        raise InputDataError("ground_truth/mesh.ply has no per-face 'leaf_id' property")
    names = face.dtype.names
    key = "vertex_indices" if "vertex_indices" in names else "vertex_index"
    faces = np.stack(face[key]).astype(np.int64)
    return point_leaf_from_mesh(points, vertices, faces, face["leaf_id"])


def write_true_cameras(scan: Scan) -> int:
    """Write a simulated scan's true cameras (``ground_truth/cameras.json``) as its ``cameras``
    fileset, so that ``reconstruct --poses cameras`` carves from the poses the pictures were
    really taken from (what an exact SfM or self-calibration would give; a twin with camera-pose
    error reports nominal poses that differ from them).

    Returns
    -------
    int
        Number of cameras written.

    Raises
    ------
    FilesetMissingError
        The scan has no ground truth (not a simulated scan).
    """

    if not scan.has_fileset(GROUND_TRUTH):
        raise FilesetMissingError(f"scan '{scan.id}' has no fileset '{GROUND_TRUTH}' (not a simulated scan)")
    gt = read_true_cameras(scan)
    images = {shot: CameraRecord(camera_model=gt.intrinsics, rotmat=cam.rotmat, tvec=cam.tvec, registered=True,
                                 excluded=False, residual_mm=None)
              for shot, cam in gt.cameras.items()}
    with scan.write_fileset(CAMERAS, metadata={"source": "ground_truth"}) as w:
        write_cameras(w, CamerasFile(source="ground_truth", images=images))
    return len(images)


def target_mask_support(scan: Scan, leaves: list[dict]) -> list[dict]:
    """For each leaf target, the share of the views whose image frame holds it in which it falls
    inside the plant's mask (the ``masks`` and ``cameras`` filesets written by ``reconstruct``).

    Parameters
    ----------
    scan : Scan
        A reconstructed scan.
    leaves : list of dict
        ``leaves.json`` records (``id``, ``centroid_m``), metres, world frame.

    Returns
    -------
    list of dict
        Per leaf: ``id``, ``views_in_frame``, ``views_in_mask``, ``share`` (``None`` when no view
        holds it).

    Raises
    ------
    FilesetMissingError
        The scan has no ``masks`` or ``cameras`` fileset (run ``leafprobe reconstruct``).
    """

    cams = read_cameras(scan).images
    masks_fs = scan.get_fileset(MASKS)
    pts = np.array([leaf["centroid_m"] for leaf in leaves], dtype=float).reshape(-1, 3)
    in_frame = np.zeros(len(pts), dtype=int)
    in_mask = np.zeros(len(pts), dtype=int)
    for f in masks_fs.get_files():
        rec = cams.get(f.id)
        if rec is None or rec.excluded:
            continue
        mask = read_mask(f)
        intr = CameraIntrinsics.from_colmap(rec.camera_model.model_dump())
        pose = CameraPose.from_romi(rec.rotmat, rec.tvec)
        uv, depth = pose.project(pts, intr)
        sx, sy = mask.shape[1] / intr.width, mask.shape[0] / intr.height
        u, v = np.floor(uv[:, 0] * sx).astype(int), np.floor(uv[:, 1] * sy).astype(int)
        ok = (depth > 0) & (u >= 0) & (v >= 0) & (u < mask.shape[1]) & (v < mask.shape[0])
        in_frame += ok
        hit = np.zeros(len(pts), dtype=bool)
        hit[ok] = mask[v[ok], u[ok]]
        in_mask += hit
    return [{"id": int(leaf.get("id", i)), "views_in_frame": int(in_frame[i]), "views_in_mask": int(in_mask[i]),
             "share": float(in_mask[i] / in_frame[i]) if in_frame[i] else None}
            for i, leaf in enumerate(leaves)]

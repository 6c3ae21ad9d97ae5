"""Camera poses by structure from motion (pycolmap, CPU SIFT), aligned onto the robot's poses.

The known scan order and the robot's pose priors choose the image pairs to match (sequential
neighbours along the path plus the nearest views by prior camera centre) instead of matching every
pair; incremental mapping then recovers the cameras up to a similarity, and a robust Umeyama fit of
the model's camera centres onto the priors' camera centres brings them into the CNC frame (metres).
Views the mapper could not register, or whose aligned centre lies farther than ``max_residual_m``
from its prior, are flagged ``excluded``.

pycolmap is pinned (4.2.1): its API changed between versions (``cam_from_world`` became a method,
the option objects were reorganised).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import InputDataError
from leafprobe.geometry import CameraIntrinsics, CameraPose

logger = logging.getLogger(__name__)

__all__ = ["ColmapResult", "colmap_cameras", "umeyama", "scan_pairs", "align_poses"]

#: Camera models accepted by :func:`colmap_cameras` (all convertible to ``OPENCV`` intrinsics).
CAMERA_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
_IMAGE_EXTS = (".jpg", ".jpeg", ".png")
#: ``upsample=None`` upsamples (SIFT ``first_octave = -1``) images whose longest side is below this.
UPSAMPLE_BELOW_PX = 2000
_CACHE_NAME = "leafprobe_colmap.json"
_CACHE_VERSION = 1


@dataclass(frozen=True)
class ColmapResult:
    """Cameras recovered by structure from motion, in the CNC frame.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        The refined camera (one camera shared by all views), pixels of the input images.
    poses : list of CameraPose or None
        Per view, world-to-camera (OpenCV/COLMAP) in the CNC frame, metres; ``None`` where the view
        was not registered.
    residuals_m : (N,) float64 ndarray
        Distance (metres) between each aligned camera centre and its prior's centre; NaN where
        not registered.
    registered : (N,) bool ndarray
        The mapper registered the view.
    excluded : (N,) bool ndarray
        Not registered, or residual above the threshold: do not use this view.
    seconds : float
        Wall time of the whole call, seconds.
    scale : float
        Metres per model unit of the similarity (model to CNC frame).
    points : int
        3D points of the sparse model.
    reprojection_error_px : float
        Mean reprojection error of the sparse model, pixels.
    timings : dict
        Wall seconds per step (``extract``, ``match``, ``map``, ``align``; zeros when the model
        was reused from ``workdir``) and ``cpu``, the process's CPU seconds over all threads (on a
        busy machine, ``cpu / cores`` estimates the wall time on an idle one).
    pairs : int
        Image pairs matched.
    reused : bool
        The sparse model was read back from ``workdir`` instead of being recomputed.
    """

    intrinsics: CameraIntrinsics
    poses: list[CameraPose | None]
    residuals_m: NDArray[np.float64]
    registered: NDArray[np.bool_]
    excluded: NDArray[np.bool_]
    seconds: float
    scale: float = 1.0
    points: int = 0
    reprojection_error_px: float = float("nan")
    timings: dict = field(default_factory=dict)
    pairs: int = 0
    reused: bool = False

    @property
    def used(self) -> NDArray[np.bool_]:
        """Views to use (registered and not excluded)."""
        return self.registered & ~self.excluded


# ------------------------------------------------------------------------------------ alignment
def umeyama(src: ArrayLike, dst: ArrayLike, *, with_scale: bool = True
            ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : (N, 3) array_like
        Corresponding points, N >= 3 and not all collinear.
    with_scale : bool
        Estimate the scale; otherwise ``s = 1`` (rigid).

    Returns
    -------
    s : float
        Scale.
    R : (3, 3) ndarray
        Rotation (det +1).
    t : (3,) ndarray
        Translation.

    Raises
    ------
    InputDataError
        Fewer than three points, or degenerate (coincident or collinear) points.

    References
    ----------
    S. Umeyama, "Least-squares estimation of transformation parameters between two point
    patterns", IEEE TPAMI 13(4), 1991.
    """
    a = np.asarray(src, dtype=float)
    b = np.asarray(dst, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise InputDataError(f"umeyama needs two (N, 3) arrays of the same shape, got {a.shape} and {b.shape}")
    if len(a) < 3:
        raise InputDataError(f"a similarity needs at least 3 corresponding points, got {len(a)}")
    ma, mb = a.mean(0), b.mean(0)
    a0, b0 = a - ma, b - mb
    var_a = float((a0 ** 2).sum(1).mean())
    cov = b0.T @ a0 / len(a)
    U, S, Vt = np.linalg.svd(cov)
    if var_a <= 1e-300 or S[1] <= 1e-12 * max(S[0], 1e-300):
        raise InputDataError("the points to align are coincident or collinear; a similarity is not defined")
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / var_a) if with_scale else 1.0
    t = mb - s * R @ ma
    return s, R, t


def align_poses(model_poses: Sequence[CameraPose | None], prior_centres: ArrayLike, *,
                inlier_m: float = 0.005, iterations: int = 5
                ) -> tuple[float, NDArray[np.float64], NDArray[np.float64], list[CameraPose | None], NDArray[np.float64]]:
    """Robustly align model cameras onto prior camera centres by a similarity.

    A first Umeyama fit uses every registered view; the next ones only the views whose residual is
    within ``max(inlier_m, 3 x median residual)``, so that a few badly registered views (or bad
    priors) do not pull the transform.

    Parameters
    ----------
    model_poses : sequence of CameraPose or None
        World-to-camera poses in the model's frame (arbitrary scale); ``None`` = not registered.
    prior_centres : (N, 3) array_like
        Prior camera centres, CNC frame, metres.
    inlier_m : float
        Residual (metres) below which a view always counts as an inlier of the fit.
    iterations : int
        Re-fits on the inliers.

    Returns
    -------
    s, R, t
        The similarity, model to CNC frame (``x_cnc = s R x_model + t``).
    poses : list of CameraPose or None
        The aligned world-to-camera poses, CNC frame, metres.
    residuals_m : (N,) ndarray
        Distance between aligned and prior centres, metres (NaN where not registered).
    """
    prior = np.asarray(prior_centres, dtype=float)
    idx = np.array([i for i, p in enumerate(model_poses) if p is not None], dtype=int)
    if len(idx) < 3:
        raise InputDataError(f"only {len(idx)} views are registered; at least 3 are needed to align the "
                             "model onto the robot poses")
    src = np.array([model_poses[i].centre for i in idx])
    dst = prior[idx]
    use = np.ones(len(idx), dtype=bool)
    for _ in range(max(1, iterations)):
        s, R, t = umeyama(src[use], dst[use])
        r = np.linalg.norm(src @ R.T * s + t - dst, axis=1)
        new = r <= max(inlier_m, 3.0 * float(np.median(r)))
        if new.sum() < 3 or np.array_equal(new, use):
            break
        use = new
    residuals = np.full(len(model_poses), np.nan)
    residuals[idx] = np.linalg.norm(src @ R.T * s + t - dst, axis=1)
    poses: list[CameraPose | None] = [None] * len(model_poses)
    for i in idx:
        p = model_poses[i]
        Rw = p.rotation @ R.T
        poses[i] = CameraPose(Rw, s * p.translation - Rw @ t)
    return s, R, t, poses, residuals


# -------------------------------------------------------------------------------------- pairing
def scan_pairs(prior_centres: ArrayLike, *, overlap: int = 5, nearest: int = 5
               ) -> list[tuple[int, int]]:
    """Image pairs to match, from the scan order and the prior camera centres.

    Parameters
    ----------
    prior_centres : (N, 3) array_like
        Prior camera centres in scan order, metres.
    overlap : int
        Each view is paired with the next ``overlap`` views of the scan order.
    nearest : int
        Each view is also paired with its ``nearest`` closest views by prior centre (closes a
        circle and links the rings of a multi-ring scan).

    Returns
    -------
    pairs : list of (i, j)
        Sorted unique pairs with ``i < j``.
    """
    c = np.asarray(prior_centres, dtype=float)
    n = len(c)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for k in range(1, overlap + 1):
            if i + k < n:
                pairs.add((i, i + k))
    if nearest > 0 and n > 1:
        d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        order = np.argsort(d, axis=1, kind="stable")[:, : min(nearest, n - 1)]
        for i in range(n):
            for j in order[i]:
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


# ------------------------------------------------------------------------------------ the runner
def _check_inputs(images, prior_poses, camera_model) -> tuple[int, int]:
    n = len(images)
    if n == 0:
        raise InputDataError("no images given to colmap_cameras")
    if len(prior_poses) != n:
        raise InputDataError(f"{n} images but {len(prior_poses)} prior poses; give one pose per image")
    if any(p is None for p in prior_poses):
        missing = [i for i, p in enumerate(prior_poses) if p is None]
        raise InputDataError(f"prior poses missing for views {missing[:10]}; every view needs a robot pose")
    if n < 3:
        raise InputDataError(f"structure from motion needs at least 3 views, got {n}")
    if camera_model not in CAMERA_MODELS:
        raise InputDataError(f"camera_model {camera_model!r} is not supported; use one of {CAMERA_MODELS}")
    sizes = set()
    for i, im in enumerate(images):
        if isinstance(im, (str, Path)):
            path = Path(im)
            if not path.is_file():
                raise InputDataError(f"image {i} '{path}' does not exist")
            if path.suffix.lower() not in _IMAGE_EXTS:
                raise InputDataError(f"image {i} '{path}' is not a JPEG or PNG file")
            from PIL import Image, UnidentifiedImageError

            try:
                with Image.open(path) as pil:
                    sizes.add(pil.size)
                    pil.verify()
            except (UnidentifiedImageError, OSError) as err:
                raise InputDataError(f"image {i} '{path}' is not a readable image ({err}); re-take or "
                                     "remove it") from None
        else:
            arr = np.asarray(im)
            if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3)):
                raise InputDataError(f"image {i} must be an (H, W) or (H, W, 3) uint8 array, got "
                                     f"{arr.dtype} {arr.shape}")
            sizes.add((arr.shape[1], arr.shape[0]))
    if len(sizes) != 1:
        raise InputDataError(f"the images have different sizes {sorted(sizes)}; one camera needs one size")
    (w, h), = sizes
    return w, h


def _fingerprint(images, options: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps(options, sort_keys=True).encode())
    for im in images:
        if isinstance(im, (str, Path)):
            h.update(Path(im).suffix.lower().encode())
            h.update(hashlib.sha1(Path(im).read_bytes()).digest())
        else:
            arr = np.ascontiguousarray(im)
            h.update(str(arr.shape).encode())
            h.update(hashlib.sha1(arr.data).digest())
    return h.hexdigest()


@contextmanager
def _quiet_colmap() -> Iterator[None]:
    """Keep COLMAP's glog chatter off stderr unless leafprobe logs at DEBUG."""
    import pycolmap

    old = pycolmap.logging.minloglevel
    if not logger.isEnabledFor(logging.DEBUG):
        pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _stage_images(images, image_dir: Path) -> list[str]:
    image_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for i, im in enumerate(images):
        if isinstance(im, (str, Path)):
            src = Path(im).resolve()
            name = f"{i:05d}{src.suffix.lower()}"
            dst = image_dir / name
            if dst.is_symlink() or dst.exists():
                dst.unlink()
            try:
                dst.symlink_to(src)
            except OSError:
                shutil.copyfile(src, dst)
        else:
            from PIL import Image

            name = f"{i:05d}.png"
            Image.fromarray(np.asarray(im)).save(image_dir / name, compress_level=1)
        names.append(name)
    return names


def _initial_params(camera_model: str, intr: CameraIntrinsics) -> list[float]:
    f = 0.5 * (intr.fx + intr.fy)
    if camera_model == "SIMPLE_RADIAL":
        return [f, intr.cx, intr.cy, intr.k1]
    if camera_model == "RADIAL":
        return [f, intr.cx, intr.cy, intr.k1, intr.k2]
    if camera_model == "OPENCV":
        return [intr.fx, intr.fy, intr.cx, intr.cy, intr.k1, intr.k2, intr.p1, intr.p2]
    if camera_model == "PINHOLE":
        return [intr.fx, intr.fy, intr.cx, intr.cy]
    return [f, intr.cx, intr.cy]


def colmap_cameras(
    images: Sequence[NDArray[np.uint8]] | Sequence[Path],
    prior_poses: Sequence[CameraPose],
    intrinsics: CameraIntrinsics,
    *,
    max_residual_m: float = 0.005,
    progress: Callable[[int, int], None] | None = None,
    workdir: Path | None = None,
    camera_model: str = "SIMPLE_RADIAL",
    max_image_size: int | None = None,
    upsample: bool | None = None,
    max_features: int = 8192,
    overlap: int = 5,
    nearest: int = 5,
    use_prior_intrinsics: bool = True,
    refine_principal_point: bool = False,
    num_threads: int = -1,
    seed: int = 0,
    reuse: bool = False,
) -> ColmapResult:
    """Structure from motion (pycolmap, CPU SIFT) aligned onto the robot's camera poses.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 ndarray, or sequence of Path
        The views in scan order, all the same size (JPEG/PNG files are used in place).
    prior_poses : sequence of CameraPose
        The robot's world-to-camera poses (CNC frame, metres), one per image: their centres guide
        the pairing and define the frame and scale of the result.
    intrinsics : CameraIntrinsics
        Starting camera; used as the initial guess when its size matches the images and
        ``use_prior_intrinsics`` (else COLMAP's default guess, focal 1.2 x the larger side).
    max_residual_m : float
        Views whose aligned centre is farther than this (metres) from the prior are excluded.
    progress : callable(done, total), optional
        Called after each step (extract, match, map, align).
    workdir : Path, optional
        Folder for COLMAP's database, image links and sparse model (kept); a temporary folder
        (deleted) when omitted.
    camera_model : str
        COLMAP camera model: ``SIMPLE_RADIAL`` (default), ``RADIAL``, ``OPENCV``, ``PINHOLE`` or
        ``SIMPLE_PINHOLE``.
    max_image_size : int, optional
        Longest side (pixels) of the images SIFT sees (COLMAP rescales the keypoints, so the
        cameras stay in input pixels); ``None`` = full size.
    upsample : bool, optional
        Let SIFT start one octave above the image (``first_octave = -1``): finer features, about
        4x slower extraction. Default: only when the longest side SIFT sees is under
        :data:`UPSAMPLE_BELOW_PX` (measured: 1440 x 1080 views align to 2.0 mm with it, 4.3 mm
        without; 2304 x 1296 views gain nothing from it).
    max_features : int
        SIFT features per image at most.
    overlap, nearest : int
        Pairing, see :func:`scan_pairs`.
    use_prior_intrinsics : bool
        Start from ``intrinsics`` (when their size matches the images).
    refine_principal_point : bool
        Let bundle adjustment refine the principal point (COLMAP keeps it fixed by default).
    num_threads : int
        Threads for COLMAP (-1 = all cores).
    seed : int
        Random seed of the mapper (reproducible runs).
    reuse : bool
        When ``workdir`` holds a model made from the same images and options, read it back
        instead of recomputing it (the alignment is always redone).

    Returns
    -------
    ColmapResult

    Raises
    ------
    InputDataError
        No images, images of different sizes or unreadable, poses missing or not one per image,
        fewer than 3 views registered.
    """
    import pycolmap

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    width, height = _check_inputs(images, prior_poses, camera_model)
    n = len(images)
    prior_centres = np.array([p.centre for p in prior_poses])
    pairs = scan_pairs(prior_centres, overlap=overlap, nearest=nearest)
    if upsample is None:
        side = max(width, height) if not max_image_size else min(max(width, height), int(max_image_size))
        upsample = side < UPSAMPLE_BELOW_PX
    init_ok = use_prior_intrinsics and (intrinsics.width, intrinsics.height) == (width, height)
    if use_prior_intrinsics and not init_ok:
        logger.warning("intrinsics are for %dx%d images but the images are %dx%d; starting from "
                       "COLMAP's default camera", intrinsics.width, intrinsics.height, width, height)
    options = {
        "version": _CACHE_VERSION, "camera_model": camera_model, "max_image_size": max_image_size,
        "upsample": upsample, "max_features": max_features, "pairs": pairs, "seed": seed,
        "refine_principal_point": bool(refine_principal_point),
        "init": _initial_params(camera_model, intrinsics) if init_ok else None,
    }
    total = 4
    timings = {"extract": 0.0, "match": 0.0, "map": 0.0, "align": 0.0}

    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="leafprobe-colmap-")
        work = Path(tmp.name)
    else:
        work = Path(workdir)
        work.mkdir(parents=True, exist_ok=True)
    try:
        sparse = work / "sparse"
        cache = work / _CACHE_NAME
        key = _fingerprint(images, options)
        reused = False
        if reuse and cache.is_file() and (sparse / "images.bin").is_file():
            try:
                reused = json.loads(cache.read_text()).get("key") == key
            except (json.JSONDecodeError, OSError):
                reused = False
        if reused:
            logger.info("reusing the COLMAP model in %s", sparse)
            rec = pycolmap.Reconstruction(str(sparse))
            names = json.loads(cache.read_text())["names"]
            n_pairs = len(pairs)
            if progress:
                progress(3, total)
        else:
            with _quiet_colmap():
                rec, names, n_pairs = _run_sfm(pycolmap, images, work, pairs, options, num_threads,
                                               timings, progress, total, width, height)
            if sparse.exists():
                shutil.rmtree(sparse)
            sparse.mkdir(parents=True)
            rec.write(str(sparse))
            cache.write_text(json.dumps({"key": key, "names": names}))

        ta = time.perf_counter()
        by_name = {im.name: im for im in rec.images.values() if im.has_pose}
        model_poses: list[CameraPose | None] = []
        for name in names:
            im = by_name.get(name)
            if im is None:
                model_poses.append(None)
                continue
            cfw = im.cam_from_world()
            model_poses.append(CameraPose(np.array(cfw.rotation.matrix(), dtype=float),
                                          np.array(cfw.translation, dtype=float)))
        registered = np.array([p is not None for p in model_poses])
        if registered.sum() < 3:
            raise InputDataError(f"COLMAP registered only {int(registered.sum())} of {n} views; the images "
                                 "share too few features (check focus, exposure and the scan path)")
        s, _, _, poses, residuals = align_poses(model_poses, prior_centres, inlier_m=max_residual_m)
        excluded = ~registered | ~(np.nan_to_num(residuals, nan=np.inf) <= max_residual_m)
        cam = next(iter(rec.cameras.values()))
        intr = CameraIntrinsics.from_colmap({"model": cam.model.name, "width": cam.width,
                                             "height": cam.height, "params": list(cam.params)})
        timings["align"] = time.perf_counter() - ta
        timings["cpu"] = time.process_time() - cpu0
        if progress:
            progress(total, total)
        result = ColmapResult(
            intrinsics=intr, poses=poses, residuals_m=residuals, registered=registered,
            excluded=excluded, seconds=time.perf_counter() - t0, scale=float(s),
            points=int(rec.num_points3D()),
            reprojection_error_px=float(rec.compute_mean_reprojection_error()),
            timings=timings, pairs=n_pairs, reused=reused,
        )
        logger.info("COLMAP: %d/%d views registered, %d excluded, median residual %.2f mm, %.1f s",
                    int(registered.sum()), n, int(excluded.sum()),
                    1000 * float(np.nanmedian(residuals)), result.seconds)
        return result
    finally:
        if tmp is not None:
            tmp.cleanup()


def _run_sfm(pycolmap, images, work: Path, pairs, options, num_threads, timings, progress, total,
             width, height):
    image_dir = work / "images"
    if image_dir.exists():
        shutil.rmtree(image_dir)
    names = _stage_images(images, image_dir)
    db_path = work / "database.db"
    if db_path.exists():
        db_path.unlink()

    t = time.perf_counter()
    eo = pycolmap.FeatureExtractionOptions()
    eo.num_threads = num_threads
    if options["max_image_size"]:
        eo.max_image_size = int(options["max_image_size"])
    eo.sift.first_octave = -1 if options["upsample"] else 0
    eo.sift.max_num_features = int(options["max_features"])
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = options["camera_model"]
    if options["init"] is not None:
        ro.camera_params = ", ".join(f"{v:.10g}" for v in options["init"])
    pycolmap.extract_features(db_path, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=ro, extraction_options=eo, device=pycolmap.Device.cpu)
    timings["extract"] = time.perf_counter() - t
    if progress:
        progress(1, total)

    t = time.perf_counter()
    pair_file = work / "pairs.txt"
    pair_file.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in pairs))
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = num_threads
    po = pycolmap.ImportedPairingOptions()
    po.match_list_path = str(pair_file)
    pycolmap.match_image_pairs(db_path, matching_options=mo, pairing_options=po, device=pycolmap.Device.cpu)
    timings["match"] = time.perf_counter() - t
    if progress:
        progress(2, total)

    t = time.perf_counter()
    io = pycolmap.IncrementalPipelineOptions()
    io.num_threads = num_threads
    io.random_seed = int(options["seed"])
    io.ba_refine_principal_point = bool(options["refine_principal_point"])
    out = work / "mapper"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    recs = pycolmap.incremental_mapping(db_path, image_dir, out, options=io)
    timings["map"] = time.perf_counter() - t
    if not recs:
        raise InputDataError(f"COLMAP could not build a model from the {len(names)} views; the images share "
                             "too few features (check focus, exposure and the scan path)")
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    if progress:
        progress(3, total)
    return rec, names, len(pairs)

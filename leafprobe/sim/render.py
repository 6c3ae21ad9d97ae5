"""Headless renderer of the digital twin: embree ray casting (embreex), numpy shading.

The picture imitates the real scanners' (plant on a dark grey floor in a black room): the plant,
pot and soil are ray-cast with embree; the floor is a textured square (1.2 m, centred on the plant
axis) under the pot, intersected analytically; everything else is black. Leaves are green with a
procedural texture fixed to the leaf surface (multi-scale noise plus veins), so that image features
match between views; Lambert shading from a light above plus a little ambient and head light;
the floor carries the (fixed) shadow of the plant and pot; optional Gaussian sensor noise.

Speed: the rays are cast only inside the projection of the scene's bounding box, first on a
4-pixel grid, then at full resolution in the 4 x 4 blocks (and their neighbours) that hold a grid
hit or the projection of a point of a mesh edge (vertices and edge quarter points), so that thin
or edge-on parts are traced too. Ray batches are split over ``threads`` threads (embree releases
the GIL); the shading runs in compiled kernels (``_shade.py``).

Per-pixel ground truth
    ``leaf_id`` (int32): the id of the leaf seen in the pixel, ``-1`` for anything else (stem,
    petiole, pot, soil, floor, background). ``part`` (int8): :class:`~leafprobe.sim.plants.Part`.
    ``depth`` (float32): distance along the optical axis in metres, ``inf`` for the background.
    In a scan's ``ground_truth`` fileset the leaf ids are stored as 16-bit PNGs holding
    ``leaf_id + 1`` (0 = no leaf); see :func:`encode_leaf_id_png`.
"""

from __future__ import annotations

import io
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from leafprobe.geometry import CameraIntrinsics, CameraPose
from leafprobe.sim._shade import block_rays, shade_floor, shade_mesh, to_uint8
from leafprobe.sim.plants import Plant

logger = logging.getLogger(__name__)

__all__ = ["Renderer", "RenderResult", "encode_leaf_id_png", "decode_leaf_id_png"]

_BLOCK = 4
_FLOOR_HALF_M = 0.60
_LEAF_TEX_PERIOD_M = 0.04
_FLOOR_TEX_PERIOD_M = 0.40
_SHADOW_TEXELS = 512


@dataclass
class RenderResult:
    """One rendered view.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 ndarray
        The picture.
    leaf_id : (H, W) int32 ndarray
        Leaf id per pixel, -1 where no leaf is seen.
    part : (H, W) int8 ndarray
        :class:`~leafprobe.sim.plants.Part` per pixel.
    depth : (H, W) float32 ndarray
        Depth along the optical axis, metres; ``inf`` on the background.
    rays : int
        Number of rays cast with embree for this view.
    pose : CameraPose
        The pose it was rendered from (the true pose).
    reported_pose : CameraPose or None
        The nominal pose the rig reports for this picture when it differs from :attr:`pose`
        (a twin with camera-pose error, :class:`~leafprobe.sim.variation.TwinVariation`).
    """

    rgb: NDArray[np.uint8]
    leaf_id: NDArray[np.int32]
    part: NDArray[np.int8]
    depth: NDArray[np.float32]
    rays: int
    pose: CameraPose
    reported_pose: CameraPose | None = None


def encode_leaf_id_png(leaf_id: NDArray[np.int32]) -> bytes:
    """16-bit greyscale PNG holding ``leaf_id + 1`` (0 = no leaf, k + 1 = leaf k).

    Parameters
    ----------
    leaf_id : (H, W) ndarray of int32
        Leaf index per pixel, -1 where no leaf.
    """
    from PIL import Image

    arr = np.asarray(leaf_id)
    if arr.min(initial=0) < -1 or arr.max(initial=0) > 65534:
        raise ValueError("leaf ids must lie in [-1, 65534] to fit a 16-bit PNG")
    buf = io.BytesIO()
    Image.fromarray((arr + 1).astype(np.uint16)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_leaf_id_png(data: bytes) -> NDArray[np.int32]:
    """Inverse of :func:`encode_leaf_id_png`: (H, W) int32, -1 where no leaf.

    Parameters
    ----------
    data : bytes
        The PNG's bytes.
    """
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im, dtype=np.int32) - 1


def _periodic_noise(n: int, rng: np.random.Generator, beta: float, low_cut: float) -> NDArray[np.float32]:
    """Tileable (n, n) noise with a 1/f^beta spectrum (white noise filtered by FFT), in [0, 1]."""
    white = rng.standard_normal((n, n), dtype=np.float32)
    fy = np.fft.fftfreq(n).astype(np.float32)
    fx = np.fft.rfftfreq(n).astype(np.float32)
    fr = np.hypot(fy[:, None], fx[None, :])
    amp = np.where(fr > low_cut / n, (fr + 1e-9) ** (-beta / 2), 0.0).astype(np.float32)
    img = np.fft.irfft2(np.fft.rfft2(white) * amp, s=(n, n))
    img = (img - img.mean()) / (img.std() + 1e-12)
    return np.clip(0.5 + 0.18 * img, 0.0, 1.0).astype(np.float32)


def _project(points: NDArray, pose: CameraPose, intr: CameraIntrinsics) -> tuple[NDArray, NDArray, NDArray]:
    """Pixel coordinates and depth of (N, 3) world points, without BLAS (cheap for many points)."""
    R = pose.rotation.astype(np.float32)
    t = pose.translation.astype(np.float32)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    cx = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    cy = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    cz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xn, yn = cx / cz, cy / cz
    xn, yn = intr.distort(xn, yn)
    return intr.fx * xn + intr.cx, intr.fy * yn + intr.cy, cz


class Renderer:
    """Ray-casting renderer of one plant scene.

    Parameters
    ----------
    plant : Plant
        The scene (mesh in metres, world frame; face labels).
    light_dir : (3,) tuple of float
        Direction towards the main light, world frame (normalised here).
    ambient : float
        Ambient light fraction, in [0, 1].
    threads : int
        Threads over which each view's rays are split.
    texture_seed : int
        Seed of the procedural textures.
    floor_half_m : float
        Half side of the floor square around the plant axis, metres.
    """

    def __init__(self, plant: Plant, *, light_dir: tuple[float, float, float] = (0.3, 0.2, 1.0),
                 ambient: float = 0.30, threads: int = 2, texture_seed: int = 0,
                 floor_half_m: float = _FLOOR_HALF_M) -> None:
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self.plant = plant
        mesh = plant.mesh
        self._scene = rtcs.EmbreeScene()
        self._vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self._faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        TriangleMesh(scene=self._scene, vertices=self._vertices.astype(np.float32),
                     indices=self._faces.astype(np.int32))
        self._vnormals = np.asarray(mesh.vertex_normals, dtype=np.float32)
        self._uv = plant.vertex_uv.astype(np.float32)
        self._part = plant.face_part
        self._leaf = plant.face_leaf_id
        self._bounds = np.asarray(mesh.bounds, dtype=float)
        # points along every edge: their projections mark the blocks to trace even where a
        # surface is seen edge-on (thinner than the coarse ray grid)
        e = np.asarray(mesh.edges_unique)
        va, vb = self._vertices[e[:, 0]], self._vertices[e[:, 1]]
        self._marks = np.concatenate([self._vertices] + [va + f * (vb - va) for f in (0.25, 0.5, 0.75)]
                                     ).astype(np.float32)
        light = np.asarray(light_dir, dtype=float)
        self.light = (light / np.linalg.norm(light)).astype(np.float32)
        self.ambient = float(ambient)
        self.threads = max(1, int(threads))
        self.floor_half_m = float(floor_half_m)
        rng = np.random.default_rng(texture_seed)
        self._leaf_tex = _periodic_noise(512, rng, beta=1.6, low_cut=2.0)
        self._floor_tex = _periodic_noise(1024, rng, beta=1.2, low_cut=2.0)
        n_leaves = max(len(plant.leaves), 1)
        self._leaf_offset = rng.uniform(0, _LEAF_TEX_PERIOD_M, (n_leaves, 2)).astype(np.float32)
        greens = np.array([[0.20, 0.50, 0.10], [0.26, 0.56, 0.12], [0.17, 0.44, 0.09]], dtype=np.float32)
        pick = rng.integers(0, len(greens), n_leaves)
        self._leaf_colour = greens[pick] * rng.uniform(0.85, 1.15, (n_leaves, 1)).astype(np.float32)
        self._pilea = plant.kind == "pilea"
        self._shadow = self._floor_shadow(_SHADOW_TEXELS)
        self._stem_colour = np.array([0.30, 0.36, 0.13] if self._pilea else [0.30, 0.44, 0.14], dtype=np.float32)
        self._norm_cache: dict[CameraIntrinsics, tuple[NDArray, NDArray]] = {}

    def _floor_shadow(self, n: int) -> NDArray[np.float32]:
        """Shadow of the plant and pot on the floor (the light is fixed): (n, n) light factor over
        the floor square, index [x, y], softened over ~1 cm."""
        from scipy.ndimage import uniform_filter

        h = self.floor_half_m
        cx, cy = self.plant.center_m
        g = (np.arange(n, dtype=np.float64) + 0.5) / n * 2 * h - h
        X, Y = np.meshgrid(cx + g, cy + g, indexing="ij")
        o = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, self.plant.floor_z_m + 1e-4)])
        d = np.broadcast_to(self.light, o.shape)
        hit = self._scene.run(o.astype(np.float32), np.ascontiguousarray(d, dtype=np.float32)) >= 0
        light = np.where(hit.reshape(n, n), 0.45, 1.0).astype(np.float32)
        k = max(1, int(round(0.01 / (2 * h / n))))
        return uniform_filter(light, size=k, mode="nearest").astype(np.float32)

    # ------------------------------------------------------------------------------ rays
    def _normalised(self, intr: CameraIntrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Normalised (undistorted) image coordinates of every pixel centre, cached per camera."""
        hit = self._norm_cache.get(intr)
        if hit is not None:
            return hit
        u = np.arange(intr.width, dtype=np.float64)
        v = np.arange(intr.height, dtype=np.float64)
        xd = np.broadcast_to(((u - intr.cx) / intr.fx)[None, :], (intr.height, intr.width))
        yd = np.broadcast_to(((v - intr.cy) / intr.fy)[:, None], (intr.height, intr.width))
        if intr.has_distortion:
            xn, yn = xd.copy(), yd.copy()
            for _ in range(8):  # fixed-point undistortion
                xx, yy = intr.distort(xn, yn)
                xn = xn - (xx - xd)
                yn = yn - (yy - yd)
            xd, yd = xn, yn
        res = (np.ascontiguousarray(xd, dtype=np.float32), np.ascontiguousarray(yd, dtype=np.float32))
        if len(self._norm_cache) > 4:
            self._norm_cache.clear()
        self._norm_cache[intr] = res
        return res

    def _cast(self, origins: NDArray[np.float32], dirs: NDArray[np.float32]) -> dict:
        n = len(dirs)
        if n == 0:
            return {"primID": np.zeros(0, np.int32), "u": np.zeros(0, np.float32),
                    "v": np.zeros(0, np.float32), "tfar": np.zeros(0, np.float32)}
        if self.threads == 1 or n < 20000:
            return self._scene.run(origins, dirs, output=1)
        chunks = np.array_split(np.arange(n), self.threads)
        with ThreadPoolExecutor(self.threads) as pool:
            parts = list(pool.map(lambda idx: self._scene.run(origins[idx], dirs[idx], output=1), chunks))
        return {k: np.concatenate([p[k] for p in parts]) for k in ("primID", "u", "v", "tfar")}

    def _bbox(self, pose: CameraPose, intr: CameraIntrinsics) -> tuple[int, int, int, int]:
        lo, hi = self._bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        uv, depth = pose.project(corners, intr)
        if np.any(depth <= 1e-3):
            return 0, intr.width, 0, intr.height
        pad = 4 + (0.05 * max(intr.width, intr.height) if intr.has_distortion else 0)
        x0 = int(np.clip(np.floor(uv[:, 0].min() - pad), 0, intr.width))
        x1 = int(np.clip(np.ceil(uv[:, 0].max() + pad), 0, intr.width))
        y0 = int(np.clip(np.floor(uv[:, 1].min() - pad), 0, intr.height))
        y1 = int(np.clip(np.ceil(uv[:, 1].max() + pad), 0, intr.height))
        return x0, x1, y0, y1

    # --------------------------------------------------------------------------- render
    def render(self, pose: CameraPose, intrinsics: CameraIntrinsics, *, noise_sigma: float = 0.0,
               rng: np.random.Generator | None = None) -> RenderResult:
        """Render one view.

        Parameters
        ----------
        pose : CameraPose
            World-to-camera pose (OpenCV), metres.
        intrinsics : CameraIntrinsics
            Pinhole camera (with optional OpenCV distortion), pixels.
        noise_sigma : float
            Standard deviation of additive Gaussian sensor noise, in 8-bit grey levels.
        rng : numpy.random.Generator, optional
            Source of the sensor noise (required when ``noise_sigma > 0``).

        Returns
        -------
        RenderResult
        """
        H, W = intrinsics.height, intrinsics.width
        xn, yn = self._normalised(intrinsics)
        Rt = np.ascontiguousarray(pose.rotation.T, dtype=np.float32)  # columns: camera axes in the world
        C = pose.centre.astype(np.float32)
        rgb = np.zeros((H, W, 3), dtype=np.float32)
        part = np.zeros((H, W), dtype=np.int8)
        leaf_id = np.full((H, W), -1, dtype=np.int32)
        depth = np.full((H, W), np.inf, dtype=np.float32)

        # ---- mesh: coarse grid then full resolution near hits
        x0, x1, y0, y1 = self._bbox(pose, intrinsics)
        rays = 0
        if x1 > x0 and y1 > y0:
            gx = np.arange(x0, x1 + _BLOCK, _BLOCK)
            gy = np.arange(y0, y1 + _BLOCK, _BLOCK)
            gxc = np.minimum(gx, W - 1)
            gyc = np.minimum(gy, H - 1)
            cxn = xn[np.ix_(gyc, gxc)].ravel()
            cyn = yn[np.ix_(gyc, gxc)].ravel()
            d = cxn[:, None] * Rt[:, 0] + cyn[:, None] * Rt[:, 1] + Rt[:, 2]
            o = np.broadcast_to(C, d.shape).astype(np.float32)
            hit_c = self._cast(np.ascontiguousarray(o), np.ascontiguousarray(d, dtype=np.float32))["primID"] >= 0
            rays += len(d)
            hit_c = hit_c.reshape(len(gy), len(gx))
            # a block with a grid hit on a corner; a convex or straight silhouette cannot enter a
            # block whose four corners all miss, so these need no growing
            blocks = hit_c[:-1, :-1] | hit_c[1:, :-1] | hit_c[:-1, 1:] | hit_c[1:, 1:]
            # plus the blocks (and their neighbours) that hold a projected edge point: thin parts
            marks = np.zeros_like(blocks)
            mu, mv, mdepth = _project(self._marks, pose, intrinsics)
            bx = np.floor((mu - x0) / _BLOCK)
            by = np.floor((mv - y0) / _BLOCK)
            ok = (mdepth > 1e-3) & (bx >= 0) & (by >= 0) & (bx < blocks.shape[1]) & (by < blocks.shape[0])
            marks[by[ok].astype(np.int64), bx[ok].astype(np.int64)] = True
            grown = marks.copy()
            grown[1:] |= marks[:-1]
            grown[:-1] |= marks[1:]
            g2 = grown.copy()
            g2[:, 1:] |= grown[:, :-1]
            g2[:, :-1] |= grown[:, 1:]
            g2 |= blocks
            ys, xs, d = block_rays(g2, x0, y0, _BLOCK, W, H, xn, yn, Rt)
            o = np.ascontiguousarray(np.broadcast_to(C, d.shape), dtype=np.float32)
            res = self._cast(o, d)
            rays += len(d)
            prim = res["primID"]
            ok = prim >= 0
            if np.any(ok):
                shade_mesh(rgb, part, leaf_id, depth, ys[ok], xs[ok],
                           prim[ok].astype(np.int64), res["u"][ok], res["v"][ok], res["tfar"][ok],
                           d[ok], C, self._vnormals, self._faces, self._uv, self._part, self._leaf,
                           self._leaf_offset, self._leaf_colour, self._leaf_tex, self._floor_tex,
                           self.light, np.float32(self.ambient), self._pilea,
                           np.float32(512 / _LEAF_TEX_PERIOD_M), self._stem_colour)

        # ---- floor, analytically, where no mesh was hit
        light_level = np.float32(0.24 * (self.ambient + 0.75 * float(self.light[2])))
        shade_floor(rgb, part, depth, xn, yn, Rt, C, np.float32(self.plant.floor_z_m),
                    np.asarray(self.plant.center_m, dtype=np.float32), np.float32(self.floor_half_m),
                    self._floor_tex, np.float32(1024 / _FLOOR_TEX_PERIOD_M), light_level, self._shadow)

        if noise_sigma > 0 and rng is None:
            raise ValueError("noise_sigma > 0 needs an rng")
        seed = int(rng.integers(0, 2**62)) if noise_sigma > 0 else 0
        out = to_uint8(rgb, float(noise_sigma), seed)
        return RenderResult(out, leaf_id, part, depth, rays, pose)

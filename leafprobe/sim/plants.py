"""Seeded, parametrised plant generator of the digital twin: Pilea and Chenopodium in a pot.

:func:`generate_plant` builds one plant as a triangle mesh in the world (CNC) frame, metres, with
per-face labels and per-leaf ground truth:

- ``pilea`` (*Pilea peperomioides*): a short central stem; round, peltate, slightly cupped leaves
  on long petioles that attach under the middle of the blade, arranged by the golden angle; older
  (lower) leaves are larger and on longer petioles.
- ``chenopodium`` (*Chenopodium album*): one or two upright stems; alternate ovate-rhomboid,
  slightly toothed leaves on short petioles; the leaves shrink towards the tip, where a few small
  young leaves sit.

Both stand in a dark plastic pot (rim at ``base_z_m``) filled with soil. Leaves vary in size,
tilt, azimuth and curvature; upper leaves overlap lower ones in most views. Leaves never touch
each other: every pair of leaf meshes keeps a vertex clearance larger than the sum of their mesh
spacings (:func:`leafprobe.sim._mesh.max_circumradius`), which makes an intersection impossible.

Face labels: ``face_part`` uses :class:`Part`; ``face_leaf_id`` is the leaf id (0, 1, ...) for
leaf faces and -1 for stem, petiole, pot and soil faces. Leaf blade faces are wound so that their
normals point out of the upper (adaxial) side.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable, Literal

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from leafprobe.errors import ConfigError
from leafprobe.sim._mesh import frame_from_normal, max_circumradius, revolve, star_blade, tube

logger = logging.getLogger(__name__)

__all__ = ["Plant", "LeafTruth", "Part", "PLANT_KINDS", "VARIED_KINDS", "generate_plant", "POT_HEIGHT_M"]

#: Plant kinds :func:`generate_plant` knows.
PLANT_KINDS = ("pilea", "chenopodium", "rosette", "seedling")
#: Kinds whose twin scans randomise lighting, noise and camera-pose error by default
#: (:class:`leafprobe.sim.variation.TwinVariation`); the others keep the nominal setting.
VARIED_KINDS = ("rosette", "seedling")
#: Pot height below the rim (metres); the floor is at ``base_z_m - POT_HEIGHT_M``.
POT_HEIGHT_M = 0.095
_POT_TOP_R = 0.055
_POT_BOTTOM_R = 0.042
_SOIL_DEPTH = 0.012
_DEFAULT_LEAVES = {"pilea": 9, "chenopodium": 11, "rosette": 14, "seedling": 6}
#: Most leaves each kind takes (more do not fit without contact).
_MAX_LEAVES = {"pilea": 20, "chenopodium": 30, "rosette": 18, "seedling": 12}
_PLANT_ATTEMPTS = 6


class Part(IntEnum):
    """Labels of the scene's parts (per face in :class:`Plant`, per pixel in renders)."""

    NONE = 0  #: nothing (black background); renders only
    LEAF = 1
    STEM = 2  #: stems and petioles
    POT = 3
    SOIL = 4
    FLOOR = 5  #: the floor plane; renders only


@dataclass
class LeafTruth:
    """Ground truth of one leaf (world frame, metres).

    Parameters
    ----------
    id : int
        Leaf id, equal to the ``face_leaf_id`` of its faces.
    centroid_m : (3,) float64 ndarray
        A point on the leaf surface, in the middle of the blade (the blade mesh's centre vertex).
    normal : (3,) float64 ndarray
        Unit normal of the blade at ``centroid_m``, out of the upper side.
    area_m2 : float
        One-sided area of the blade, square metres.
    physiology : dict
        The leaf's physiological state (``state`` and the fluorescence model's parameters), from
        :func:`leafprobe.sim.physiology.sample_leaf_physiology`.
    """

    id: int
    centroid_m: NDArray[np.float64]
    normal: NDArray[np.float64]
    area_m2: float
    physiology: dict[str, Any]

    def to_json(self) -> dict:
        """The ``leaves.json`` entry (see docs/architecture.md)."""
        return {
            "id": int(self.id),
            "centroid_m": [float(v) for v in self.centroid_m],
            "normal": [float(v) for v in self.normal],
            "area_m2": float(self.area_m2),
            "physiology": self.physiology,
        }


@dataclass
class Plant:
    """A generated plant with its pot and soil.

    Parameters
    ----------
    kind : str
        ``"pilea"`` or ``"chenopodium"``.
    seed : int
        Seed it was generated from.
    mesh : trimesh.Trimesh
        The whole scene except the floor, metres, world frame.
    face_leaf_id : (F,) int32 ndarray
        Leaf id per face, -1 for stem, petiole, pot and soil.
    face_part : (F,) int8 ndarray
        :class:`Part` per face.
    vertex_uv : (V, 2) float32 ndarray
        Flat local coordinates (metres) per vertex: in the blade's own frame for leaf vertices
        (centre at 0), zero elsewhere; used for textures.
    leaves : list of LeafTruth
        Ground truth per leaf, ordered by id.
    center_m : (2,) tuple
        Plant axis (x, y), metres.
    base_z_m : float
        Height of the pot rim, metres.
    """

    kind: str
    seed: int
    mesh: trimesh.Trimesh
    face_leaf_id: NDArray[np.int32]
    face_part: NDArray[np.int8]
    vertex_uv: NDArray[np.float32]
    leaves: list[LeafTruth]
    center_m: tuple[float, float]
    base_z_m: float

    @property
    def floor_z_m(self) -> float:
        """Height of the floor the pot stands on, metres."""
        return self.base_z_m - POT_HEIGHT_M

    def leaf_mesh(self, leaf_id: int) -> trimesh.Trimesh:
        """The blade of one leaf as its own mesh (metres)."""
        sel = np.flatnonzero(self.face_leaf_id == leaf_id)
        return self.mesh.submesh([sel], append=True, repair=False)


# ----------------------------------------------------------------------------- assembly helpers
class _Builder:
    """Collects parts and checks the leaf clearance."""

    def __init__(self) -> None:
        self.verts: list[NDArray] = []
        self.faces: list[NDArray] = []
        self.part: list[NDArray] = []
        self.leaf: list[NDArray] = []
        self.uv: list[NDArray] = []
        self.nv = 0
        # obstacles for the clearance check: (points, spacing, owner leaf id or -1)
        self.obstacles: list[tuple[cKDTree, float, int, bool]] = []

    def add(self, v: NDArray, f: NDArray, part: Part, leaf_id: int = -1, uv: NDArray | None = None) -> None:
        self.verts.append(v)
        self.faces.append(f + self.nv)
        self.part.append(np.full(len(f), int(part), dtype=np.int8))
        self.leaf.append(np.full(len(f), leaf_id, dtype=np.int32))
        self.uv.append(np.zeros((len(v), 2)) if uv is None else uv)
        self.nv += len(v)

    def clear_of(self, points: NDArray, spacing: float, owner: int, is_leaf: bool, margin: float) -> bool:
        """Whether ``points`` keep clear of every obstacle that could intersect them."""
        for tree, sp, other, other_leaf in self.obstacles:
            if other == owner:
                continue
            if not (is_leaf or other_leaf):
                continue  # stems and petioles may touch each other (they join at the stem)
            d, _ = tree.query(points, k=1, distance_upper_bound=spacing + sp + margin)
            if np.any(np.isfinite(d)):
                return False
        return True

    def add_obstacle(self, points: NDArray, spacing: float, owner: int, is_leaf: bool) -> None:
        self.obstacles.append((cKDTree(points), spacing, owner, is_leaf))


def _bezier(p0: NDArray, p1: NDArray, p2: NDArray, n: int) -> NDArray:
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _unit(v: NDArray) -> NDArray:
    return v / np.linalg.norm(v)


def _pot_and_soil(b: _Builder, center: tuple[float, float], base_z: float, rng: np.random.Generator) -> float:
    """Add pot and soil; return the soil surface height."""
    top, bot, h = _POT_TOP_R, _POT_BOTTOM_R, POT_HEIGHT_M
    soil_z = base_z - _SOIL_DEPTH
    wall = 0.0025
    profile = np.array([
        [bot, base_z - h],
        [top - 0.001, base_z - 0.008],
        [top + 0.002, base_z - 0.007],  # the rim bead
        [top + 0.002, base_z - 0.001],
        [top - 0.0005, base_z],
        [top - wall, base_z - 0.002],
        [top - wall - 0.0009, soil_z - 0.001],
    ])
    v, f = revolve(profile, center=center, sectors=72)
    b.add(v, f, Part.POT)
    # soil: a bumpy disc
    r_soil = top - wall - 0.0009
    rings, sectors = 10, 72
    outline = lambda th: np.full_like(th, r_soil)  # noqa: E731
    phases = rng.uniform(0, 2 * np.pi, 6)
    freqs = rng.uniform(150, 400, 6)

    def bumps(x: NDArray, y: NDArray) -> NDArray:
        z = np.zeros_like(x)
        for k in range(3):
            z += 0.0012 * np.sin(freqs[k] * x + phases[k]) * np.sin(freqs[k + 3] * y + phases[k + 3])
        return z

    v, f, uv = star_blade(outline, rings=rings, sectors=sectors, height=bumps)
    v[:, 2] -= v[1 + (rings - 1) * sectors:, 2].mean()  # margin at soil_z on average
    v = v + [center[0], center[1], soil_z]
    b.add(v, f, Part.SOIL)
    return soil_z


def _leaf_physiology(n: int, rng: np.random.Generator) -> list[dict]:
    """Per-leaf physiology made by simulated light histories, several histories per plant.

    Every plant with two or more leaves holds at least one ``dark-acclimated`` and one
    ``high-light`` leaf (the paper's comparison); the other leaves draw their history from all of
    :data:`leafprobe.sim.physiology.STATES`. The order across the plant is shuffled.
    """
    from leafprobe.sim.physiology import STATES, sample_leaf_physiology

    first = ["dark-acclimated", "high-light"][: max(n, 0)]
    rest = [str(STATES[int(k)]) for k in rng.integers(0, len(STATES), max(n - len(first), 0))]
    histories = np.array(first + rest, dtype=object)
    rng.shuffle(histories)
    return [sample_leaf_physiology(str(h), rng) for h in histories]


def _place_blade(b: _Builder, leaf_id: int, vl: NDArray, fl: NDArray, uvl: NDArray, frame: NDArray,
                 origin: NDArray, petiole: NDArray | None, petiole_r: float, margin: float) -> bool:
    """Transform a blade to the world, check the clearance of blade and petiole, add both."""
    vw = vl @ frame.T + origin
    spacing = max_circumradius(vw, fl)
    if not b.clear_of(vw, spacing, leaf_id, True, margin):
        return False
    pet = None
    if petiole is not None:
        pv, pf = tube(petiole, petiole_r, sides=8, cap_start=False, cap_end=False)
        psp = max_circumradius(pv, pf)
        if not b.clear_of(pv, psp, leaf_id, False, margin):
            return False
        pet = (pv, pf, psp)
    b.add(vw, fl, Part.LEAF, leaf_id, uvl)
    b.add_obstacle(vw, spacing, leaf_id, True)
    if pet is not None:
        b.add(pet[0], pet[1], Part.STEM)
        b.add_obstacle(pet[0], pet[2], leaf_id, False)
    return True


def _add_stem(b: _Builder, path: NDArray, radii: NDArray, *, sides: int) -> None:
    """A stem tube along ``path`` (metres, radius ``radii`` per point), mesh and obstacle."""
    sv, sf = tube(path, radii, sides=sides)
    b.add(sv, sf, Part.STEM)
    b.add_obstacle(sv, max_circumradius(sv, sf), -1, False)


@dataclass(frozen=True)
class _BladePose:
    """Where a petiolate blade sits (metres, world frame): the petiole leaves ``node`` along
    ``pet_dir``; the blade's midrib runs along ``axis`` from its base, its centre ``centre`` at
    ``x_c`` from the base, its face ``normal``."""

    node: NDArray
    pet_dir: NDArray
    pet_len: float
    axis: NDArray
    normal: NDArray
    centre: NDArray
    x_c: float


def _blade_pose(node: NDArray, az: float, *, pet_len: float, pet_el: float, blade_el: float, roll: float,
                x_c: float, node_gap: float) -> _BladePose:
    """Pose of a blade on a petiole from a stem node.

    The petiole leaves ``node_gap`` out from the node towards azimuth ``az`` (radians), rising
    ``pet_el`` above the horizontal for ``pet_len``; the midrib rises ``blade_el`` and the blade
    rolls ``roll`` about it; the blade centre is ``x_c`` along the midrib (metres, radians).
    """
    dirh = np.array([np.cos(az), np.sin(az), 0.0])
    pet_dir = np.cos(pet_el) * dirh + [0, 0, np.sin(pet_el)]
    base = node + node_gap * dirh + pet_len * pet_dir
    axis = np.cos(blade_el) * dirh + [0, 0, np.sin(blade_el)]
    side = _unit(np.cross([0, 0, 1.0], axis))
    up = _unit(np.cross(axis, side))
    normal = np.cos(roll) * up + np.sin(roll) * side
    return _BladePose(node=node, pet_dir=pet_dir, pet_len=pet_len, axis=axis, normal=normal,
                      centre=base + x_c * axis, x_c=x_c)


def _add_petiolate_blade(b: _Builder, leaf_id: int, pose: _BladePose, outline, height, *, rings: int,
                         sectors: int, pet_ctrl: float, petiole_r: float, margin: float,
                         placed: list[tuple[NDArray, NDArray]]) -> bool:
    """Mesh the blade (``outline(theta)``, ``height(x, y)``, metres) at ``pose``, join it to its
    node by a petiole (control point ``pet_ctrl`` of the petiole's length out), and add both when
    clear of what is there (``placed`` gets the blade's centre and normal); ``False`` if not."""
    vl, fl, uvl = star_blade(outline, rings=rings, sectors=sectors, height=height)
    frame = frame_from_normal(pose.normal, pose.axis)
    blade_base = pose.centre + frame @ np.array([-pose.x_c, 0.0, float(height(np.array(-pose.x_c), np.array(0.0)))])
    pet = _bezier(pose.node, pose.node + pet_ctrl * pose.pet_len * pose.pet_dir, blade_base, 8)
    if not _place_blade(b, leaf_id, vl, fl, uvl, frame, pose.centre, pet, petiole_r, margin):
        return False
    placed.append((pose.centre, frame[:, 2]))
    return True


# ------------------------------------------------------------------------------------- species
def _pilea(b: _Builder, n: int, center: NDArray, soil_z: float, rng: np.random.Generator,
           margin: float) -> list[tuple[NDArray, NDArray]]:
    stem_h = rng.uniform(0.05, 0.08) * (1.0 if n <= 14 else min(1.7, n / 14))
    lean = rng.normal(0, 0.004, 2)
    top = np.array([center[0] + lean[0], center[1] + lean[1], soil_z + stem_h])
    bottom = np.array([center[0], center[1], soil_z - 0.003])
    stem_path = _bezier(bottom, (bottom + top) / 2 + [0, 0, 0.005], top, 24)
    _add_stem(b, stem_path, np.linspace(0.0055, 0.0035, 24), sides=10)
    golden = np.deg2rad(137.5)
    az0 = rng.uniform(0, 2 * np.pi)
    placed: list[tuple[NDArray, NDArray]] = []
    leaf_id = 0
    for i in range(n):
        age = 1.0 - i / max(n - 1, 1)  # 1 = oldest (lowest), 0 = youngest (top)
        ok = False
        for attempt in range(60):
            relax = attempt / 60
            s = np.clip(0.25 + 0.7 * (1 - age) + rng.normal(0, 0.05), 0.1, 1.0)
            node = stem_path[0] + s * (stem_path[-1] - stem_path[0])
            az = az0 + i * golden + rng.normal(0, 0.25 + 0.6 * relax)
            radius = float(np.clip(rng.uniform(0.016, 0.024) + 0.014 * age, 0.012, 0.038) * (1 - 0.3 * relax))
            reach = rng.uniform(0.045, 0.075) + 0.035 * age
            rise = rng.uniform(0.02, 0.09) + 0.02 * (1 - age) + relax * rng.uniform(0, 0.05)
            dirh = np.array([np.cos(az), np.sin(az), 0.0])
            centre = node + reach * dirh + [0, 0, rise]
            centre[2] = np.clip(centre[2], -0.295, -0.14)
            # the leaf faces up and outward
            tilt = rng.uniform(np.deg2rad(8), np.deg2rad(45))
            t_az = az + rng.normal(0, 0.5)
            normal = np.array([np.sin(tilt) * np.cos(t_az), np.sin(tilt) * np.sin(t_az), np.cos(tilt)])
            cup = rng.uniform(0.05, 0.16) * radius  # rim raised this much above the centre
            c = cup / radius**2
            e = rng.uniform(-0.4, 0.4) * c
            ph = rng.uniform(0, np.pi)
            ecc = rng.uniform(0.9, 1.0)
            outline = lambda th, r=radius, q=ecc: r * q / np.sqrt((q * np.cos(th)) ** 2 + np.sin(th) ** 2)  # noqa: E731

            def height(x, y, c=c, e=e, ph=ph):
                r2 = x * x + y * y
                th = np.arctan2(y, x)
                return c * r2 + e * r2 * np.cos(2 * th + ph)

            vl, fl, uvl = star_blade(outline, rings=9, sectors=56, height=height)
            spin = rng.uniform(0, 2 * np.pi)
            frame = frame_from_normal(normal, np.array([np.cos(spin), np.sin(spin), 0.0]))
            # the petiole arches from the node up to the underside of the blade centre
            under = centre - 0.0015 * normal
            ctrl = node + 0.6 * reach * dirh + [0, 0, 0.25 * rise]
            ctrl = 0.5 * (ctrl + (under - 0.02 * normal))
            pet = _bezier(node, ctrl, under, 24)
            if _place_blade(b, leaf_id, vl, fl, uvl, frame, centre, pet, 0.0013, margin):
                placed.append((centre, frame[:, 2]))
                ok = True
                break
        if not ok:
            raise ConfigError(
                f"cannot fit {n} pilea leaves without contact (leaf {i} failed); use fewer --leaves"
            )
        leaf_id += 1
    return placed


def _polar_outline(x: NDArray, half: NDArray, min_r: float) -> Callable[[NDArray], NDArray]:
    """The margin ``R(theta)`` (at least ``min_r``) of a blade whose half-width is ``half`` at
    midrib positions ``x`` (metres from the point the radius is measured from)."""
    xs = np.concatenate([x, x[::-1]])
    ys = np.concatenate([half, -half[::-1]])
    th = np.mod(np.arctan2(ys, xs), 2 * np.pi)
    rr = np.hypot(xs, ys)
    order = np.argsort(th)
    th, rr = th[order], rr[order]
    th = np.concatenate([th - 2 * np.pi, th, th + 2 * np.pi])
    rr = np.concatenate([rr, rr, rr])

    def outline(theta: NDArray) -> NDArray:
        return np.maximum(np.interp(np.mod(theta, 2 * np.pi), th, rr), min_r)

    return outline


def _rhomboid_outline(length: float, width: float, x_c: float, teeth: float, rng: np.random.Generator
                      ) -> Callable[[NDArray], NDArray]:
    """Margin ``R(theta)`` of an ovate-rhomboid blade seen from its centre at ``x_c`` on the
    midrib (blade base at x = 0, tip at x = length)."""
    s = np.linspace(0, 1, 400)
    peak = rng.uniform(0.3, 0.42)
    w = np.where(s < peak, np.sin(0.5 * np.pi * np.clip(s / peak, 0, 1)) ** 0.8,
                 np.clip(1 - (s - peak) / (1 - peak), 0, 1) ** 1.15)
    half = 0.5 * width * w
    n_teeth = rng.integers(5, 9)
    half = half * (1 + teeth * np.abs(np.sin(np.pi * n_teeth * s)) * (s > 0.2) * (s < 0.9))
    return _polar_outline(s * length - x_c, half, 0.15 * width)


def _chenopodium(b: _Builder, n: int, center: NDArray, soil_z: float, rng: np.random.Generator,
                 margin: float) -> list[tuple[NDArray, NDArray]]:
    n_stems = (1 if n < 8 or rng.random() < 0.5 else 2) if n <= 20 else int(np.ceil(n / 8))
    stems = []
    side_az = rng.uniform(0, 2 * np.pi)
    for k in range(n_stems):
        off = np.zeros(2)
        if k:  # side shoots around the main stem
            a = side_az + 2 * np.pi * (k - 1) / (n_stems - 1) + rng.normal(0, 0.2)
            off = 0.022 * np.array([np.cos(a), np.sin(a)])
        height = rng.uniform(0.15, 0.18) if k == 0 else rng.uniform(0.10, 0.14)
        lean = rng.normal(0, 0.012, 2) + 0.6 * off
        base = np.array([center[0] + off[0], center[1] + off[1], soil_z - 0.003])
        tip = base + [lean[0], lean[1], height]
        tip[2] = min(tip[2], -0.125)
        mid = 0.5 * (base + tip) + np.r_[rng.normal(0, 0.006, 2), 0.0]
        path = _bezier(base, mid, tip, 60)
        _add_stem(b, path, np.linspace(0.0032, 0.0013, 60), sides=8)
        stems.append(path)
    if n_stems == 1:
        share = [n]
    else:  # the main stem carries the most leaves
        main = n - n // 3 if n_stems == 2 else int(round(n / n_stems * 1.3))
        rest = n - main
        share = [main] + [rest // (n_stems - 1) + (1 if i < rest % (n_stems - 1) else 0) for i in range(n_stems - 1)]
    placed: list[tuple[NDArray, NDArray]] = []
    leaf_id = 0
    for path, m in zip(stems, share):
        az0 = rng.uniform(0, 2 * np.pi)
        seg = np.cumsum(np.r_[0, np.linalg.norm(np.diff(path, axis=0), axis=1)])
        for j in range(m):
            frac = j / max(m - 1, 1)  # 0 = lowest, 1 = tip
            ok = False
            for attempt in range(60):
                relax = attempt / 60
                s = 0.3 + 0.68 * frac + rng.normal(0, 0.02)
                s = float(np.clip(s, 0.2, 0.99))
                node = np.array([np.interp(s * seg[-1], seg, path[:, d]) for d in range(3)])
                az = az0 + j * np.deg2rad(137.5) + rng.normal(0, 0.2 + 0.8 * relax)
                young = frac > 0.8
                length = (rng.uniform(0.008, 0.016) if young else
                          rng.uniform(0.035, 0.055) * (1 - 0.55 * frac)) * (1 - 0.35 * relax)
                width = length * rng.uniform(0.6, 0.85)
                pet_len = length * rng.uniform(0.25, 0.5)
                pet_el = rng.uniform(np.deg2rad(25), np.deg2rad(60))
                blade_el = rng.uniform(np.deg2rad(-25), np.deg2rad(35)) if not young else rng.uniform(0.4, 1.1)
                x_c = 0.42 * length
                pose = _blade_pose(node, az, pet_len=pet_len, pet_el=pet_el, blade_el=blade_el,
                                   roll=rng.normal(0, 0.25), x_c=x_c, node_gap=0.002)
                if not (-0.30 < pose.centre[2] < -0.115):
                    logger.debug("leaf %d attempt %d: centre z %.3f out of range", leaf_id, attempt, pose.centre[2])
                    continue
                arch = rng.uniform(0.3, 1.6) / length  # midrib arching (1/m)
                fold = rng.uniform(0.0, 1.6) / width   # halves folded up (1/m)
                outline = _rhomboid_outline(length, width, x_c, rng.uniform(0.0, 0.06), rng)

                def height(x, y, a=arch, f=fold):
                    return -0.5 * a * x * x + 0.5 * f * y * y

                if _add_petiolate_blade(b, leaf_id, pose, outline, height, rings=7 if young else 10, sectors=48,
                                        pet_ctrl=0.5, petiole_r=0.0009, margin=margin, placed=placed):
                    ok = True
                    break
            if not ok:
                raise ConfigError(
                    f"cannot fit {n} chenopodium leaves without contact (leaf {leaf_id} failed); use fewer --leaves"
                )
            leaf_id += 1
    return placed


def _spatulate_outline(length: float, width: float, x_c: float, rng: np.random.Generator
                       ) -> Callable[[NDArray], NDArray]:
    """Margin ``R(theta)`` of an obovate-spatulate blade (Arabidopsis rosette leaf) seen from its
    centre at ``x_c`` on the midrib (blade base at x = 0, rounded tip at x = length)."""
    s = np.linspace(0, 1, 400)
    peak = rng.uniform(0.55, 0.72)  # widest beyond the middle
    w = np.where(s < peak, np.sin(0.5 * np.pi * np.clip(s / peak, 0, 1)) ** 1.4,
                 np.sqrt(np.clip(1 - ((s - peak) / (1 - peak)) ** 2, 0, 1)))
    half = 0.5 * width * np.maximum(w, 0.12 * (s < 0.05))
    return _polar_outline(s * length - x_c, half, 0.12 * width)


def _curled_height(length: float, width: float, rng: np.random.Generator, *, cup: tuple[float, float],
                   arch: tuple[float, float]) -> Callable[[NDArray, NDArray], NDArray]:
    """Randomised blade curl: margins raised (``cup``, in 1/width) and midrib bent (``arch``, in
    1/length; positive bends the tip down, negative up), zero slope at the centre."""
    fold = rng.uniform(*cup) / width
    bend = rng.uniform(*arch) / length
    twist = rng.normal(0, 0.12) / (length * width)

    def height(x, y, f=fold, a=bend, t=twist):
        return 0.5 * f * y * y - 0.5 * a * x * x + t * x * y * np.abs(x) / max(length, 1e-9)

    return height


def _rosette(b: _Builder, n: int, center: NDArray, soil_z: float, rng: np.random.Generator,
             margin: float) -> list[tuple[NDArray, NDArray]]:
    """Arabidopsis-like rosette: a short crown above the soil, many small spatulate cupped leaves
    on petioles radiating by the golden angle, older ones longer and flatter, young ones small and
    upright in the centre; often a thin bolting stem, which then carries the youngest two to four
    leaves as small cauline leaves (0.3-1.5 cm², nearly sessile) at nodes along it, as on
    romi-virtual_plant's inflorescence."""
    crown_h = rng.uniform(0.016, 0.026)
    crown = np.array([center[0] + rng.normal(0, 0.002), center[1] + rng.normal(0, 0.002), soil_z + crown_h])
    internode = 0.0016  # the rosette's compressed stem: each younger leaf a little higher
    bottom = np.array([center[0], center[1], soil_z - 0.003])
    crown_top = crown + [0, 0, internode * n]
    _add_stem(b, _bezier(bottom, 0.5 * (bottom + crown_top), crown_top, 30), np.linspace(0.0028, 0.0020, 30),
              sides=10)
    path = None
    if rng.random() < 0.6:  # a bolting inflorescence stem
        top = crown_top + [rng.normal(0, 0.01), rng.normal(0, 0.01), rng.uniform(0.10, 0.16)]
        top[2] = min(top[2], -0.13)
        path = _bezier(crown_top, 0.5 * (crown_top + top) + np.r_[rng.normal(0, 0.005, 2), 0.0], top, 120)
        _add_stem(b, path, np.linspace(0.0011, 0.0006, 120), sides=6)
    n_cauline = min(int(rng.integers(2, 5)), n - 4) if path is not None and n >= 6 else 0
    n_rosette = n - n_cauline
    golden = np.deg2rad(137.5)
    az0 = rng.uniform(0, 2 * np.pi)
    placed: list[tuple[NDArray, NDArray]] = []
    for i in range(n_rosette):
        age = 1.0 - i / max(n_rosette - 1, 1)  # 1 = oldest (outer), 0 = youngest (centre)
        ok = False
        for attempt in range(80):
            relax = attempt / 80
            length = rng.uniform(0.014, 0.022) + 0.016 * age
            length *= 1 - 0.45 * relax
            width = length * rng.uniform(0.42, 0.62)
            pet_len = (0.25 + 0.45 * age) * length * rng.uniform(0.7, 1.2)
            az = az0 + i * golden + rng.normal(0, 0.15 + 0.6 * relax)
            node = crown + [0, 0, internode * i] + 0.0018 * np.array([np.cos(az), np.sin(az), 0.0])  # on the crown
            pet_el = np.deg2rad(rng.uniform(5, 25) + 45 * (1 - age) ** 1.5) + relax * rng.uniform(0, 0.4)
            blade_el = np.deg2rad(rng.uniform(-5, 25) + 45 * (1 - age) ** 1.5) + relax * rng.uniform(0, 0.5)
            x_c = 0.56 * length
            pose = _blade_pose(node, az, pet_len=pet_len, pet_el=pet_el, blade_el=blade_el,
                               roll=rng.normal(0, 0.2), x_c=x_c, node_gap=0.002)
            outline = _spatulate_outline(length, width, x_c, rng)
            height = _curled_height(length, width, rng, cup=(0.4, 1.5), arch=(-0.5, 0.8))
            if _add_petiolate_blade(b, i, pose, outline, height, rings=7, sectors=40, pet_ctrl=0.6,
                                    petiole_r=0.0007, margin=margin, placed=placed):
                ok = True
                break
        if not ok:
            raise ConfigError(f"cannot fit {n} rosette leaves without contact (leaf {i} failed); use fewer --leaves")
    if n_cauline:
        _cauline_leaves(b, path, range(n_rosette, n), rng, margin, placed)
    return placed


def _cauline_leaves(b: _Builder, path: NDArray, leaf_ids: range, rng: np.random.Generator, margin: float,
                    placed: list[tuple[NDArray, NDArray]]) -> None:
    """Small, nearly sessile leaves at nodes along an inflorescence ``path`` (metres), spread
    over its length and around it, each spatulate and a little cupped."""
    seg = np.cumsum(np.r_[0, np.linalg.norm(np.diff(path, axis=0), axis=1)])
    spots = np.sort(rng.uniform(0.2, 0.92, len(leaf_ids)))
    az0 = rng.uniform(0, 2 * np.pi)
    for k, leaf_id in enumerate(leaf_ids):
        for attempt in range(60):
            relax = attempt / 60
            s = float(np.clip(spots[k] + rng.normal(0, 0.08 * relax), 0.1, 0.97))
            node = np.array([np.interp(s * seg[-1], seg, path[:, d]) for d in range(3)])
            length = rng.uniform(0.009, 0.02) * (1 - 0.3 * relax)
            width = length * rng.uniform(0.35, 0.6)
            x_c = 0.5 * length
            az = az0 + k * np.deg2rad(137.5) + rng.normal(0, 0.2 + 0.8 * relax)
            # a short petiole: the blade's base keeps the builder's clearance from the stem
            pose = _blade_pose(node, az, pet_len=0.003 + length * rng.uniform(0.05, 0.25),
                               pet_el=rng.uniform(0.3, 1.0), blade_el=rng.uniform(0.0, 0.8),
                               roll=rng.normal(0, 0.25), x_c=x_c, node_gap=0.0015)
            outline = _spatulate_outline(length, width, x_c, rng)
            height = _curled_height(length, width, rng, cup=(0.2, 1.2), arch=(-0.4, 0.6))
            if _add_petiolate_blade(b, leaf_id, pose, outline, height, rings=6, sectors=32, pet_ctrl=0.5,
                                    petiole_r=0.0005, margin=margin, placed=placed):
                break
        else:
            raise ConfigError(f"cannot fit cauline leaf {leaf_id} on the inflorescence without contact")


def _seedling(b: _Builder, n: int, center: NDArray, soil_z: float, rng: np.random.Generator,
              margin: float) -> list[tuple[NDArray, NDArray]]:
    """Young Chenopodium seedlings (as in the Plant3DImager scans): one to three thin upright stems,
    each with opposite leaf pairs (decussate) near the top, the youngest pair small, upright and
    close together at the tip, older pairs larger and spreading; sometimes cotyledons below."""
    n_stems = 1 if n < 4 else (int(rng.integers(2, 4)) if n >= 10 else (2 if rng.random() < 0.6 else 1))
    share = [n // n_stems + (1 if k < n % n_stems else 0) for k in range(n_stems)]
    az_s = rng.uniform(0, 2 * np.pi)
    placed: list[tuple[NDArray, NDArray]] = []
    leaf_id = 0
    for k, m in enumerate(share):
        off = np.zeros(2) if k == 0 else 0.03 * np.array([np.cos(az_s + 2.2 * k), np.sin(az_s + 2.2 * k)])
        height = rng.uniform(0.09, 0.16) * (1.0 if k == 0 else rng.uniform(0.6, 0.95))
        base = np.array([center[0] + off[0], center[1] + off[1], soil_z - 0.003])
        tip = base + np.r_[rng.normal(0, 0.008, 2) + 0.25 * off, height]
        mid = 0.5 * (base + tip) + np.r_[rng.normal(0, 0.004, 2), 0.0]
        path = _bezier(base, mid, tip, 40)
        _add_stem(b, path, np.linspace(0.0019, 0.0011, 40), sides=8)
        seg = np.cumsum(np.r_[0, np.linalg.norm(np.diff(path, axis=0), axis=1)])
        n_pairs = int(np.ceil(m / 2))
        gap = rng.uniform(0.012, 0.022)  # internode below the top pair
        az0 = rng.uniform(0, np.pi)
        for j in range(m):
            pair = j // 2  # 0 = top (youngest)
            ok = False
            for attempt in range(60):
                relax = attempt / 60
                dist_from_top = pair * gap * rng.uniform(0.8, 1.2) + 0.002 + relax * 0.004
                s = float(np.clip(1 - dist_from_top / seg[-1], 0.15, 0.995))
                node = np.array([np.interp(s * seg[-1], seg, path[:, d]) for d in range(3)])
                age = min(1.0, pair / max(n_pairs - 1, 1)) if n_pairs > 1 else 0.5
                az = az0 + pair * 0.5 * np.pi + (j % 2) * np.pi + rng.normal(0, 0.12 + 0.5 * relax)
                if pair == 0 and n_pairs > 1:  # the young pair at the tip: small, upright, close
                    length = rng.uniform(0.010, 0.018)
                    pet_el = rng.uniform(1.0, 1.3) - 0.4 * relax
                    blade_el = rng.uniform(0.75, 1.15) - 0.5 * relax
                else:
                    length = rng.uniform(0.022, 0.036) + 0.012 * age
                    pet_el = rng.uniform(0.35, 0.8) - 0.2 * relax
                    blade_el = rng.uniform(-0.15, 0.45)
                length *= 1 - 0.3 * relax
                width = length * rng.uniform(0.55, 0.8)
                pet_len = length * rng.uniform(0.25, 0.55)
                x_c = 0.42 * length
                pose = _blade_pose(node, az, pet_len=pet_len, pet_el=pet_el, blade_el=blade_el,
                                   roll=rng.normal(0, 0.2), x_c=x_c, node_gap=0.0015)
                if not (-0.30 < pose.centre[2] < -0.12):
                    continue
                outline = _rhomboid_outline(length, width, x_c, rng.uniform(0.0, 0.05), rng)
                height = _curled_height(length, width, rng, cup=(0.0, 1.6), arch=(-0.4, 1.0))
                if _add_petiolate_blade(b, leaf_id, pose, outline, height, rings=7, sectors=40, pet_ctrl=0.5,
                                        petiole_r=0.0007, margin=margin, placed=placed):
                    ok = True
                    break
            if not ok:
                raise ConfigError(
                    f"cannot fit {n} seedling leaves without contact (leaf {leaf_id} failed); use fewer --leaves")
            leaf_id += 1
    return placed


_GROWERS = {"pilea": _pilea, "chenopodium": _chenopodium, "rosette": _rosette, "seedling": _seedling}


# ------------------------------------------------------------------------------------ generator
def generate_plant(
    kind: Literal["pilea", "chenopodium"] | str,
    *,
    seed: int,
    leaves: int | None = None,
    center_m: tuple[float, float] = (0.375, 0.35),
    base_z_m: float = -0.315,
    clearance_m: float = 0.001,
) -> Plant:
    """Generate a plant, its pot and soil, seeded and reproducible.

    Parameters
    ----------
    kind : {"pilea", "chenopodium"}
        Species model (see the module docstring).
    seed : int
        Seed of the generator; the same arguments give the same plant.
    leaves : int, optional
        Number of leaves (pilea 1 to 20, chenopodium 1 to 30); default 9 for pilea, 11 for
        chenopodium.
    center_m : (2,) tuple of float
        Plant axis (x, y) in the world frame, metres (the scan path's ``center_m``).
    base_z_m : float
        Height of the pot rim, metres (the scan path's ``plant_base_z_m``); the leaves end up
        between about 0.02 and 0.19 m above it.
    clearance_m : float
        Extra gap (metres) kept between any two leaves beyond their mesh spacing.

    Returns
    -------
    Plant

    Raises
    ------
    ConfigError
        Unknown ``kind``, a leaf count out of range, or leaves that cannot be placed without
        touching each other (after six layouts).

    Examples
    --------
    >>> plant = generate_plant("pilea", seed=0)
    >>> len(plant.leaves), int(plant.face_leaf_id.max())
    (9, 8)
    >>> {"dark-acclimated", "high-light"} <= {leaf.physiology["state"] for leaf in plant.leaves}
    True
    """
    if kind not in PLANT_KINDS:
        raise ConfigError(f"unknown plant type {kind!r}; use one of {', '.join(PLANT_KINDS)}")
    n = _DEFAULT_LEAVES[kind] if leaves is None else int(leaves)
    if not 1 <= n <= _MAX_LEAVES[kind]:
        raise ConfigError(f"--leaves must be between 1 and {_MAX_LEAVES[kind]} for {kind}, got {leaves}")
    center = np.array([float(center_m[0]), float(center_m[1])])
    # positions were designed for the default rim height; shift them with base_z_m
    dz = float(base_z_m) - (-0.315)
    grow = _GROWERS[kind]
    for attempt in range(_PLANT_ATTEMPTS):  # a crowded layout is re-drawn (deterministically)
        key = [int(seed), PLANT_KINDS.index(kind)] + ([attempt] if attempt else [])
        rng = np.random.default_rng(np.random.SeedSequence(key))
        geo_rng, phys_rng = rng.spawn(2)
        b = _Builder()
        soil_z = _pot_and_soil(b, (center[0], center[1]), float(base_z_m), geo_rng)
        try:
            placed = grow(b, n, center, soil_z - dz, geo_rng, clearance_m)
            break
        except ConfigError:
            if attempt == _PLANT_ATTEMPTS - 1:
                raise
            logger.debug("%s seed %d: layout %d too crowded, drawing another", kind, seed, attempt)
    vertices = np.concatenate(b.verts)
    faces = np.concatenate(b.faces)
    face_part = np.concatenate(b.part)
    face_leaf = np.concatenate(b.leaf)
    uv = np.concatenate(b.uv).astype(np.float32)
    # everything but pot and soil was built at the reference height
    shift = np.zeros(len(vertices), dtype=bool)
    for f_mask in (face_part == Part.LEAF, face_part == Part.STEM):
        shift[np.unique(faces[f_mask])] = True
    vertices[shift, 2] += dz
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    physiology = _leaf_physiology(n, phys_rng)
    area = np.bincount(face_leaf[face_leaf >= 0], weights=mesh.area_faces[face_leaf >= 0], minlength=n)
    truths = []
    for i, (centre, normal) in enumerate(placed):
        c = np.array(centre, dtype=float) + [0, 0, dz]
        truths.append(LeafTruth(i, c, _unit(np.asarray(normal, dtype=float)), float(area[i]), physiology[i]))
    logger.debug("generated %s seed %d: %d leaves, %d faces", kind, seed, n, len(faces))
    return Plant(kind=kind, seed=int(seed), mesh=mesh, face_leaf_id=face_leaf, face_part=face_part,
                 vertex_uv=uv, leaves=truths, center_m=(float(center[0]), float(center[1])),
                 base_z_m=float(base_z_m))

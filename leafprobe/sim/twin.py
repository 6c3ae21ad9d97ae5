"""The digital twin: one plant, the rig's head kinematics and camera, and the robot's state.

:class:`DigitalTwin` is what the simulated devices share: :class:`~leafprobe.devices.cnc.sim.SimCNC`
writes the CNC position into it, :class:`~leafprobe.devices.gimbal.sim.SimGimbal` the gimbal's
device angles, :class:`~leafprobe.devices.camera.sim.SimCamera` renders the plant from the
resulting camera pose, and the simulated fluorometer asks it which leaf the sensor faces.

When the camera runs in another process than the CNC (the RCOM gimbal node), give the twin a
``position_source``: a callable returning the current CNC position (metres), e.g. a call to the
CNC node. Likewise ``angles_source`` for the gimbal angles. Time comes from an injected clock
(:mod:`leafprobe.clock`), shared by the simulated devices so that a simulated scan runs faster
than real time.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.clock import Clock, SimClock
from leafprobe.geometry import CameraIntrinsics, CameraPose, HeadKinematics
from leafprobe.sim.plants import Part, Plant, VARIED_KINDS, generate_plant
from leafprobe.sim.render import Renderer, RenderResult
from leafprobe.sim.variation import TwinVariation
from leafprobe.errors import ConfigError
from leafprobe.sim._movement import move_leaves

if TYPE_CHECKING:
    from leafprobe.config import Config

logger = logging.getLogger(__name__)

__all__ = ["DigitalTwin", "SensorHit"]

#: Default sensor noise of simulated pictures, 8-bit grey levels.
DEFAULT_NOISE_SIGMA = 1.5


@dataclass(frozen=True)
class SensorHit:
    """What the fluorescence sensor's axis meets on the plant.

    Parameters
    ----------
    leaf_id : int
        The leaf hit (-1 when the axis meets a stem, the pot or the soil).
    part : Part
        What was hit.
    gap_m : float
        Distance from the sensor aperture to the hit point along the axis, metres.
    angle_rad : float
        Angle between the sensor axis and the surface normal, radians (0 = square on).
    point_m : (3,) ndarray
        The hit point, world frame, metres.
    location : (float, float)
        The hit point in leaf-local normalised coordinates (u, v), clipped to [-1, 1]
        (0, 0 at the leaf centre; unit = the leaf's largest extent from its centre).
    """

    leaf_id: int
    part: Part
    gap_m: float
    angle_rad: float
    point_m: NDArray[np.float64]
    location: tuple[float, float]


class DigitalTwin:
    """Simulated plant and robot state.

    Parameters
    ----------
    plant : Plant
        The plant in the world frame.
    intrinsics : CameraIntrinsics
        The simulated camera (pixels).
    kinematics : HeadKinematics
        Head model mapping CNC position and device angles to the camera pose.
    clock : Clock, optional
        Time source of the simulated devices (default: a :class:`~leafprobe.clock.SimClock`
        that never really sleeps).
    noise_sigma : float
        Sensor noise of the pictures, grey levels (0 = none).
    seed : int
        Seed of the sensor noise.
    position_source : callable, optional
        Returns the current CNC position, (3,) metres; default: the position the simulated CNC
        wrote into :attr:`cnc_position`.
    angles_source : callable, optional
        Returns the current gimbal device angles (pan, tilt) in radians; default:
        :attr:`gimbal_angles`.
    threads : int
        Threads the renderer uses per view.
    variation : TwinVariation, optional
        Lighting, noise and camera-pose error of this scan (default: the fixed light, no pose
        error, ``noise_sigma``). With a pose error, :meth:`grab` renders from the perturbed pose
        while the devices keep reporting the nominal one.
    """

    def __init__(self, plant: Plant, *, intrinsics: CameraIntrinsics, kinematics: HeadKinematics,
                 clock: Clock | None = None, noise_sigma: float = DEFAULT_NOISE_SIGMA, seed: int = 0,
                 position_source: Callable[[], ArrayLike] | None = None,
                 angles_source: Callable[[], tuple[float, float]] | None = None,
                 threads: int = 2, variation: TwinVariation | None = None) -> None:
        self.plant = plant
        self.intrinsics = intrinsics
        self.kinematics = kinematics
        self.clock: Clock = clock if clock is not None else SimClock()
        self.variation = variation if variation is not None else TwinVariation.nominal(noise_sigma)
        self.noise_sigma = float(self.variation.noise_sigma)
        self.position_source = position_source
        self.angles_source = angles_source
        self.renderer = Renderer(plant, threads=threads, texture_seed=plant.seed,
                                 light_dir=self.variation.light_dir, ambient=self.variation.ambient)
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
        self._pose_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
        self._lock = threading.Lock()
        #: CNC position written by the simulated CNC, (3,) metres.
        self.cnc_position = np.zeros(3)
        #: Gimbal device angles (pan, tilt) written by the simulated gimbal, radians.
        self.gimbal_angles: tuple[float, float] = (0.0, 0.0)
        #: The last view rendered by :meth:`grab` (with its pose and ground truth).
        self.last_render: RenderResult | None = None

    @classmethod
    def from_config(cls, config: "Config", *, plant: str = "pilea", seed: int = 0, leaves: int | None = None,
                    clock: Clock | None = None, scale: float = 1.0, noise_sigma: float = DEFAULT_NOISE_SIGMA,
                    position_source: Callable[[], ArrayLike] | None = None,
                    angles_source: Callable[[], tuple[float, float]] | None = None,
                    variation: TwinVariation | bool | None = None) -> "DigitalTwin":
        """A twin for a configuration: the plant at the scan path's centre and base height, the
        rig's kinematics and intrinsics (``scale`` < 1 renders smaller pictures with scaled
        intrinsics).

        ``variation``: a :class:`TwinVariation`; ``True`` draws one from ``seed``
        (:meth:`TwinVariation.draw`), ``False`` keeps the nominal setting; ``None`` (default)
        draws one for the plant kinds in :data:`~leafprobe.sim.plants.VARIED_KINDS` (``rosette``,
        ``seedling``) and keeps the nominal setting for the others.

        Raises
        ------
        ConfigError
            Unknown plant type or leaf count out of range.
        """
        p = generate_plant(plant, seed=seed, leaves=leaves, center_m=config.scan.center_m,
                           base_z_m=config.scan.plant_base_z_m)
        intr = config.rig.intrinsics.to_intrinsics()
        if scale != 1.0:
            if not 0 < scale <= 4:
                raise ConfigError(f"image scale must be in (0, 4], got {scale}")
            intr = intr.scaled(scale)
        if variation is None:
            variation = plant in VARIED_KINDS
        if isinstance(variation, bool):
            variation = TwinVariation.draw(seed) if variation else TwinVariation.nominal(noise_sigma)
        return cls(p, intrinsics=intr, kinematics=config.rig.kinematics.to_kinematics(), clock=clock,
                   noise_sigma=noise_sigma, seed=seed, position_source=position_source,
                   angles_source=angles_source, variation=variation)

    def move_leaves(self, *, seed: int, max_shift_m: float = 0.01, max_angle_deg: float = 10.0) -> None:
        """Move every leaf of the plant rigidly (between scan and probe; :mod:`leafprobe.sim._movement`).

        The renderer and the sensor then see the moved plant.
        """
        self.plant = move_leaves(self.plant, seed=seed, max_shift_m=max_shift_m, max_angle_deg=max_angle_deg)
        self.renderer = Renderer(self.plant, threads=self.renderer.threads, texture_seed=self.plant.seed)

    # ----------------------------------------------------------------------------- state
    def current_position(self) -> NDArray[np.float64]:
        """Current CNC position, (3,) metres (from ``position_source`` when given)."""
        if self.position_source is not None:
            return np.asarray(self.position_source(), dtype=float).reshape(3)
        with self._lock:
            return self.cnc_position.copy()

    def current_angles(self) -> tuple[float, float]:
        """Current gimbal device angles (pan, tilt), radians."""
        if self.angles_source is not None:
            pan, tilt = self.angles_source()
            return float(pan), float(tilt)
        with self._lock:
            return self.gimbal_angles

    def set_position(self, position: ArrayLike) -> None:
        """Record the CNC position (metres); called by the simulated CNC."""
        with self._lock:
            self.cnc_position = np.asarray(position, dtype=float).reshape(3).copy()

    def set_angles(self, pan: float, tilt: float) -> None:
        """Record the gimbal device angles (radians); called by the simulated gimbal."""
        with self._lock:
            self.gimbal_angles = (float(pan), float(tilt))

    def camera_pose(self) -> CameraPose:
        """The camera's world-to-camera pose for the current CNC position and gimbal angles."""
        return self.kinematics.camera_pose(self.current_position(), *self.current_angles())

    # ---------------------------------------------------------------------------- render
    def render(self, pose: CameraPose | None = None, *, noise: bool = True) -> RenderResult:
        """Render the plant from ``pose`` (default: the current camera pose)."""
        pose = self.camera_pose() if pose is None else pose
        sigma = self.noise_sigma if noise else 0.0
        return self.renderer.render(pose, self.intrinsics, noise_sigma=sigma,
                                    rng=self._rng if sigma > 0 else None)

    def grab(self) -> NDArray[np.uint8]:
        """A picture from the current pose, (H, W, 3) uint8; keeps it in :attr:`last_render`.

        With a camera-pose error (:attr:`variation`) the picture is taken from the perturbed
        pose; ``last_render.pose`` is that true pose and ``last_render.reported_pose`` the
        nominal one.
        """
        nominal = self.camera_pose()
        if self.variation.has_pose_error:
            res = self.render(self.variation.perturb(nominal, self._pose_rng))
            res.reported_pose = nominal
        else:
            res = self.render(nominal)
        self.last_render = res
        return res.rgb

    # ---------------------------------------------------------------------------- sensor
    def sensor_target(self, cnc_position: ArrayLike | None = None,
                      angles: tuple[float, float] | None = None) -> SensorHit | None:
        """What the fluorescence sensor faces (``None``: nothing of the plant within 1 m).

        Parameters
        ----------
        cnc_position : (3,) array_like, optional
            CNC position, metres (default: current).
        angles : (float, float), optional
            Gimbal device angles, radians (default: current).
        """
        pos = self.current_position() if cnc_position is None else np.asarray(cnc_position, dtype=float)
        pan, tilt = self.current_angles() if angles is None else angles
        origin, direction = self.kinematics.sensor_ray(pos, pan, tilt)
        res = self.renderer._cast(origin[None].astype(np.float32), direction[None].astype(np.float32))
        f = int(res["primID"][0])
        t = float(res["tfar"][0])
        if f < 0 or not np.isfinite(t) or t > 1.0:
            return None
        mesh = self.plant.mesh
        n = np.asarray(mesh.face_normals[f], dtype=float)
        angle = float(np.arccos(np.clip(abs(np.dot(n, direction)), 0.0, 1.0)))
        lid = int(self.plant.face_leaf_id[f])
        part = Part(int(self.plant.face_part[f]))
        loc = (0.0, 0.0)
        if lid >= 0:
            u, v = float(res["u"][0]), float(res["v"][0])
            tri = mesh.faces[f]
            uv = self.plant.vertex_uv[tri]
            p_uv = (1 - u - v) * uv[0] + u * uv[1] + v * uv[2]
            faces = mesh.faces[self.plant.face_leaf_id == lid]
            extent = float(np.abs(self.plant.vertex_uv[faces.ravel()]).max()) or 1.0
            loc = (float(np.clip(p_uv[0] / extent, -1, 1)), float(np.clip(p_uv[1] / extent, -1, 1)))
        return SensorHit(lid, part, t, angle, origin + t * direction, loc)

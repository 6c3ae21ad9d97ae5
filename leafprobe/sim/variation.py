"""Per-scan randomisation of the digital twin: lighting, sensor noise and camera-pose error.

A real rig never renders from exactly the pose its kinematics report: the camera sits a little off
in its mount and every stop of the CNC and gimbal lands a little off. :class:`TwinVariation`
holds one scan's draw of

- the main light's direction (azimuth, elevation) and the ambient level,
- the sensor noise (8-bit grey levels),
- a systematic camera mount error (a small rotation about the camera's own axes and an offset,
  the same for every view) and a per-view jitter (rotation and translation, drawn per picture).

The twin renders from the perturbed pose while the rig keeps reporting the nominal one, so a
reconstruction from robot poses sees the pose error of a real rig (a few mm, about 1 degree at
most). :meth:`TwinVariation.nominal` is the fixed, error-free setting the twin used before
(``pilea`` and ``chenopodium`` keep it by default so that their scans stay as they were);
:meth:`TwinVariation.draw` is a seeded random draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from leafprobe.geometry import CameraPose

__all__ = ["TwinVariation", "NOMINAL_LIGHT_DIR", "NOMINAL_AMBIENT"]

#: The twin's fixed light direction and ambient level (the nominal setting).
NOMINAL_LIGHT_DIR = (0.3, 0.2, 1.0)
NOMINAL_AMBIENT = 0.30


def _rotation(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector (radians), Rodrigues."""
    th = float(np.linalg.norm(rotvec))
    if th < 1e-15:
        return np.eye(3)
    k = rotvec / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


@dataclass(frozen=True)
class TwinVariation:
    """One scan's lighting, noise and camera-pose error.

    Parameters
    ----------
    light_dir : (3,) tuple of float
        Direction towards the main light, world frame (not necessarily unit).
    ambient : float
        Ambient light fraction.
    noise_sigma : float
        Sensor noise, 8-bit grey levels.
    mount_rotvec : (3,) tuple of float
        Systematic camera rotation, radians, as a rotation vector in the camera frame (x right,
        y down, z along the optical axis).
    mount_offset_m : (3,) tuple of float
        Systematic camera offset, metres, camera frame.
    jitter_rad : float
        Standard deviation of the per-view rotation error about each camera axis, radians.
    jitter_m : float
        Standard deviation of the per-view position error along each axis, metres.
    """

    light_dir: tuple[float, float, float] = NOMINAL_LIGHT_DIR
    ambient: float = NOMINAL_AMBIENT
    noise_sigma: float = 1.5
    mount_rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    jitter_rad: float = 0.0
    jitter_m: float = 0.0

    @classmethod
    def nominal(cls, noise_sigma: float = 1.5) -> "TwinVariation":
        """The fixed light and no pose error."""
        return cls(noise_sigma=float(noise_sigma))

    @classmethod
    def draw(cls, seed: int, *, pose_error: float = 1.0) -> "TwinVariation":
        """A seeded random variation.

        Parameters
        ----------
        seed : int
            Seed of the draw (the scan's seed).
        pose_error : float
            Scale of the camera-pose error (1 = the real rig's size: mount error up to about
            0.5 degree and 2 mm, per-view jitter of about 0.15 degree and 0.6 mm standard
            deviation; 0 = none).

        Returns
        -------
        TwinVariation
        """
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(np.deg2rad(45), np.deg2rad(85))
        light = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
        s = float(pose_error)
        mount_rot = rng.uniform(-1, 1, 3) * np.deg2rad(0.5) * s
        mount_off = rng.uniform(-1, 1, 3) * 0.002 * s
        return cls(light_dir=tuple(float(v) for v in light), ambient=float(rng.uniform(0.18, 0.42)),
                   noise_sigma=float(rng.uniform(1.0, 3.5)),
                   mount_rotvec=tuple(float(v) for v in mount_rot),
                   mount_offset_m=tuple(float(v) for v in mount_off),
                   jitter_rad=float(np.deg2rad(rng.uniform(0.05, 0.2)) * s),
                   jitter_m=float(rng.uniform(0.0002, 0.001) * s))

    @property
    def has_pose_error(self) -> bool:
        """Whether the rendered pose differs from the reported one."""
        return bool(any(self.mount_rotvec) or any(self.mount_offset_m) or self.jitter_rad or self.jitter_m)

    def perturb(self, pose: CameraPose, rng: np.random.Generator) -> CameraPose:
        """The pose the picture is really taken from, given the nominal (reported) pose.

        Parameters
        ----------
        pose : CameraPose
            Nominal world-to-camera pose, metres.
        rng : numpy.random.Generator
            Source of the per-view jitter.

        Returns
        -------
        CameraPose
            ``x_cam' = E (x_cam - o)`` with ``E`` the mount rotation times a jitter rotation and
            ``o`` the mount offset plus a jitter offset (camera frame, metres).
        """
        if not self.has_pose_error:
            return pose
        rv = np.asarray(self.mount_rotvec, dtype=float) + rng.normal(0.0, self.jitter_rad, 3)
        off = np.asarray(self.mount_offset_m, dtype=float) + rng.normal(0.0, self.jitter_m, 3)
        E = _rotation(rv)
        R = E @ pose.rotation
        t = E @ (pose.translation - off)
        return CameraPose(R, t)

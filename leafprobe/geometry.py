"""Frames, poses, pan/tilt maths and the camera model: the conventions, written once.

World frame
    The CNC machine frame, in metres: x and y on the bed, z up. By the convention of ROMI and
    Plant3DImager, z = 0 is the top of the CNC travel (the upper camera ring) and the plant stands
    below it, at negative z. The gimbal centre G is the CNC position plus a fixed mount offset
    (:class:`HeadKinematics`).

Pan and tilt (radians)
    Pan ``phi`` is a rotation about world +z, measured from world +x towards +y (counter-clockwise
    seen from above). Tilt ``theta`` is a rotation about the gimbal's horizontal axis; ``theta > 0``
    looks up, ``theta < 0`` looks down. The boresight (the camera's optical axis) is

        u(phi, theta) = (cos theta cos phi, cos theta sin phi, sin theta).

    The camera sits ``optic_offset_m`` (25 mm) in front of G along u; the fluorescence sensor sits
    the same distance behind G, facing -u (back to back). Tilting by +pi therefore puts the sensor
    aperture where the lens was, looking where the camera looked.

Camera frame
    OpenCV/COLMAP: x right, y down, z forward. A pose is stored world-to-camera: ``x_cam = R x_world
    + t``; the camera centre is ``-R.T t``. Intrinsics follow COLMAP's ``OPENCV`` model
    (fx, fy, cx, cy, k1, k2, p1, p2) in pixels.

Angles reported by a device (the gimbal firmware's degrees, ROMI's ``approximate_pose``) are mapped
to these world angles by :class:`HeadKinematics` (zero offsets and sign), and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CameraIntrinsics",
    "CameraPose",
    "HeadKinematics",
    "boresight",
    "aim_angles",
    "wrap_angle",
    "shortest_delta",
    "rotation_from_boresight",
    "Workspace",
]


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles (radians) to [-pi, pi).

    Parameters
    ----------
    angle : float or array_like
        Angle(s), radians.
    """
    a = (np.asarray(angle, dtype=float) + np.pi) % (2 * np.pi) - np.pi
    return float(a) if a.ndim == 0 else a


def shortest_delta(current: float, target: float) -> float:
    """Signed rotation (radians, in [-pi, pi)) that takes ``current`` to ``target`` the short way.

    Parameters
    ----------
    current : float
        Current angle, radians.
    target : float
        Wanted angle, radians.
    """
    return float(wrap_angle(target - current))


def boresight(pan: ArrayLike, tilt: ArrayLike) -> NDArray[np.float64]:
    """Unit boresight vector(s) for world pan and tilt (radians).

    Parameters
    ----------
    pan, tilt : float or (N,) array_like
        World pan and tilt in radians (module conventions).

    Returns
    -------
    u : (3,) or (N, 3) ndarray
        Unit vector(s) in the world frame.
    """
    pan = np.asarray(pan, dtype=float)
    tilt = np.asarray(tilt, dtype=float)
    ct = np.cos(tilt)
    return np.stack([ct * np.cos(pan), ct * np.sin(pan), np.sin(tilt)], axis=-1)


def aim_angles(origin: ArrayLike, target: ArrayLike) -> tuple[float, float]:
    """World pan and tilt (radians) that point the boresight from ``origin`` at ``target``.

    Offsets along the boresight (the camera and sensor 25 mm in front of or behind the gimbal
    centre) do not change these angles, so ``origin`` is the gimbal centre.

    At a target straight above or below (gimbal lock) the pan is returned as 0.

    Parameters
    ----------
    origin : array_like
        (3,) where the boresight starts, world frame, metres.
    target : array_like
        (3,) the point to look at, world frame, metres.
    """
    d = np.asarray(target, dtype=float) - np.asarray(origin, dtype=float)
    horizontal = float(np.hypot(d[0], d[1]))
    pan = float(np.arctan2(d[1], d[0])) if horizontal > 1e-12 else 0.0
    tilt = float(np.arctan2(d[2], horizontal))
    return pan, tilt


def rotation_from_boresight(pan: float, tilt: float, roll: float = 0.0) -> NDArray[np.float64]:
    """World-to-camera rotation (OpenCV) of a camera looking along ``boresight(pan, tilt)``.

    The camera's x axis (image right) stays horizontal, ``(sin pan, -cos pan, 0)``, unless
    ``roll`` (radians, about the optical axis, positive turns image right towards image down) is
    given; y (image down) completes the right-handed frame.

    Parameters
    ----------
    pan : float
        World pan, radians.
    tilt : float
        World tilt, radians.
    roll : float
        Roll about the boresight, radians.
    """
    u = boresight(pan, tilt)
    right = np.array([np.sin(pan), -np.cos(pan), 0.0])
    down = np.cross(u, right)
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        right, down = c * right + s * down, -s * right + c * down
    return np.stack([right, down, u])


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with OpenCV radial-tangential distortion (COLMAP model ``OPENCV``).

    Attributes are in pixels; distortion coefficients are unitless.

    Parameters
    ----------
    width : int
        Image width, pixels.
    height : int
        Image height, pixels.
    fx : float
        Focal length along x, pixels.
    fy : float
        Focal length along y, pixels.
    cx : float
        Principal point x, pixels.
    cy : float
        Principal point y, pixels.
    k1 : float
        First radial distortion coefficient.
    k2 : float
        Second radial distortion coefficient.
    p1 : float
        First tangential distortion coefficient.
    p2 : float
        Second tangential distortion coefficient.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3 x 3 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any((self.k1, self.k2, self.p1, self.p2))

    def to_colmap(self) -> dict:
        """ROMI/COLMAP camera-model dict: ``{"model", "width", "height", "params"}``."""
        return {
            "model": "OPENCV",
            "width": self.width,
            "height": self.height,
            "params": [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2],
        }

    @classmethod
    def from_colmap(cls, model: dict) -> "CameraIntrinsics":
        """Build from a COLMAP camera-model dict (``OPENCV``, ``PINHOLE``, ``SIMPLE_RADIAL``, ...)."""
        name = str(model["model"]).upper()
        p = [float(v) for v in model["params"]]
        w, h = int(model["width"]), int(model["height"])
        if name == "OPENCV":
            return cls(w, h, *p[:8])
        if name == "PINHOLE":
            return cls(w, h, p[0], p[1], p[2], p[3])
        if name == "SIMPLE_PINHOLE":
            return cls(w, h, p[0], p[0], p[1], p[2])
        if name == "SIMPLE_RADIAL":
            return cls(w, h, p[0], p[0], p[1], p[2], k1=p[3])
        if name == "RADIAL":
            return cls(w, h, p[0], p[0], p[1], p[2], k1=p[3], k2=p[4])
        raise ValueError(f"camera model {name!r} is not supported; use OPENCV, PINHOLE, "
                         "SIMPLE_PINHOLE, SIMPLE_RADIAL or RADIAL")

    def distort(self, xn: NDArray[np.float64], yn: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """Apply the distortion to normalised image coordinates."""
        if not self.has_distortion:
            return xn, yn
        r2 = xn * xn + yn * yn
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        xd = xn * radial + 2 * self.p1 * xn * yn + self.p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + self.p1 * (r2 + 2 * yn * yn) + 2 * self.p2 * xn * yn
        return xd, yd

    def scaled(self, factor: float) -> "CameraIntrinsics":
        """The same camera for an image resized by ``factor`` (distortion unchanged)."""
        return CameraIntrinsics(
            int(round(self.width * factor)), int(round(self.height * factor)),
            self.fx * factor, self.fy * factor,
            (self.cx + 0.5) * factor - 0.5, (self.cy + 0.5) * factor - 0.5,
            self.k1, self.k2, self.p1, self.p2,
        )


@dataclass(frozen=True)
class CameraPose:
    """A camera's extrinsics, world-to-camera (OpenCV/COLMAP), metres.

    Parameters
    ----------
    rotation : (3, 3) ndarray
        World-to-camera rotation R.
    translation : (3,) ndarray
        World-to-camera translation t in metres (``x_cam = R x_world + t``).
    """

    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]

    @property
    def centre(self) -> NDArray[np.float64]:
        """Camera centre in the world frame, metres."""
        return -self.rotation.T @ self.translation

    @property
    def forward(self) -> NDArray[np.float64]:
        """Optical axis (camera +z) in the world frame."""
        return self.rotation[2].copy()

    @classmethod
    def look_from(cls, centre: ArrayLike, rotation: ArrayLike) -> "CameraPose":
        """Pose from a camera centre (world, metres) and a world-to-camera rotation."""
        R = np.asarray(rotation, dtype=float)
        C = np.asarray(centre, dtype=float)
        return cls(R, -R @ C)

    def to_camera(self, points: ArrayLike) -> NDArray[np.float64]:
        """(N, 3) world points (metres) to camera coordinates (metres)."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def project(self, points: ArrayLike, intrinsics: CameraIntrinsics) -> tuple[NDArray, NDArray]:
        """Project world points to pixels.

        Parameters
        ----------
        points : (N, 3) array_like
            World points in metres.
        intrinsics : CameraIntrinsics

        Returns
        -------
        uv : (N, 2) float64 ndarray
            Pixel coordinates (x right, y down; pixel centres at integers).
        depth : (N,) float64 ndarray
            Depth along the optical axis in metres; points with ``depth <= 0`` are behind the
            camera and their ``uv`` is meaningless.
        """
        pc = self.to_camera(np.atleast_2d(points))
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = pc[:, 0] / z
            yn = pc[:, 1] / z
        xd, yd = intrinsics.distort(xn, yn)
        uv = np.stack([intrinsics.fx * xd + intrinsics.cx, intrinsics.fy * yd + intrinsics.cy], axis=1)
        return uv, z

    def to_romi(self) -> dict:
        """ROMI ``colmap_camera``-style extrinsics: ``rotmat`` (3x3 list), ``tvec`` (mm)."""
        return {"rotmat": self.rotation.tolist(), "tvec": (self.translation * 1000.0).tolist()}

    @classmethod
    def from_romi(cls, rotmat: ArrayLike, tvec_mm: ArrayLike) -> "CameraPose":
        """Inverse of :meth:`to_romi` (``tvec`` in mm)."""
        return cls(np.asarray(rotmat, dtype=float), np.asarray(tvec_mm, dtype=float) / 1000.0)


@dataclass(frozen=True)
class HeadKinematics:
    """Kinematic model of the pan/tilt head: from CNC position and reported angles to world poses.

    Parameters
    ----------
    mount_offset_m : (3,) tuple of float
        Gimbal centre minus CNC position, world frame, metres.
    optic_offset_m : float
        Distance from the gimbal centre to the camera's optical centre along the boresight
        (and to the sensor aperture along -boresight), metres.
    pan_zero_rad : float
        World pan (radians) when the device reports pan 0.
    pan_sign : int
        +1 if the device's pan increases counter-clockwise seen from above (world convention),
        -1 otherwise.
    tilt_zero_rad : float
        World tilt (radians) when the device reports tilt 0 (e.g. a camera mounted looking down at
        a fixed angle: negative).
    camera_roll_rad : float
        Fixed roll of the camera about its optical axis, radians.
    pan_axis_tilt_rad : (2,) tuple of float
        Tilt of the gimbal's pan axis away from world +z, as a rotation of the whole head about
        world x by the first angle, then about world y by the second (radians; a gimbal mounted
        slightly crooked on the CNC). ``camera_pose`` and ``sensor_ray`` apply it;
        ``world_angles``/``device_angles`` are the angles in the head's own frame (equal to the
        world angles when the axis is vertical, the default).
    """

    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    optic_offset_m: float = 0.025
    pan_zero_rad: float = 0.0
    pan_sign: int = 1
    tilt_zero_rad: float = 0.0
    camera_roll_rad: float = 0.0
    pan_axis_tilt_rad: tuple[float, float] = (0.0, 0.0)

    @property
    def axis_rotation(self) -> NDArray[np.float64]:
        """Head-to-world rotation of the tilted pan axis (identity when the axis is vertical)."""
        ax, ay = (float(v) for v in self.pan_axis_tilt_rad)
        cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
        ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        return ry @ rx

    def world_angles(self, pan_device: float, tilt_device: float) -> tuple[float, float]:
        """Device-reported pan/tilt (radians) to world pan/tilt (radians)."""
        return (self.pan_zero_rad + self.pan_sign * pan_device, self.tilt_zero_rad + tilt_device)

    def device_angles(self, pan_world: float, tilt_world: float) -> tuple[float, float]:
        """World pan/tilt (radians) to the angles to command on the device (radians)."""
        return (self.pan_sign * (pan_world - self.pan_zero_rad), tilt_world - self.tilt_zero_rad)

    def gimbal_centre(self, cnc_position: ArrayLike) -> NDArray[np.float64]:
        """World position of the gimbal centre for a CNC position (metres)."""
        return np.asarray(cnc_position, dtype=float) + np.asarray(self.mount_offset_m, dtype=float)

    def cnc_position(self, gimbal_centre: ArrayLike) -> NDArray[np.float64]:
        """CNC position that puts the gimbal centre at ``gimbal_centre`` (metres)."""
        return np.asarray(gimbal_centre, dtype=float) - np.asarray(self.mount_offset_m, dtype=float)

    def camera_pose(self, cnc_position: ArrayLike, pan_device: float, tilt_device: float) -> CameraPose:
        """World-to-camera pose of the camera for a CNC position and device angles (radians)."""
        pan, tilt = self.world_angles(pan_device, tilt_device)
        R = rotation_from_boresight(pan, tilt, self.camera_roll_rad)
        if any(self.pan_axis_tilt_rad):
            R = R @ self.axis_rotation.T
        centre = self.gimbal_centre(cnc_position) + self.optic_offset_m * R[2]
        return CameraPose.look_from(centre, R)

    def sensor_ray(self, cnc_position: ArrayLike, pan_device: float, tilt_device: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Aperture position (metres) and unit viewing direction of the fluorescence sensor."""
        pan, tilt = self.world_angles(pan_device, tilt_device)
        u = boresight(pan, tilt)
        if any(self.pan_axis_tilt_rad):
            u = self.axis_rotation @ u
        return self.gimbal_centre(cnc_position) - self.optic_offset_m * u, -u


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned CNC workspace, metres: ``(min, max)`` per axis.

    Parameters
    ----------
    x_m : (float, float)
        x range (min, max), metres.
    y_m : (float, float)
        y range (min, max), metres.
    z_m : (float, float)
        z range (min, max), metres.
    """

    x_m: tuple[float, float] = (0.0, 0.75)
    y_m: tuple[float, float] = (0.0, 0.75)
    z_m: tuple[float, float] = (-0.315, 0.0)
    bounds: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds", np.array([self.x_m, self.y_m, self.z_m], dtype=float))

    def contains(self, points: ArrayLike, margin_m: float = 0.0) -> NDArray[np.bool_]:
        """Whether each (N, 3) point (metres) lies inside, at least ``margin_m`` from every face."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        lo = self.bounds[:, 0] + margin_m
        hi = self.bounds[:, 1] - margin_m
        return np.all((p >= lo - 1e-12) & (p <= hi + 1e-12), axis=1)


"""Camera poses of a scan from the robot: ``approximate_pose`` through the head kinematics.

``approximate_pose`` is ROMI's per-image ``[x mm, y mm, z mm, pan deg, tilt deg]``: the CNC
position and the angles the gimbal reported (device angles). :class:`leafprobe.geometry.HeadKinematics`
maps them to a world (CNC frame) camera; its parameters (mount offset, pan zero and sign, fixed
tilt of a camera mounted looking down, roll) come from the rig configuration.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import ArrayLike

from leafprobe.errors import InputDataError
from leafprobe.geometry import CameraPose, HeadKinematics

logger = logging.getLogger(__name__)

__all__ = ["robot_cameras"]


def robot_cameras(approximate_poses: ArrayLike, kinematics: HeadKinematics) -> list[CameraPose]:
    """World-to-camera poses from the robot's reported positions and angles.

    Parameters
    ----------
    approximate_poses : (N, 5) array_like
        Per view ``[x, y, z, pan, tilt]``: CNC position in mm, device pan and tilt in degrees
        (ROMI's ``approximate_pose``). Pan may be accumulated beyond 360 degrees.
    kinematics : HeadKinematics
        The head model (see :mod:`leafprobe.geometry` for the angle conventions).

    Returns
    -------
    poses : list of CameraPose
        World-to-camera (OpenCV/COLMAP) poses, metres, CNC frame.

    Raises
    ------
    InputDataError
        The array is not (N, 5) or holds non-finite values.
    """
    p = np.asarray(approximate_poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 5:
        raise InputDataError(f"approximate poses must be an (N, 5) array [x mm, y mm, z mm, pan deg, tilt deg], got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise InputDataError(f"approximate pose of view {bad} is not finite: {p[bad].tolist()}")
    return [
        kinematics.camera_pose(row[:3] / 1000.0, math.radians(row[3]), math.radians(row[4]))
        for row in p
    ]

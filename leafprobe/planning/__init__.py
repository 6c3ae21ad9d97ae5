"""Motion planning: leaf poses, collision-free paths, leaf order (``leafprobe plan``).

Positions in a plan are **gimbal-centre** positions in the world (CNC) frame, metres; the CNC
position is ``HeadKinematics.cnc_position(p)``. Angles are **world** pan and tilt, radians
(conventions of :mod:`leafprobe.geometry`); the device angles are
``HeadKinematics.device_angles(pan, tilt)``.

Reference point of the 9 cm photo distance: by default (``photo_reference = "lens"``) the
**camera lens** is 9 cm from the leaf centroid, so the gimbal centre is 11.5 cm out;
``photo_reference = "gimbal"`` measures it to the gimbal centre as the published code does.
The sensor pose puts the gimbal centre ``sensor_gap_m + 25 mm`` (28.5 mm) out along a sensor axis
within ``sensor_tolerance_deg`` (12.9°) of the normal with the tilt flipped by +pi, so the
aperture is 3.5 mm from the leaf surface; every measurement location of ``leaves.json`` gets its
own such pose. Collisions are checked with the head's bodies (:class:`HeadModel`, ``[plan.head]``:
camera and sensor body, tilt fork, mount rod), see :mod:`leafprobe.planning._core`.

Decisions on the open points of ``robotics.md`` §12:

- 9 cm reference point: the lens by default (``photo_reference``), see above.
- Approach points inside the keep-out: every leaf gets an entry point on the avoidance circle
  (r_avoid, outside the keep-out inflated by the head radius) at some azimuth and height; the
  ``approach`` legs from there to the photo pose and on to the sensor pose run inside the
  cylinder and are checked against the occupancy instead (the oriented head model).
- Avoidance circle vs workspace: arc waypoints outside the workspace reject that variant and the
  other arc (or more arc points) is tried; entry points outside the workspace are skipped; a
  leaf left without any is reported ``no_approach``. ``avoid_radius_m`` must exceed
  ``keepout_radius_m + head_radius_m`` (validated in the configuration).
- Spline overshoot: every sampled waypoint and the straight move between consecutive waypoints
  is re-checked (workspace, exact keep-out test, occupancy); on a violation PCHIP, then the
  polyline, then other arcs are tried.
- Sensor flip: tilt + pi (``sensor.tilt = photo.tilt + pi``, unwrapped).
- Z travel: the workspace comes from the rig configuration; with a short z range the photo pose
  may leave it, and the cone of alternative directions is tried before the leaf is reported
  ``outside_workspace``.
- Reachability beyond the paper: sensor axes over the tolerance cone, photo directions over a
  60° cone, entry points over 10 azimuths and 7 heights, and, when the head does not fit over the
  target, targets over the leaf's exposed part (inside its outline); what stays unreachable is
  reported with the closest clearance found.

==========================  ===============================================================
name                        what
==========================  ===============================================================
:func:`plan`                stage runner: scan -> fileset ``plan`` (``plan.json``, ``plan.png``)
:func:`plan_leaves`         core: leaf centroids/normals (+ occupancy) -> plan dict
:class:`PlannerSettings`    plain-number settings of the core (from ``PlanParams``)
:class:`LeafGeometry`       measurement locations and outline of a leaf (from ``leaves.json``)
:class:`HeadModel`          the head's bodies; :class:`ColumnMap` the mount rod's test
:class:`Occupancy`          clearance queries against the reconstructed plant
:class:`KeepOut`            the keep-out cylinder; :func:`crosses_exact`, :func:`crosses_sampled`
:func:`photo_pose`          photo pose for a leaf; :func:`sensor_pose` the sensor pose
:func:`route`               one validated global move (avoidance arc / raised midpoint, spline)
:func:`scan_router`         ``route`` bound to a scan's keep-out, occupancy and head clearance
:func:`scan_replanner`      ``replan(target, shifts_m)``: a moved leaf's sensor approach, again
:func:`solve_order`         leaf order (Held-Karp, 2-opt + Or-opt)
:func:`plan_paper`          the published planner (baseline); :func:`count_collisions`
==========================  ===============================================================
"""

from leafprobe.planning._core import LeafGeometry, PlannerSettings, plan_leaves
from leafprobe.planning._head import ColumnMap, HeadModel
from leafprobe.planning._keepout import KeepOut, crosses_exact, crosses_sampled
from leafprobe.planning._occupancy import Occupancy, densify
from leafprobe.planning._order import solve_order
from leafprobe.planning._paper import count_collisions, plan_paper
from leafprobe.planning._paths import route
from leafprobe.planning._plan import _center as keepout_center
from leafprobe.planning._plan import plan, read_leaves, read_occupancy, scan_replanner, scan_router
from leafprobe.planning._poses import photo_pose, sensor_pose

__all__ = [
    "plan",
    "scan_router",
    "scan_replanner",
    "plan_leaves",
    "PlannerSettings",
    "LeafGeometry",
    "HeadModel",
    "ColumnMap",
    "Occupancy",
    "densify",
    "read_leaves",
    "read_occupancy",
    "keepout_center",
    "KeepOut",
    "crosses_exact",
    "crosses_sampled",
    "photo_pose",
    "sensor_pose",
    "route",
    "solve_order",
    "plan_paper",
    "count_collisions",
]

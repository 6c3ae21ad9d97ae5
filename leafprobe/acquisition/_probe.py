"""The probe stage: execute a plan on the rig, leaf by leaf, journaled and resumable.

For each planned leaf, in the plan's order:

1. travel the incoming ``global`` segment to the photo pose (one ``travel()`` per segment; if the
   robot is not where that segment starts, e.g. after a resume, a route is asked of the planner);
2. aim the camera (photo pan/tilt), settle, take the leaf photo and store it;
3. flip the head to the sensor angles (tilt + 180°), travel the ``approach`` segment to the
   sensor pose;
4. run the fluorescence protocol at ``locations`` points on the leaf (the centre and points on a
   small circle in the leaf plane), storing each raw trace before the robot moves on;
5. travel the ``retreat`` segment back to the photo pose and unflip.

Every photo and trace is written atomically into fileset ``measurements`` before the journal
records it (:mod:`leafprobe.acquisition._journal`); an interrupted or failed run keeps every
completed measurement, records the interruption and can be resumed: done leaves are skipped, a
partial leaf is redone from its start (its files are overwritten, never duplicated), and the
machine is re-homed first because a restart never trusts the position.

Files of fileset ``measurements``:

=========================  ======================================================================
file                       content
=========================  ======================================================================
``leaf<ID>_photo.jpg``     the leaf photo; metadata ``leaf_id``, ``cnc_m``, ``pan_rad``, ``tilt_rad``
``leaf<ID>_loc<K>.json``   one raw trace (:class:`leafprobe.fluorescence.Trace` JSON); metadata
                           ``leaf_id``, ``location``, ``offset_m``, ``protocol``, ``gap_mm``
``journal.jsonl``          the journal
=========================  ======================================================================
"""

from __future__ import annotations

import logging
import time
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.acquisition._journal import Journal
from leafprobe.clock import Clock, RealClock
from leafprobe.errors import InputDataError
from leafprobe.geometry import HeadKinematics, boresight
from leafprobe.io import read_json
from leafprobe.store import MEASUREMENTS, PLAN, Scan

logger = logging.getLogger(__name__)

__all__ = ["probe", "location_offsets", "ProbeResult"]

#: Distance (metres) under which the robot counts as being at a segment's start.
AT_START_TOL_M = 1e-3

Route = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True)
class ProbeResult:
    """What one probe run did."""

    session: str
    measured: list[int]
    skipped_done: list[int]
    unreachable: list[int]
    traces: int
    photos: int
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "measured": self.measured,
            "skipped_done": self.skipped_done,
            "unreachable": self.unreachable,
            "traces": self.traces,
            "photos": self.photos,
            "seconds": round(self.seconds, 3),
        }


def location_offsets(direction: ArrayLike, count: int, radius_m: float) -> NDArray[np.float64]:
    """Offsets (metres) of the measurement locations in the plane perpendicular to ``direction``.

    Location 0 is the centre; the others are spread evenly on a circle of ``radius_m``.

    Parameters
    ----------
    direction : (3,) array_like
        The sensor's viewing direction (world frame); need not be unit.
    count : int
        Number of locations (>= 1).
    radius_m : float
        Radius of the circle, metres.

    Returns
    -------
    (count, 3) float64 ndarray
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    out = np.zeros((count, 3))
    for k in range(1, count):
        a = 2 * np.pi * (k - 1) / (count - 1)
        out[k] = radius_m * (np.cos(a) * e1 + np.sin(a) * e2)
    return out


def _segments_by_leaf(plan: dict) -> dict[tuple[str, int], dict]:
    out: dict[tuple[str, int], dict] = {}
    for seg in plan.get("segments", []):
        kind = seg.get("kind")
        leaf = seg.get("to_leaf") if kind in ("global", "approach") else seg.get("from_leaf")
        if leaf is not None:
            out[(kind, int(leaf))] = seg
    return out


def probe(
    scan: Scan,
    rig: Any,
    *,
    kinematics: HeadKinematics,
    protocol: Any,
    locations: int = 5,
    location_radius_m: float = 0.004,
    settle_s: float = 0.5,
    speed_m_s: float | None = None,
    route: Route | None = None,
    leaves: Sequence[int] | None = None,
    clock: Clock | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ProbeResult:
    """Execute the scan's plan on ``rig``; see the module docstring.

    Parameters
    ----------
    scan : Scan
        Must hold fileset ``plan`` (``leafprobe plan``); measurements go to ``measurements``.
    rig : Rig
        Connected devices: ``cnc``, ``gimbal``, ``camera``, ``ambit`` (the device Protocols).
    kinematics : HeadKinematics
        Maps the plan's world angles and gimbal-centre positions to device angles and CNC
        positions.
    protocol : FluorescenceProtocol
        The light protocol run at every location.
    locations : int
        Measurement points per leaf (centre plus a circle).
    location_radius_m : float
        Radius of the circle of locations, metres.
    settle_s : float
        Pause before the photo and before each trace, seconds.
    route : callable, optional
        ``route(start_m, goal_m) -> (N, 3)`` waypoints of gimbal-centre positions, used when the
        robot is not at the start of the planned incoming segment (after a resume or a skipped
        leaf). Without it, such a leaf raises ``InputDataError``.
    leaves : sequence of int, optional
        Only visit these leaf ids (default: every planned leaf).
    clock : Clock, optional
        For the settle pauses (default: wall time).
    progress : callable, optional
        ``progress(done, total)`` after each leaf.

    Returns
    -------
    ProbeResult

    Raises
    ------
    FilesetMissingError
        No plan yet.
    DeviceError
        A device failed; the interruption is journaled and every completed measurement is kept.
    """
    clock = clock or RealClock()
    t0 = time.perf_counter()
    plan = read_json(scan.get_fileset(PLAN).get_file("plan"))
    targets = list(plan.get("targets", []))
    if leaves is not None:
        wanted = set(int(i) for i in leaves)
        unknown = wanted - {int(t["leaf_id"]) for t in targets}
        if unknown:
            raise InputDataError(f"leaves {sorted(unknown)} are not in the plan of scan '{scan.id}'; "
                                 "`leafprobe plan` lists the planned leaves")
        targets = [t for t in targets if int(t["leaf_id"]) in wanted]
    segments = _segments_by_leaf(plan)
    session = f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
    journal = Journal.open(scan, session)
    done_before = journal.done_leaves()
    journal.record("session-start", planned=[int(t["leaf_id"]) for t in targets],
                   resumed=bool(done_before), protocol=getattr(protocol, "name", str(protocol)))
    measured: list[int] = []
    skipped: list[int] = []
    traces = photos = 0
    total = len(targets)
    try:
        rig.cnc.home()
        rig.gimbal.home()
        for n, target in enumerate(targets, 1):
            leaf_id = int(target["leaf_id"])
            if leaf_id in done_before:
                skipped.append(leaf_id)
                if progress:
                    progress(n, total)
                continue
            attempt = journal.attempts(leaf_id) + 1
            journal.record("start", leaf_id=leaf_id, attempt=attempt)
            photo_g = np.asarray(target["photo"]["position"], dtype=float)
            incoming = segments.get(("global", leaf_id))
            here = kinematics.gimbal_centre(rig.cnc.get_position())
            if incoming is not None and np.linalg.norm(np.asarray(incoming["waypoints"][0]) - here) <= AT_START_TOL_M:
                path = np.asarray(incoming["waypoints"], dtype=float)
            elif route is not None:
                path = np.asarray(route(here, photo_g), dtype=float)
            else:
                raise InputDataError(
                    f"the robot is not at the start of the planned path to leaf {leaf_id} and no "
                    "route planner was given; re-run `leafprobe plan` or resume through `leafprobe probe`"
                )
            _travel(rig, kinematics, path, speed_m_s)
            # photo
            _aim(rig, kinematics, target["photo"])
            clock.sleep(settle_s)
            jpeg = rig.camera.grab_jpeg()
            scan.append_file(MEASUREMENTS, f"leaf{leaf_id}_photo", jpeg, "jpg", {
                "leaf_id": leaf_id, "cnc_m": rig.cnc.get_position().tolist(),
                "pan_rad": target["photo"]["pan"], "tilt_rad": target["photo"]["tilt"],
                "session": session, "attempt": attempt,
            })
            photos += 1
            journal.record("photo", leaf_id=leaf_id, attempt=attempt, file=f"leaf{leaf_id}_photo")
            # flip and approach
            _aim(rig, kinematics, target["sensor"])
            approach = segments.get(("approach", leaf_id))
            sensor_g = np.asarray(target["sensor"]["position"], dtype=float)
            _travel(rig, kinematics, np.asarray(approach["waypoints"]) if approach else sensor_g[None], speed_m_s)
            direction = boresight(target["sensor"]["pan"], target["sensor"]["tilt"]) * -1.0
            for k, offset in enumerate(location_offsets(direction, locations, location_radius_m)):
                rig.cnc.move_to(kinematics.cnc_position(sensor_g + offset), speed=speed_m_s)
                clock.sleep(settle_s)
                trace = rig.ambit.run(protocol)
                file_id = f"leaf{leaf_id}_loc{k}"
                scan.append_file(MEASUREMENTS, file_id, trace.to_json().encode("utf-8"), "json", {
                    "leaf_id": leaf_id, "location": k, "offset_m": offset.tolist(),
                    "protocol": getattr(protocol, "name", str(protocol)),
                    "gap_mm": target.get("sensor_gap_mm"), "session": session, "attempt": attempt,
                })
                traces += 1
                journal.record("trace", leaf_id=leaf_id, attempt=attempt, location=k, file=file_id)
            rig.cnc.move_to(kinematics.cnc_position(sensor_g), speed=speed_m_s)
            retreat = segments.get(("retreat", leaf_id))
            _travel(rig, kinematics, np.asarray(retreat["waypoints"]) if retreat else photo_g[None], speed_m_s)
            _aim(rig, kinematics, target["photo"])
            journal.record("done", leaf_id=leaf_id, attempt=attempt)
            measured.append(leaf_id)
            if progress:
                progress(n, total)
    except BaseException as err:
        journal.record("interrupted", error=f"{type(err).__name__}: {err}")
        raise
    journal.record("session-end", measured=measured)
    return ProbeResult(
        session=session,
        measured=measured,
        skipped_done=skipped,
        unreachable=[int(u["leaf_id"]) for u in plan.get("unreachable", []) if "leaf_id" in u],
        traces=traces,
        photos=photos,
        seconds=time.perf_counter() - t0,
    )


def _travel(rig: Any, kinematics: HeadKinematics, gimbal_path: NDArray[np.float64], speed: float | None) -> None:
    cnc_path = np.array([kinematics.cnc_position(p) for p in np.atleast_2d(gimbal_path)])
    rig.cnc.travel(cnc_path, speed=speed)


def _aim(rig: Any, kinematics: HeadKinematics, pose: dict) -> None:
    pan_d, tilt_d = kinematics.device_angles(float(pose["pan"]), float(pose["tilt"]))
    rig.gimbal.move_to(pan_d, tilt_d)

"""Method names served by leafprobe's nodes (ROMI's names, plus a few marked extensions).

Units on the wire follow ROMI: metres for CNC positions, a *relative* speed (fraction of the
node's maximum speed) for CNC motions, degrees for the gimbal (device angles).
"""

from __future__ import annotations

# CNC node (topic "cnc"), ROMI MethodsCNC names
CNC_HOMING = "cnc-homing"
CNC_MOVETO = "cnc-moveto"  #: {x, y, z, speed}: missing axes unchanged, speed relative (default 0.2)
CNC_TRAVEL = "cnc-travel"  #: {path: [[x, y, z], ...], speed} (default speed 0.1)
CNC_GET_POSITION = "cnc-get-position"  #: -> {x, y, z}
CNC_GET_RANGE = "cnc-get-range"  #: -> [[xmin, xmax], [ymin, ymax], [zmin, zmax]]
CNC_SYNCHRONIZE = "cnc-synchronize"  #: {timeout}: returns once every queued motion has finished
CNC_IS_IDLE = "cnc-is-idle"  #: -> {value}
# leafprobe extensions
CNC_IS_HOMED = "cnc-is-homed"  #: -> {value}
CNC_GET_INFO = "cnc-get-info"  #: -> {range, max-speed (m/s), homed, device}
CNC_ESTOP = "cnc-estop"  #: feed hold, then reset; the position is lost (re-home)

# Gimbal node (topic "gimbal"): gimbal, camera and fluorometer of the Pi Zero
GIMBAL_HOMING = "gimbal-homing"
GIMBAL_MOVETO = "gimbal-moveto"  #: {pan, tilt} absolute device angles, degrees; a missing one unchanged
GIMBAL_GET_POSITION = "gimbal-get-position"  #: -> {pan, tilt} degrees
CAMERA_GRAB_JPEG = "camera:grab-jpeg-binary"  #: binary call {quality} -> JPEG bytes
CAMERA_GET_INFO = "camera:get-camera-info"  #: -> {intrinsics (COLMAP dict), width, height}
CAMERA_GET_FRAME_METADATA = "camera:get-frame-metadata"  #: (extension) -> {last, locked} (dicts or null)
FLUO_GET_STATUS = "fluo:get-device-status"  #: -> {connected, status}
FLUO_IDENTIFY = "fluo:identify"  #: (extension) -> {id}
FLUO_SELF_TEST = "fluo:self-test"  #: (extension) -> {supported, result: AmbitSelfTest.to_dict()}
FLUO_DARK_BASELINE = "fluo:dark-baseline"  #: (extension) -> {supported, offsets: {channel: counts}}
FLUO_RUN_PROTOCOL = "fluo:run-protocol"  #: (extension) {protocol: FluorescenceProtocol.to_dict()} -> trace dict

#: Default relative speeds of ROMI's CNC methods.
DEFAULT_MOVETO_SPEED = 0.2
DEFAULT_TRAVEL_SPEED = 0.1


def motion_timeout_s(length_m: float, speed_m_s: float, *, factor: float = 2.0, slack_s: float = 10.0) -> float:
    """Timeout of a motion: estimated time (length / speed) times ``factor`` plus ``slack_s``."""
    return factor * max(0.0, length_m) / max(speed_m_s, 1e-6) + slack_s

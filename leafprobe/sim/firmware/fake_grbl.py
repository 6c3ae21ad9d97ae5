"""A byte-level grbl v1.1h simulator (the subset leafprobe's driver uses, and its failure modes).

Implemented, as in gnea/grbl v1.1 (``doc/markdown/interface.md``, ``commands.md``):

- serial receive buffer of 128 bytes (bytes arriving when it is full are lost, as on the AVR) and
  a 15-block planner; real-time bytes ``?`` (status), ``!`` (feed hold), ``~`` (resume), ``0x18``
  (soft reset), ``0x85`` (jog cancel) handled on arrival, never buffered;
- one response per line: ``ok`` or ``error:N``; push messages ``<...>``, ``ALARM:N``,
  ``[MSG:...]``, ``[GC:...]``, ``[VER:...]``/``[OPT:...]``, ``$N=val`` and the banner
  ``Grbl 1.1h ['$' for help]``;
- G-code G0, G1, G4 (``P`` seconds), G21, G53, G90, G91, G94 and ``F``; ``$$``, ``$N=val``, ``$G``,
  ``$I``, ``$#``, ``$H``, ``$X``, ``$J=...``;
- homing (``$22``): boots in ``Alarm`` and locks G-code (``error:9``) until ``$H`` or ``$X``; after
  homing towards + (``$23=0``) each axis sits at ``-$27`` (pull-off) in machine coordinates;
- soft limits (``$20``, ``$130``-``$132``): a G-code target outside ``[-max_travel, 0]`` raises the
  critical ``ALARM:2`` (``[MSG:Reset to continue]``, only a reset unlocks), a jog gets ``error:15``;
- motion timing: each block is a trapezoid (entry and exit at rest) limited per axis by
  ``$110``-``$112`` (mm/min) and ``$120``-``$122`` (mm/s²), positions quantised to steps
  (``$100``-``$102``), all on the injected clock; a soft reset while moving raises ``ALARM:3``.

The simulator keeps the *true* position (:attr:`FakeGrbl.true_position_mm`) apart from what grbl
believes (``MPos``): after a reboot grbl reports 0 wherever the machine is, until it is homed.
Faults (:class:`~leafprobe.sim.firmware.FaultConfig`): ``alarm`` is a spurious hard-limit trigger
(``ALARM:1``), ``reset`` a reboot (power glitch), ``disconnect`` drops the connection (the next
connection reboots the controller).
"""

from __future__ import annotations

import math
import re
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from leafprobe.clock import Clock
from leafprobe.sim.firmware._base import FirmwareSim
from leafprobe.sim.firmware._faults import FaultConfig

__all__ = ["FakeGrbl", "GRBL_BANNER", "DEFAULT_GRBL_SETTINGS"]

#: The welcome message grbl prints after every reset.
GRBL_BANNER = "Grbl 1.1h ['$' for help]"

#: Settings of an X-Carve-like machine (750 x 750 x 315 mm travel, homing and soft limits on).
DEFAULT_GRBL_SETTINGS: dict[int, float] = {
    0: 10, 1: 255, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.020, 12: 0.002, 13: 0,
    20: 1, 21: 0, 22: 1, 23: 0, 24: 25.0, 25: 750.0, 26: 250, 27: 1.0, 30: 1000, 31: 0, 32: 0,
    100: 40.0, 101: 40.0, 102: 188.976, 110: 8000.0, 111: 8000.0, 112: 500.0,
    120: 500.0, 121: 500.0, 122: 50.0, 130: 750.0, 131: 750.0, 132: 315.0,
}  # fmt: skip
_INT_SETTINGS = {0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32}

_RT_STATUS, _RT_HOLD, _RT_RESUME, _RT_RESET, _RT_JOG_CANCEL = 0x3F, 0x21, 0x7E, 0x18, 0x85
_PLANNER_BLOCKS = 15
_RX_BUFFER = 128
_LINE_MAX = 80
_WORD = re.compile(r"([A-Z])([+-]?(?:\d+\.?\d*|\.\d+))?")


class _Error(Exception):
    def __init__(self, code: int) -> None:
        self.code = code


class _Critical(Exception):
    def __init__(self, alarm: int) -> None:
        self.alarm = alarm


@dataclass
class _Segment:
    """One planned straight move: a trapezoid from entry speed ``v0`` to rest."""

    start: np.ndarray  # machine mm (true)
    end: np.ndarray
    vmax: float  # mm/s
    accel: float  # mm/s^2
    v0: float = 0.0
    jog: bool = False
    t0: float | None = None  # start time on the clock; None = not started (held)

    def __post_init__(self) -> None:
        d = self.end - self.start
        self.length = float(np.linalg.norm(d))
        self.u = d / self.length if self.length > 0 else np.zeros(3)
        L, a, v0 = self.length, self.accel, min(self.v0, self.vmax)
        vp = self.vmax
        if (vp**2 - v0**2) / (2 * a) + vp**2 / (2 * a) > L:
            vp = math.sqrt(max((2 * a * L + v0**2) / 2, 0.0))
        if vp < v0:  # cannot stop from v0 within L: decelerate harder
            vp, self.dec = v0, (v0**2 / (2 * L) if L > 0 else a)
        else:
            self.dec = a
        self.vp, self.v0 = vp, v0
        self.ta = (vp - v0) / a
        self.da = (vp**2 - v0**2) / (2 * a)
        self.dd = vp**2 / (2 * self.dec) if vp > 0 else 0.0
        self.tc = max(L - self.da - self.dd, 0.0) / vp if vp > 0 else 0.0
        self.td = vp / self.dec if vp > 0 else 0.0
        self.duration = self.ta + self.tc + self.td

    def at(self, tau: float) -> tuple[float, float]:
        """Distance travelled and speed ``tau`` seconds after the start."""
        if tau <= 0:
            return 0.0, self.v0
        if tau < self.ta:
            return self.v0 * tau + 0.5 * self.accel * tau**2, self.v0 + self.accel * tau
        tau -= self.ta
        if tau < self.tc:
            return self.da + self.vp * tau, self.vp
        tau -= self.tc
        if tau < self.td:
            return self.da + self.vp * self.tc + self.vp * tau - 0.5 * self.dec * tau**2, self.vp - self.dec * tau
        return self.length, 0.0


class FakeGrbl(FirmwareSim):
    """A grbl v1.1h controller on a virtual 3-axis machine.

    Parameters
    ----------
    settings : dict of int to float, optional
        Overrides of :data:`DEFAULT_GRBL_SETTINGS` (``$N`` numbers).
    clock : Clock, optional
        Time base of the motion (default: virtual time). Share it with the driver to run faster
        than real time.
    faults : FaultConfig, optional
        Fault injection (default: none).
    start_position_mm : (3,) array_like
        True machine position at power-up, mm (default: the middle of the travel).
    """

    kind = "grbl"

    def __init__(
        self,
        *,
        settings: dict[int, float] | None = None,
        clock: Clock | None = None,
        faults: FaultConfig | None = None,
        start_position_mm=None,
    ) -> None:
        super().__init__(clock=clock, faults=faults, rx_buffer_size=_RX_BUFFER)
        self.settings = dict(DEFAULT_GRBL_SETTINGS)
        self.settings.update(settings or {})
        travel = self._travel()
        start = np.asarray(start_position_mm if start_position_mm is not None else -travel / 2, float)
        self._truth = self._quantise(start)
        self._offset = self._truth.copy()  # truth - belief
        self._queue: deque[_Segment] = deque()
        self._target = np.zeros(3)  # parser position (belief), mm
        self._alarm = False
        self._critical = False
        self._hold = False
        self._homing_until: float | None = None
        self._motion_mode = 0
        self._relative = False
        self._feed = 0.0  # mm/min
        self._reports = 0
        self._critical_cond = threading.Condition(self._state_lock)
        #: Alarms raised so far (codes), for tests.
        self.alarms: list[int] = []
        #: Host-initiated soft resets so far.
        self.resets = 0

    # ------------------------------------------------------------------------------ true state
    @property
    def true_position_mm(self) -> np.ndarray:
        """Where the machine really is now, (3,) machine mm (homed frame: switch at 0)."""
        with self._state_lock:
            return self._position(self.clock.time()).copy()

    @property
    def reported_position_mm(self) -> np.ndarray:
        """What grbl believes (``MPos``), (3,) mm."""
        with self._state_lock:
            return self._position(self.clock.time()) - self._offset

    @property
    def state(self) -> str:
        """The grbl state name as in a status report (``Idle``, ``Run``, ``Alarm``, ...)."""
        with self._state_lock:
            return self._state(self.clock.time())

    def _travel(self) -> np.ndarray:
        return np.array([self.settings[130], self.settings[131], self.settings[132]], float)

    def _steps(self) -> np.ndarray:
        return np.array([self.settings[100], self.settings[101], self.settings[102]], float)

    def _quantise(self, mm: np.ndarray) -> np.ndarray:
        spm = self._steps()
        return np.round(np.asarray(mm, float) * spm) / spm

    # ----------------------------------------------------------------------------- motion model
    def _advance(self, now: float) -> None:
        while self._queue:
            seg = self._queue[0]
            if seg.t0 is None or now < seg.t0 + seg.duration:
                break
            self._queue.popleft()
            self._truth = seg.end.copy()
            if self._queue and self._queue[0].t0 is None and not self._hold:
                self._queue[0].t0 = seg.t0 + seg.duration

    def _position(self, now: float) -> np.ndarray:
        self._advance(now)
        if self._queue and self._queue[0].t0 is not None and now >= self._queue[0].t0:
            seg = self._queue[0]
            s, _ = seg.at(now - seg.t0)
            return seg.start + seg.u * s
        return self._truth

    def _speed(self, now: float) -> float:
        self._advance(now)
        if self._queue and self._queue[0].t0 is not None and now >= self._queue[0].t0:
            return self._queue[0].at(now - self._queue[0].t0)[1]
        return 0.0

    def _moving(self, now: float) -> bool:
        self._advance(now)
        return bool(self._queue) and self._queue[0].t0 is not None

    def _state(self, now: float) -> str:
        if self._homing_until is not None:
            return "Home"
        if self._alarm:
            return "Alarm"
        moving = self._moving(now)
        if self._hold:
            return "Hold:1" if moving else "Hold:0"
        if moving:
            return "Jog" if self._queue[0].jog else "Run"
        return "Idle"

    def _end_time(self) -> float | None:
        t = None
        for seg in self._queue:
            if seg.t0 is None:
                return None
            t = seg.t0 + seg.duration
        return t

    def _retime(self, now: float) -> None:
        t = now
        for seg in self._queue:
            if seg.t0 is None:
                seg.t0 = t
            t = seg.t0 + seg.duration

    def _plan(self, target_belief: np.ndarray, feed_mm_min: float | None, *, jog: bool = False) -> None:
        """Queue a straight move to ``target_belief`` (mm), waiting while the planner is full."""
        generation = self._generation
        while True:
            with self._state_lock:
                now = self.clock.time()
                self._advance(now)
                if len(self._queue) < _PLANNER_BLOCKS:
                    break
                head = self._queue[0]
                wait = (head.t0 + head.duration - now) if head.t0 is not None else None
            if not self._sleep(wait, generation):
                raise _Error(-1)  # flushed by a reset while waiting: no reply
        with self._state_lock:
            start = self._queue[-1].end if self._queue else self._truth
            end = self._quantise(target_belief + self._offset)
            d = end - start
            if not np.any(np.abs(d) > 1e-9):
                return
            u = np.abs(d) / np.linalg.norm(d)
            rates = np.array([self.settings[110], self.settings[111], self.settings[112]]) / 60.0
            accels = np.array([self.settings[120], self.settings[121], self.settings[122]])
            nz = u > 1e-12
            vmax = float(np.min(rates[nz] / u[nz]))
            if feed_mm_min is not None:
                vmax = min(vmax, feed_mm_min / 60.0)
            accel = float(np.min(accels[nz] / u[nz]))
            seg = _Segment(start.copy(), end, vmax, accel, jog=jog)
            if not self._hold:
                last = self._end_time()
                seg.t0 = max(now, last) if last is not None else now
            self._queue.append(seg)

    def _sleep(self, seconds: float | None, generation: int) -> bool:
        """Sleep on the clock (None: a short real pause); False if a reset happened meanwhile."""
        if seconds is None:
            import time as _time

            _time.sleep(0.001)
        else:
            self.clock.sleep(max(seconds, 1e-6))
        return generation == self._generation

    def _drain(self) -> None:
        """Wait until the planner is empty (G4, ``$H``)."""
        generation = self._generation
        while True:
            with self._state_lock:
                now = self.clock.time()
                self._advance(now)
                if not self._queue:
                    return
                end = self._end_time()
            if not self._sleep(None if end is None else end - now, generation):
                raise _Error(-1)

    def _stop_motion(self, now: float) -> None:
        """Kill motion at once (alarm/reset): the machine stays where it is."""
        self._truth = self._quantise(self._position(now))
        self._queue.clear()
        self._hold = False

    # --------------------------------------------------------------------------- boot and alarms
    def on_boot(self, *, power_up: bool) -> None:
        now = self.clock.time()
        if power_up:
            self._stop_motion(now)
            self._offset = self._truth.copy()  # grbl wakes up believing it is at 0
            self._alarm = bool(self.settings[22])
            self._homing_until = None
        self._critical = False
        self._critical_cond.notify_all()
        self._target = self._truth - self._offset
        self._motion_mode, self._relative, self._feed = 0, False, 0.0
        self._reports = 0
        self.emit(GRBL_BANNER)
        if self._alarm:
            self.emit("[MSG:'$H'|'$X' to unlock]")

    def _raise_alarm(self, code: int, *, critical: bool) -> None:
        with self._state_lock:
            self._stop_motion(self.clock.time())
            self._alarm = True
            self._critical = critical
            self._flush_input()
            self.alarms.append(code)
            self.emit(f"ALARM:{code}")
            if critical:
                self.emit("[MSG:Reset to continue]")

    def inject(self, event: str) -> None:
        if event == "alarm":
            self._raise_alarm(1, critical=True)
        else:
            super().inject(event)

    def wait_ready(self, generation: int) -> bool:
        with self._state_lock:
            while self._critical and generation == self._generation and self._running:
                self._critical_cond.wait(0.05)
            return generation == self._generation

    # --------------------------------------------------------------------------- real-time bytes
    def intercept(self, byte: int) -> bool:
        if byte == _RT_STATUS:
            if self.faults.draw(("drop",)) is None:
                self._report_status()
            return True
        if byte == _RT_RESET:
            self._soft_reset()
            return True
        if byte == _RT_HOLD:
            with self._state_lock:
                now = self.clock.time()
                if self._moving(now) and not self._hold:
                    self._feed_hold(now)
            return True
        if byte == _RT_RESUME:
            with self._state_lock:
                if self._hold:
                    self._hold = False
                    now = self.clock.time()
                    last = self._end_time_started(now)
                    self._retime(max(now, last))
            return True
        if byte == _RT_JOG_CANCEL:
            with self._state_lock:
                now = self.clock.time()
                if self._queue and self._queue[0].jog:
                    self._stop_motion(now)
                    self._target = self._truth - self._offset
            return True
        return byte >= 0x80  # other extended real-time commands: ignored

    def _end_time_started(self, now: float) -> float:
        t = now
        for seg in self._queue:
            if seg.t0 is not None:
                t = max(t, seg.t0 + seg.duration)
        return t

    def _feed_hold(self, now: float) -> None:
        seg = self._queue[0]
        s, v = seg.at(now - seg.t0)
        pos = seg.start + seg.u * s
        stop_s = min(v * v / (2 * seg.accel), seg.length - s)
        rest = list(self._queue)[1:]
        self._queue.clear()
        if stop_s > 1e-9 and v > 0:
            stop = self._quantise(pos + seg.u * stop_s)
            decel = _Segment(pos, stop, v, seg.accel, v0=v, jog=seg.jog)
            decel.t0 = now
            self._queue.append(decel)
        else:
            stop = self._quantise(pos)
            self._truth = stop
        if np.any(np.abs(seg.end - stop) > 1e-9):
            self._queue.append(_Segment(stop, seg.end, seg.vmax, seg.accel, jog=seg.jog))
        for r in rest:
            r.t0 = None
            self._queue.append(r)
        self._hold = True

    def _soft_reset(self) -> None:
        with self._state_lock:
            self.resets += 1
            now = self.clock.time()
            moving = self._moving(now) and self._state(now) != "Hold:0"
            homing = self._homing_until is not None
            self._stop_motion(now)
            self._homing_until = None
            self._flush_input()
            if moving or homing:
                self._alarm = True
                self.alarms.append(3)
                self.emit("ALARM:3")
            self.on_boot(power_up=False)

    def _report_status(self) -> None:
        with self._state_lock:
            now = self.clock.time()
            if self._critical or self._homing_until is not None:
                return  # grbl does not answer '?' during homing or after a critical alarm
            state = self._state(now)
            mpos = self._quantise(self._position(now)) - self._offset
            feed = self._speed(now) * 60.0
            mask = int(self.settings[10])
            fields = [state]
            xyz = ",".join(f"{v:.3f}" for v in mpos)
            wco_due = self._reports % 10 == 0
            fields.append(f"MPos:{xyz}" if mask & 1 else f"WPos:{xyz}")
            if mask & 2:
                fields.append(f"Bf:{_PLANNER_BLOCKS - len(self._queue)},{_RX_BUFFER - self._rx_fill}")
            fields.append(f"FS:{feed:.0f},0")
            if wco_due:
                fields.append("WCO:0.000,0.000,0.000")
            self._reports += 1
        self.emit("<" + "|".join(fields) + ">")

    # ----------------------------------------------------------------------------------- lines
    def handle_line(self, line: str) -> None:
        text = re.sub(r"\(.*?\)|;.*$", "", "".join(c for c in line if c > " ")).upper()
        try:
            if len(text) >= _LINE_MAX:
                raise _Error(11)
            if text.startswith("$"):
                self._system(text)
            elif text:
                with self._state_lock:
                    if self._alarm:
                        raise _Error(9)
                self._gcode(text, jog=False)
            self.emit("ok")
        except _Error as err:
            if err.code >= 0:
                self.emit(f"error:{err.code}")
        except _Critical as crit:
            self._raise_alarm(crit.alarm, critical=True)

    def _system(self, text: str) -> None:
        cmd = text[1:]
        with self._state_lock:
            now = self.clock.time()
            idle_or_alarm = self._alarm or self._state(now) == "Idle"
        if cmd == "":
            self.emit("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
        elif cmd == "$":
            if not idle_or_alarm:
                raise _Error(8)
            for key in sorted(self.settings):
                v = self.settings[key]
                self.emit(f"${key}={int(v)}" if key in _INT_SETTINGS else f"${key}={v:.3f}")
        elif cmd == "G":
            dist = "G91" if self._relative else "G90"
            self.emit(f"[GC:G{self._motion_mode} G54 G17 G21 {dist} G94 M5 M9 T0 F{self._feed:g} S0]")
        elif cmd == "I":
            self.emit("[VER:1.1h.20190825:]")
            self.emit(f"[OPT:V,{_PLANNER_BLOCKS},{_RX_BUFFER}]")
        elif cmd == "#":
            for name in ("G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92"):
                self.emit(f"[{name}:0.000,0.000,0.000]")
            self.emit("[TLO:0.000]")
            self.emit("[PRB:0.000,0.000,0.000:0]")
        elif cmd == "X":
            with self._state_lock:
                if self._alarm:
                    self._alarm = False
                    self.emit("[MSG:Caution: Unlocked]")
        elif cmd == "H":
            self._home()
        elif cmd.startswith("J="):
            with self._state_lock:
                if self._alarm:
                    raise _Error(9)
            self._gcode(cmd[2:], jog=True)
        elif re.fullmatch(r"\d+=.*", cmd):
            key_s, val_s = cmd.split("=", 1)
            key = int(key_s)
            if key not in self.settings:
                raise _Error(3)
            if not re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)", val_s):
                raise _Error(2)
            if not idle_or_alarm:
                raise _Error(8)
            value = float(val_s)
            if value < 0:
                raise _Error(4)
            self.settings[key] = value
        else:
            raise _Error(3)

    def _home(self) -> None:
        if not self.settings[22]:
            raise _Error(5)
        with self._state_lock:
            now = self.clock.time()
            if not self._alarm and self._state(now) != "Idle":
                raise _Error(8)
            generation = self._generation
            travel = self._travel()
            pull = self.settings[27]
            dirs = int(self.settings[23])
            home = np.array(
                [(-travel[i] + pull) if dirs & (1 << i) else -pull for i in range(3)], float
            )
            switch = np.array([-travel[i] if dirs & (1 << i) else 0.0 for i in range(3)])
            dist = np.abs(switch - self._truth)
            seek, feed = self.settings[25] / 60.0, self.settings[24] / 60.0
            duration = dist[2] / seek + max(dist[0], dist[1]) / seek + 2 * (2 * pull / feed + pull / seek)
            self._homing_until = now + duration
        if not self._sleep(duration, generation):
            raise _Error(-1)
        with self._state_lock:
            if generation != self._generation:
                raise _Error(-1)
            self._homing_until = None
            self._truth = self._quantise(home)
            self._offset = np.zeros(3)
            self._target = self._truth.copy()
            self._alarm = False

    def _gcode(self, text: str, *, jog: bool) -> None:
        words: dict[str, float] = {}
        gs: list[float] = []
        pos = 0
        while pos < len(text):
            m = _WORD.match(text, pos)
            if m is None:
                raise _Error(1)  # expected command letter
            if m.group(2) is None:
                raise _Error(2)  # bad number format
            letter, value = m.group(1), float(m.group(2))
            pos = m.end()
            if letter == "G":
                gs.append(value)
            elif letter in "XYZFPN":
                if letter in words:
                    raise _Error(25)
                words[letter] = value
            else:
                raise _Error(20)
        motion, distance, g53, g4 = None, None, False, False
        for g in gs:
            if g != int(g):
                raise _Error(20)
            g = int(g)
            if g in (0, 1):
                if motion is not None:
                    raise _Error(21)
                motion = g
            elif g in (90, 91):
                if distance is not None:
                    raise _Error(21)
                distance = g
            elif g in (4, 53):
                if g4 or g53:
                    raise _Error(21)
                g4, g53 = g == 4, g == 53
            elif g in (21, 94, 17, 54):
                pass
            else:
                raise _Error(20)
        axes = {k: words[k] for k in "XYZ" if k in words}
        if jog:
            if motion is not None or g4:
                raise _Error(16)
            if "F" not in words:
                raise _Error(22)
        if "F" in words:
            if words["F"] < 0:
                raise _Error(4)
            if not jog:
                self._feed = words["F"]
        if g4:
            if "P" not in words:
                raise _Error(28)
            if words["P"] < 0:
                raise _Error(4)
            if axes:
                raise _Error(31)
            self._drain()
            generation = self._generation
            if not self._sleep(words["P"], generation) and words["P"] > 0:
                raise _Error(-1)
            return
        if not jog:
            if distance is not None:
                self._relative = distance == 91
            if motion is not None:
                self._motion_mode = motion
        if not axes:
            return
        mode = self._motion_mode if not jog else 1
        if g53 and mode not in (0, 1):
            raise _Error(30)
        if jog:
            relative = (distance == 91) if distance is not None else self._relative
        else:
            relative = self._relative
        feed = words["F"] if jog else (None if mode == 0 else self._feed)
        if mode == 1 and not jog and (feed is None or feed <= 0):
            raise _Error(22)
        target = self._target.copy()
        for i, k in enumerate("XYZ"):
            if k in axes:
                target[i] = target[i] + axes[k] if relative and not g53 else axes[k]
        if self.settings[20]:
            travel = self._travel()
            out = np.any((target < -travel - 1e-6) | (target > 1e-6))
            if out:
                if jog:
                    raise _Error(15)
                raise _Critical(2)
        self._plan(target, feed, jog=jog)
        self._target = target

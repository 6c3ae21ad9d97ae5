"""The fake grbl speaks grbl's bytes: tested with plain pyserial over its socket."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from leafprobe.devices._serial_io import close_in_background

from leafprobe.clock import SimClock
from leafprobe.sim.firmware import FakeGrbl, FaultConfig, FaultInjector, serve_fake_grbl, serve_firmware


class Port:
    def __init__(self, url: str) -> None:
        self.ser = serial.serial_for_url(url, timeout=0.5)
        self.buf = b""

    def line(self, timeout: float = 1.0) -> str | None:
        end = time.monotonic() + timeout
        while b"\n" not in self.buf and time.monotonic() < end:
            self.buf += self.ser.read(1)
        if b"\n" not in self.buf:
            return None
        raw, _, self.buf = self.buf.partition(b"\n")
        return raw.decode().rstrip("\r")

    def ask(self, text: str) -> list[str]:
        """Send a line, return the replies up to and including ok/error."""
        self.ser.write(text.encode() + b"\n")
        out = []
        while True:
            line = self.line()
            assert line is not None, f"no reply to {text!r}; got {out}"
            out.append(line)
            if line == "ok" or line.startswith("error:"):
                return out

    def status(self) -> str:
        self.ser.write(b"?")
        while True:
            line = self.line()
            assert line is not None
            if line.startswith("<"):
                return line


@pytest.fixture
def grbl():
    clock = SimClock()
    sim = FakeGrbl(clock=clock)
    with serve_firmware(sim) as server:
        port = Port(server.url)
        assert port.line() == "Grbl 1.1h ['$' for help]"
        assert port.line() == "[MSG:'$H'|'$X' to unlock]"
        yield port, sim
        close_in_background(port.ser)


def test_boot_lock_settings_and_homing(grbl):
    port, sim = grbl
    assert port.status() == "<Alarm|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>"
    assert port.ask("G0 X-10") == ["error:9"]  # G-code locked until $H or $X
    settings = port.ask("$$")
    assert settings[-1] == "ok" and "$110=8000.000" in settings and "$22=1" in settings
    assert port.ask("$I") == ["[VER:1.1h.20190825:]", "[OPT:V,15,128]", "ok"]
    assert port.ask("$H") == ["ok"]
    assert sim.clock.time() > 10  # homing took simulated time
    assert port.status() == "<Idle|MPos:-1.000,-1.000,-1.000|FS:0,0>"
    assert port.ask("$G") == ["[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]", "ok"]


def test_gcode_errors(grbl):
    port, _ = grbl
    port.ask("$X")
    assert port.ask("G1 X-10") == ["error:22"]  # no feed rate yet
    assert port.ask("G2 X-10 F100") == ["error:20"]
    assert port.ask("G0 G1 X-10") == ["error:21"]
    assert port.ask("G0 X-1 X-2") == ["error:25"]
    assert port.ask("G0 X-1.2.3") == ["error:1"]  # ".3" has no command letter
    assert port.ask("G0 X") == ["error:2"]
    assert port.ask("$ZZ") == ["error:3"]
    assert port.ask("G4") == ["error:28"]
    assert port.ask("G0 X" + "1" * 80) == ["error:11"]
    assert port.ask("") == ["ok"]


def test_motion_timing_on_the_clock(grbl):
    port, sim = grbl
    port.ask("$H")
    t0 = sim.clock.time()
    assert port.ask("G53 G1 X-101 Y-1 Z-1 F6000") == ["ok"]  # queued, not finished
    assert port.status().startswith("<Run|")
    sim.clock.advance(0.6)  # 100 mm at 100 mm/s with 500 mm/s^2: 1.2 s in all
    status = port.status()
    x = float(status.split("MPos:")[1].split(",")[0])
    assert -101 < x < -1
    assert port.ask("G4 P0") == ["ok"]  # returns when the planner has drained
    assert sim.clock.time() - t0 == pytest.approx(1.2, abs=1e-5)
    assert port.status() == "<Idle|MPos:-101.000,-1.000,-1.000|FS:0,0>"


def test_soft_limit_alarm_is_critical_until_reset(grbl):
    port, sim = grbl
    port.ask("$H")
    port.ser.write(b"G53 G0 X10\n")
    assert port.line() == "ALARM:2"
    assert port.line() == "[MSG:Reset to continue]"
    port.ser.write(b"?")  # not answered after a critical alarm
    assert port.line(timeout=0.2) is None
    port.ser.write(b"\x18")
    assert port.line() == "Grbl 1.1h ['$' for help]"
    assert port.line() == "[MSG:'$H'|'$X' to unlock]"
    assert port.status().startswith("<Alarm|MPos:-1.000,-1.000,-1.000")  # position kept
    assert port.ask("$J=G91 X5 F100")[-1] == "error:9"
    port.ask("$X")
    assert port.ask("$J=G53 X10 F100") == ["error:15"]  # a jog out of travel: no alarm
    assert port.ask("$J=G91 X-5 F600") == ["ok"]
    assert port.status().startswith("<Jog|")


def test_feed_hold_resume_and_reset_while_moving(grbl):
    port, sim = grbl
    port.ask("$H")
    port.ask("G53 G1 X-301 F3000")
    sim.clock.advance(1.0)
    port.ser.write(b"!")
    assert port.status().startswith("<Hold:1|")
    sim.clock.advance(1.0)
    held = port.status()
    assert held.startswith("<Hold:0|")
    sim.clock.advance(5.0)
    assert port.status() == held  # holding still
    port.ser.write(b"~")
    assert port.status().startswith("<Run|")
    port.ser.write(b"\x18")  # reset while moving: ALARM:3, position lost
    assert port.line() == "ALARM:3"
    assert port.line() == "Grbl 1.1h ['$' for help]"
    assert sim.alarms[-1] == 3


def test_rx_buffer_overflow_loses_bytes():
    clock = SimClock()
    sim = FakeGrbl(clock=clock)
    sim._rx_fill = 0
    sim.receive(b"G0 X-1\n" * 40)  # nothing consumes: 280 bytes into a 128-byte buffer
    assert sim.rx_high_water == 128
    assert sim.rx_overflows == 280 - 128


def test_reconnection_reboots_and_loses_the_belief():
    with serve_fake_grbl(start_position_mm=(-100.0, -200.0, -50.0)) as url:
        port = Port(url)
        assert port.line() == "Grbl 1.1h ['$' for help]"
        port.line()
        assert port.status().startswith("<Alarm|MPos:0.000,0.000,0.000")  # wherever it really is
        close_in_background(port.ser)


def test_fault_injector_is_deterministic_and_counts():
    a, b = FaultInjector(FaultConfig(rate=0.3, seed=4)), FaultInjector(FaultConfig(rate=0.3, seed=4))
    draws_a = [a.draw(("drop", "garble")) for _ in range(200)]
    assert draws_a == [b.draw(("drop", "garble")) for _ in range(200)]
    assert 30 < sum(d is not None for d in draws_a) < 90
    assert a.counts["drop"] + a.counts["garble"] == sum(d is not None for d in draws_a)
    bad = a.corrupt(b"ok\r\n", "garble")
    assert len(bad) == 4 and bad != b"ok\r\n" and bad.endswith(b"\n") and b"?" not in bad
    assert len(a.corrupt(b"ok\r\n", "drop")) == 3
    with pytest.raises(ValueError):
        FaultConfig(rate=2.0)
    with pytest.raises(ValueError):
        FaultConfig(kinds=("explode",))


def test_faults_reach_the_wire():
    clock = SimClock()
    sim = FakeGrbl(clock=clock, faults=FaultConfig(rate=1.0, seed=0, kinds=("garble",)))
    with serve_firmware(sim) as server:
        port = Port(server.url)
        first = port.line()
        assert first is not None and first != "Grbl 1.1h ['$' for help]" and len(first) == len("Grbl 1.1h ['$' for help]")
        close_in_background(port.ser)
    assert sim.faults.counts["garble"] >= 1
    assert np.all(np.isfinite(sim.true_position_mm))

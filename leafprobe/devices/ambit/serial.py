"""The JII Ambit fluorescence sensor over its serial console (115200 8N1, any pyserial URL).

``../shared/reference/fluorescence.md`` §5 describes the firmware; this module re-implements the
host side:

- **identification**: ``hello`` first, on every firmware generation. The answer is recognised
  by its two sentinels only, ``NEW <name> Ready``, where the name may hold spaces; the
  ``FW:<version>`` token that follows from firmware 0.1.0 on is additive (the transcript of
  firmware 0.0.4 in the Ambit repository answers ``NEW Name Here Ready``). Without it the version
  is taken from the boot dump (``FW: 0.0.4``) when the port open rebooted the board. With
  ``json_mode`` the driver then asks ``{"command":"INFO"}`` (openJII JSON envelope) and falls
  back to the text console, with a warning, when the firmware has no envelope (before 0.1.0, or
  no answer);
- **diagnostics** on the text console (whatever the read-back mode): :meth:`AmbitSensor.self_test`
  (``check``: the ADPD6100, AS7341 and MLX90632 chips), :meth:`AmbitSensor.read_par`
  (``get_par``), :meth:`AmbitSensor.read_temperatures` (``temp``) and
  :meth:`AmbitSensor.read_dark_baseline` (``baseline`` with no argument: the firmware measures and
  prints its six dark offsets; only ``baseline,1`` stores them, and the driver never sends it nor
  any other calibration/NVS command);
- **runs**: a :class:`~leafprobe.fluorescence.FluorescenceProtocol` is encoded into segments by
  :func:`~leafprobe.devices.ambit._segments.encode_protocol` (actinic µmol m⁻² s⁻¹ through the
  sensor's :class:`ActinicCalibration`, one segment per phase, split into several runs when it
  exceeds 16 segments or 1999 points; every limit is checked before a byte is sent);
- **read-back**: either the ``arrun2`` block dump (``Data:<tag>,Length:N\\t v,...,`` ...
  ``Data sent``; text mode) or the JSON envelope (``{"_protocol_set_":[{"label":"arrun,..."}]}``,
  answered by ``ambit.trace/3`` values and the frame token ``7A1E3AA1``; ``json_mode=True``, the
  default). JSON mode also echoes the executed segments, which the driver checks against what it
  sent.

A read-back that does not have exactly the announced structure (block lengths, point counts,
increasing times with the right period, counts within 16 bits, the executed segments) raises
:class:`FirmwareError`; no partial trace is ever returned. Runs are never re-sent automatically
once the sensor may have lit the leaf (the leaf's light history would change); a command the
firmware rejected at once (``BAD COMMAND``, ``bad_arrun``: nothing ran) is re-sent up to
``retries`` times. A garbled digit inside a value keeps the format and cannot be detected: the
text protocol carries no checksum.
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import serial

from leafprobe.clock import Clock, RealClock
from leafprobe.devices._base import require_connected
from leafprobe.devices.ambit.base import FluorometerBackend
from leafprobe.devices._serial_io import SerialLine
from leafprobe.devices.ambit._segments import (
    DEFAULT_TICK_FACTOR,
    MAX_POINTS,
    MAX_SEGMENTS,
    ActinicCalibration,
    AmbitRun,
    Segment,
    encode_arrun,
    encode_protocol,
)
from leafprobe.errors import DeviceError, DeviceTimeoutError, FirmwareError, ProtocolError

if TYPE_CHECKING:
    from leafprobe.config import RigConfig, SerialBackend
    from leafprobe.fluorescence import FluorescenceProtocol, Trace

__all__ = ["AmbitSensor", "ActinicCalibration", "Segment", "encode_protocol", "MAX_SEGMENTS", "MAX_POINTS",
           "AmbitHello", "AmbitSelfTest", "ChipCheck", "AmbitPar", "AmbitTemperatures", "BASELINE_CHANNELS",
           "parse_hello"]

#: Token that ends a JSON response.
FRAME_TOKEN = "7A1E3AA1"
_JSON_RX_MAX = 2047
_BLOCK = re.compile(r"Data:(\w+),Length:(\d+)\t?(.*)")
#: ``hello``'s answer: the ``NEW`` and ``Ready`` sentinels around a name (spaces allowed), then
#: optional additive ``KEY:value`` tokens (``FW:<version>`` from firmware 0.1.0 on).
_HELLO = re.compile(r"NEW (?P<name>.*) Ready(?P<tokens>(?: +[A-Za-z_]+:\S*)*) *")
_BOOT_FW = re.compile(r"FW: *(\d+\.\d+\.\d+\S*)")
_CHECK = re.compile(r"Checking (?P<chip>\S+)\s+(?P<rest>.*)")
_CHIP_NAMES = ("ADPD", "AS7341", "MLX90632")
#: The channels of ``baseline``'s six dark offsets, in order.
BASELINE_CHANNELS = ("s_630", "r_630", "sun", "leaf", "s_730", "r_730")
_TAGS = ("env", "s_630", "r_630", "sun", "leaf", "s_730", "r_730", "timing")
_EXTRA_NAMES = {"r_630": "fluo_630_ref", "sun": "ambient_sun_vis", "leaf": "ambient_leaf_ir"}


class _Rejected(Exception):
    """The firmware refused a command at once (nothing ran)."""


@dataclass(frozen=True)
class AmbitHello:
    """What ``hello`` told: the device name and, from firmware 0.1.0 on, the version.

    Parameters
    ----------
    line : str
        The answer as received.
    name : str
        Device name.
    firmware : str or None
        Firmware version (None before 0.1.0).
    tokens : dict of str to str
        Every ``key=value`` token of the answer.
    """

    line: str
    name: str
    firmware: str | None
    tokens: dict[str, str] = field(default_factory=dict)


def parse_hello(line: str) -> AmbitHello | None:
    """Read ``hello``'s answer by its sentinels; None when ``line`` is not one.

    >>> parse_hello("NEW Name Here Ready").name
    'Name Here'
    >>> parse_hello("NEW ambit Ready FW:0.1.0").firmware
    '0.1.0'

    Parameters
    ----------
    line : str
        One received line.
    """
    m = _HELLO.fullmatch(line.strip())
    if m is None:
        return None
    tokens = dict(t.split(":", 1) for t in m.group("tokens").split())
    return AmbitHello(line=line.strip(), name=m.group("name").strip(), firmware=tokens.get("FW") or None, tokens=tokens)


@dataclass(frozen=True)
class ChipCheck:
    """One chip's line of the ``check`` self-test.

    Parameters
    ----------
    chip : str
        The chip's name.
    ok : bool
        Whether it passed.
    detail : str
        What the firmware said about it.
    """

    chip: str
    ok: bool
    detail: str


@dataclass(frozen=True)
class AmbitSelfTest:
    """The sensor's own ``check`` of its chips.

    Parameters
    ----------
    chips : dict of str to ChipCheck
        ``ADPD`` (fluorescence front end), ``AS7341`` (spectrometer/PAR), ``MLX90632`` (leaf
        temperature); a chip missing from the answer is absent here.
    mlx_ms : int or None
        Time of the MLX90632 measurement, ms.
    leaf_temp_c : float or None
        The MLX90632's object temperature during the check, °C.
    esp32_temp_c : float or None
        The microcontroller's temperature, °C (firmware 0.1.0 on).
    optical : tuple of (int, int, int)
        ``ADPD_readings``: per channel (dark, lit, dark) counts (firmware 0.1.0 on).
    lines : tuple of str
        The answer as received.
    """

    chips: dict[str, ChipCheck]
    mlx_ms: int | None
    leaf_temp_c: float | None
    esp32_temp_c: float | None
    optical: tuple[tuple[int, int, int], ...]
    lines: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Every chip answered and passed."""
        return all(c in self.chips and self.chips[c].ok for c in _CHIP_NAMES)

    def to_dict(self) -> dict:
        """JSON-able form (the gimbal node sends it over RCOM)."""
        return {"chips": {k: {"ok": v.ok, "detail": v.detail} for k, v in self.chips.items()}, "mlx_ms": self.mlx_ms,
                "leaf_temp_c": self.leaf_temp_c, "esp32_temp_c": self.esp32_temp_c,
                "optical": [list(o) for o in self.optical], "lines": list(self.lines)}

    @classmethod
    def from_dict(cls, data: dict) -> "AmbitSelfTest":
        """Inverse of :meth:`to_dict` (``FirmwareError`` on a malformed mapping)."""
        try:
            chips = {str(k): ChipCheck(str(k), bool(v["ok"]), str(v["detail"])) for k, v in data["chips"].items()}
            return cls(chips, data.get("mlx_ms"), data.get("leaf_temp_c"), data.get("esp32_temp_c"),
                       tuple(tuple(int(x) for x in o) for o in data.get("optical", ())),  # type: ignore[misc]
                       tuple(str(line) for line in data.get("lines", ())))
        except (KeyError, TypeError, ValueError, AttributeError):
            raise FirmwareError(f"malformed Ambit self-test result {str(data)[:80]!r}") from None

    @property
    def failures(self) -> list[str]:
        """``"<chip>: <detail>"`` for every chip that failed or did not answer."""
        out = []
        for c in _CHIP_NAMES:
            if c not in self.chips:
                out.append(f"{c}: no answer")
            elif not self.chips[c].ok:
                out.append(f"{c}: {self.chips[c].detail}")
        return out


@dataclass(frozen=True)
class AmbitPar:
    """``get_par``: the raw PAR (µmol m⁻² s⁻¹ before the device's calibration factor) and the
    AS7341's 10 channel counts.

    Parameters
    ----------
    par_raw : float
        PAR before the device's calibration factor, µmol m⁻² s⁻¹.
    channels : tuple of int
        Raw counts of the light sensor's channels.
    """

    par_raw: float
    channels: tuple[int, ...]


@dataclass(frozen=True)
class AmbitTemperatures:
    """``temp``: the MLX90632's object (leaf) and ambient temperatures and the uncorrected object
    temperature, °C.

    Parameters
    ----------
    leaf_c : float
        Object (leaf) temperature, °C.
    ambient_c : float
        Ambient (sensor die) temperature, °C.
    leaf_raw_c : float
        Object temperature before the emissivity correction, °C.
    """

    leaf_c: float
    ambient_c: float
    leaf_raw_c: float


class AmbitSensor(FluorometerBackend):
    """The Ambit sensor on a serial port: the Fluorometer backend (it splits a protocol into runs
    itself; :func:`encode_protocol` raises ProtocolError for one it cannot encode).

    Parameters
    ----------
    port : str
        Serial device or pyserial URL.
    calibration : ActinicCalibration, optional
        The sensor's actinic LED table (default: the placeholder table, see
        :class:`leafprobe.config.AmbitDeviceConfig`).
    tick_factor : float
        Sample period factor (period = tick_factor / f).
    json_mode : bool
        Read back through the JSON envelope (default) or the ``arrun2`` block dump. A firmware
        without the envelope (before 0.1.0, or no answer to ``INFO``) is read through ``arrun2``
        (:attr:`read_back` says which is used).
    segment_type : int
        1 (with 730-nm reflectance) or 2 (fluorescence only).
    baudrate : int
        115200.
    timeout_s : float
        Longest wait for a prompt reply, seconds; also the slack of run timeouts.
    settle_s : float
        Pause after opening the port before flushing (the board may reboot on DTR/RTS), real
        seconds.
    clock : Clock, optional
        Time base of the run timeouts (default: wall time).
    name : str
        Device name.
    retries : int
        Re-sends of ``hello`` and of runs the firmware rejected at once.
    read_timeout_s : float
        Real-time granularity of serial reads, seconds.
    serial_factory : callable, optional
        Opens the port (default :func:`serial.serial_for_url`).
    """

    def __init__(
        self,
        port: str,
        *,
        calibration: ActinicCalibration | None = None,
        tick_factor: float = DEFAULT_TICK_FACTOR,
        json_mode: bool = True,
        segment_type: int = 2,
        baudrate: int = 115200,
        timeout_s: float = 2.0,
        settle_s: float = 0.7,
        clock: Clock | None = None,
        name: str = "ambit",
        retries: int = 2,
        read_timeout_s: float = 0.02,
        serial_factory: Callable[..., serial.SerialBase] | None = None,
    ) -> None:
        super().__init__(name)
        if segment_type not in (1, 2):
            raise ValueError(f"segment_type must be 1 or 2, got {segment_type}")
        if not (tick_factor > 0 and timeout_s > 0):
            raise ValueError("tick_factor and timeout_s must be positive")
        self.port = port
        self.calibration = calibration or ActinicCalibration()
        self.tick_factor = float(tick_factor)
        self.json_mode = json_mode
        self.segment_type = segment_type
        self.baudrate = baudrate
        self.timeout_s = float(timeout_s)
        self.settle_s = float(settle_s)
        self.clock: Clock = clock if clock is not None else RealClock()
        self.retries = int(retries)
        self._read_timeout_s = min(float(read_timeout_s), self.timeout_s)
        self._link = SerialLine(port, baudrate=baudrate, read_timeout_s=self._read_timeout_s,
                                write_timeout_s=max(self.timeout_s, 2.0), what="Ambit", name=name,
                                factory=serial_factory, logger=self.log)
        #: The last identification string.
        self.identity = ""
        #: ``hello``'s answer, parsed (set by :meth:`connect`).
        self.hello: AmbitHello | None = None
        #: The firmware version, from ``hello``'s ``FW:`` token, else the boot dump, else None.
        self.firmware: str | None = None
        #: Where :attr:`firmware` came from: ``"hello"``, ``"boot"`` or None.
        self.firmware_source: str | None = None
        self._boot_firmware: str | None = None
        self._use_json = json_mode
        #: Every command line written, for tests and debugging.
        self.sent_lines: list[str] = []

    @classmethod
    def from_config(cls, backend_config: "SerialBackend", rig_config: "RigConfig", *, clock: Clock | None = None) -> "AmbitSensor":
        """Build the driver from the rig configuration (the device factory calls this).

        Parameters
        ----------
        backend_config : SerialBackend
            ``rig.ambit``: port (or URL), baud rate, reply timeout.
        rig_config : RigConfig
            ``rig.ambit_device`` gives the LED calibration, tick factor and read-back mode.
        clock : Clock, optional
            Time base (default: wall time).
        """
        dev = getattr(rig_config, "ambit_device", None)
        kwargs = {}
        if dev is not None:
            kwargs = dict(
                calibration=ActinicCalibration(tuple(dev.actinic_byte), tuple(dev.actinic_umol)),
                tick_factor=dev.tick_factor,
                json_mode=dev.json_mode,
            )
        return cls(backend_config.port, baudrate=backend_config.baudrate, timeout_s=backend_config.timeout_s, clock=clock, **kwargs)

    # ----------------------------------------------------------------------------- lifecycle
    def _connect(self) -> None:
        self._open()
        try:
            hello = parse_hello(self._agreeing(self._ask_hello))
            assert hello is not None
            self.hello = hello
            if hello.firmware is not None:
                self.firmware, self.firmware_source = hello.firmware, "hello"
            elif self._boot_firmware is not None:
                self.firmware, self.firmware_source = self._boot_firmware, "boot"
            self._use_json = self.json_mode
            if self.json_mode and hello.firmware is None:
                self.log.warning("%s: firmware %s answers hello without FW: (before 0.1.0, no JSON envelope); "
                                 "reading runs back through arrun2", self.name, self.firmware or "of unknown version")
                self._use_json = False
            self.identity = hello.line
            if self._use_json:
                try:
                    self.identity = self._agreeing(self._ask_info)
                except DeviceTimeoutError as err:
                    self.log.warning("%s: no answer to the JSON INFO request (%s); reading runs back through arrun2",
                                     self.name, err)
                    self._use_json = False
        except DeviceError:
            self._close()
            raise

    @property
    def read_back(self) -> str:
        """``"json"`` or ``"arrun2"``: how runs are read back on this sensor."""
        return "json" if self._use_json else "arrun2"

    def _close(self) -> None:
        self._link.close()

    def _open(self) -> None:
        ser = self._link.open()
        try:
            ser.rts = False  # as the JII demo does: keep the board out of reset
        except (OSError, serial.SerialException, AttributeError, NotImplementedError):
            pass
        time.sleep(self.settle_s)  # real time: the board boots if DTR/RTS reset it
        self._drain()

    def _ensure_open(self) -> None:
        if not self._link.is_open:
            self._open()

    # ---------------------------------------------------------------------------- interface
    @require_connected
    def identify(self) -> str:
        """The identification string: ``hello``'s answer (``"NEW Name Here Ready"``,
        ``"NEW ambit-sim Ready FW:1.4.0"``) or, through the JSON envelope,
        ``"ambit <name> FW:<version> id:<device_id>"``.

        Raises
        ------
        DeviceTimeoutError
            No identification after ``retries`` attempts.
        DeviceError
            The port cannot be (re)opened.
        """
        self.identity = self._agreeing(self._ask_info if self._use_json else self._ask_hello)
        return self.identity

    def _agreeing(self, ask: Callable[[], str]) -> str:
        """Ask until the answer is the known identity or the same answer came twice in a row (a
        garbled byte in an identification line must not pass for another device)."""
        last: Exception | None = None
        previous = None
        for _ in range(self.retries + 2):
            try:
                answer = ask()
            except (DeviceTimeoutError, ValueError, KeyError, TypeError) as err:
                last, previous = err, None
                continue
            except DeviceError as err:  # lost link: reopen on the next attempt
                last, previous = err, None
                continue
            if answer == self.identity or answer == previous:
                return answer
            previous = answer
            last = DeviceTimeoutError("the answers did not agree")
        raise DeviceTimeoutError(f"{self.name}: the Ambit on {self.port} does not identify itself ({last})")

    def _ask_info(self) -> str:
        """One ``INFO`` exchange on the JSON envelope."""
        self._ensure_open()
        self._drain()
        self._send('{"command":"INFO"}')
        line = self._wait_line(lambda s: s.startswith('{"status"'), self.timeout_s)
        info = json.loads(line)["data"]
        return f"{info['device_type']} {info['device_name']} FW:{info['firmware_version']} id:{info['device_id']}"

    def _ask_hello(self) -> str:
        """One ``hello`` exchange on the text console (every firmware generation)."""
        self._ensure_open()
        self._drain()
        self._send("hello")
        return self._wait_line(lambda s: parse_hello(s) is not None, self.timeout_s)

    # --------------------------------------------------------------------------- diagnostics
    @require_connected
    def self_test(self) -> AmbitSelfTest:
        """Run the firmware's ``check`` of its chips (ADPD6100, AS7341, MLX90632).

        Firmware 0.0.4 prints three ``Checking <chip>`` lines; later firmware adds the AS7341
        channel counts, ``ESP32Temp`` and eight ``ADPD_readings`` lines (the optical path with
        the actinic LED off, on, off). The answer has no end marker: it ends after the
        ``ADPD_readings`` or, on 0.0.4, when nothing follows the MLX90632 line for
        ``min(0.5, timeout_s)`` seconds.

        Returns
        -------
        AmbitSelfTest
            ``ok`` is False when a chip failed or did not answer.

        Raises
        ------
        FirmwareError
            The answer is not a self-test (garbage, ``BAD COMMAND``).
        DeviceTimeoutError
            No answer.
        """
        lines = self._console("check", budget_s=self.timeout_s + 5.0,
                              first=lambda s: s.startswith("Checking "))
        chips: dict[str, ChipCheck] = {}
        mlx_ms = leaf_t = esp_t = None
        optical: list[tuple[int, int, int]] = []
        line = lines[0]
        while True:
            m = _CHECK.fullmatch(line)
            if m is None:
                raise FirmwareError(f"{self.name}: unreadable self-test line {line[:60]!r} in the answer to check")
            chip, rest = m.group("chip"), m.group("rest").strip()
            fields = rest.split()
            if chip == "ADPD":
                chips[chip] = ChipCheck(chip, "Found" in rest and "Not" not in rest, rest)
            elif chip in ("AS7341", "MLX90632"):
                chips[chip] = ChipCheck(chip, bool(fields) and fields[0] == "Success", rest)
                if chip == "MLX90632" and len(fields) >= 3:
                    try:
                        mlx_ms, leaf_t = int(fields[1]), float(fields[2])
                    except ValueError:
                        raise FirmwareError(f"{self.name}: unreadable MLX90632 line {line[:60]!r}") from None
            else:
                raise FirmwareError(f"{self.name}: the self-test names an unknown chip {chip!r}")
            if chip == "MLX90632":
                break
            line = self._next_line(time.monotonic() + self.timeout_s + 2.0)
            if line is None:
                break
            lines.append(line)
        tail = self._next_line(time.monotonic() + min(0.5, self.timeout_s))
        if tail is not None:
            lines.append(tail)
            if not tail.startswith("ESP32Temp"):
                raise FirmwareError(f"{self.name}: unexpected line {tail[:60]!r} after the self-test")
            try:
                esp_t = float(tail.split()[-1])
            except ValueError:
                raise FirmwareError(f"{self.name}: unreadable ESP32Temp line {tail[:60]!r}") from None
            header = self._next_line(time.monotonic() + self.timeout_s + 3.0)
            if header != "ADPD_readings:":
                raise FirmwareError(f"{self.name}: expected ADPD_readings after ESP32Temp, got {header!r}")
            lines.append(header)
            for i in range(8):
                row = self._next_line(time.monotonic() + self.timeout_s)
                m2 = re.fullmatch(rf"{i + 1}:\[(-?\d+),(-?\d+),(-?\d+)\]", row or "")
                if m2 is None:
                    raise FirmwareError(f"{self.name}: unreadable ADPD reading {i + 1}: {row!r}")
                lines.append(row)
                optical.append((int(m2.group(1)), int(m2.group(2)), int(m2.group(3))))
        return AmbitSelfTest(chips, mlx_ms, leaf_t, esp_t, tuple(optical), tuple(lines))

    @require_connected
    def read_par(self) -> AmbitPar:
        """``get_par``: raw PAR and the 10 AS7341 channel counts (a read-only diagnostic).

        Raises
        ------
        FirmwareError
            The answer is not two lines ``<float>`` and ten counts.
        """
        lines = self._console("get_par", budget_s=self.timeout_s + 2.0, first=lambda s: True)
        second = self._next_line(time.monotonic() + self.timeout_s)
        try:
            par = float(lines[0])
            channels = tuple(int(v) for v in (second or "").split(","))
        except ValueError:
            raise FirmwareError(f"{self.name}: unreadable answer to get_par: {lines[0][:40]!r}, {second!r}") from None
        if len(channels) != 10 or not math.isfinite(par):
            raise FirmwareError(f"{self.name}: get_par gave {len(channels)} channel counts, not 10")
        return AmbitPar(par, channels)

    @require_connected
    def read_temperatures(self) -> AmbitTemperatures:
        """``temp``: the MLX90632's leaf (object) and ambient temperatures, °C.

        Raises
        ------
        FirmwareError
            The answer is not three numbers.
        """
        lines = self._console("temp", budget_s=self.timeout_s + 2.0, first=lambda s: True)
        try:
            obj, amb, raw = (float(v) for v in lines[0].split())
        except ValueError:
            raise FirmwareError(f"{self.name}: unreadable answer to temp: {lines[0][:40]!r}") from None
        if not all(math.isfinite(v) and -40.0 <= v <= 125.0 for v in (obj, amb, raw)):
            raise FirmwareError(f"{self.name}: temp gave {lines[0]!r}, outside the MLX90632's range (-40..125 °C)")
        return AmbitTemperatures(obj, amb, raw)

    @require_connected
    def read_dark_baseline(self) -> dict[str, int]:
        """``baseline`` without an argument: the firmware measures its six dark offsets and prints
        them (nothing is stored; ``baseline,1`` would store them and is never sent).

        Returns
        -------
        dict of str to int
            Counts per channel of :data:`BASELINE_CHANNELS`.

        Raises
        ------
        FirmwareError
            The acquisition failed or the answer is not six counts.
        """
        lines = self._console("baseline", budget_s=self.timeout_s + 5.0, first=lambda s: True)
        if lines[0].startswith("Baseline acquisition failed"):
            raise FirmwareError(f"{self.name}: {lines[0]}")
        try:
            values = [int(v) for v in lines[0].split(",")]
        except ValueError:
            raise FirmwareError(f"{self.name}: unreadable answer to baseline: {lines[0][:40]!r}") from None
        if len(values) != 6 or any(v < 0 for v in values):
            raise FirmwareError(f"{self.name}: baseline gave {len(values)} offsets, not 6")
        return dict(zip(BASELINE_CHANNELS, values))

    def _console(self, command: str, *, budget_s: float, first: Callable[[str], bool]) -> list[str]:
        """Send one text-console ``command``; the first answer line ``first`` accepts, in a list.

        Echo lines of early firmware (``cmd: ...``) are skipped; ``BAD COMMAND`` raises."""
        self._ensure_open()
        self._drain()
        self._send(command)
        deadline = time.monotonic() + budget_s
        while True:
            line = self._next_line(deadline)
            if line is None:
                raise DeviceTimeoutError(f"{self.name}: no answer to {command!r} from the Ambit within {budget_s:.1f} s")
            if not line or line.startswith("cmd: "):
                continue
            if line == "BAD COMMAND":
                raise FirmwareError(f"{self.name}: the Ambit (firmware {self.firmware or 'of unknown version'}) does not "
                                    f"know {command!r}")
            if first(line):
                return [line]
            raise FirmwareError(f"{self.name}: unexpected answer to {command!r}: {line[:60]!r}")

    def _next_line(self, deadline: float) -> str | None:
        """The next non-empty line, or None once ``deadline`` (monotonic seconds) has passed."""
        while True:
            line = self._read_line()
            if line:
                return line
            if line is None and time.monotonic() > deadline:
                return None

    def check(self, protocol: "FluorescenceProtocol") -> None:
        """Raise ProtocolError if ``protocol`` cannot be encoded within the device limits."""
        encode_protocol(protocol, self.calibration, tick_factor=self.tick_factor, segment_type=self.segment_type)

    @require_connected
    def run(self, protocol: "FluorescenceProtocol") -> "Trace":
        """Run ``protocol`` and return the measured trace.

        Parameters
        ----------
        protocol : FluorescenceProtocol
            Phases with durations, actinic intensities (µmol m⁻² s⁻¹) and sampling rates.

        Returns
        -------
        Trace
            Fluorescence in counts (``s_630``), times in s from the start of the first run,
            ``phase`` = protocol phase index of every sample, ``actinic_umol`` = the calibrated
            intensity of the LED byte actually used, ``extra`` = reference and ambient channels,
            ``metadata`` = device identity, tick factor, the runs (segment bytes, start times)
            and the protocol.

        Raises
        ------
        ProtocolError
            The protocol cannot be encoded within the device limits (nothing was sent).
        FirmwareError
            The sensor rejected the run, rebooted, or its data were malformed.
        DeviceTimeoutError
            The data did not arrive within twice the run time plus ``timeout_s``.
        DeviceError
            The connection was lost (it is reopened on the next call).
        """
        from leafprobe.fluorescence import Trace

        runs = encode_protocol(protocol, self.calibration, tick_factor=self.tick_factor, segment_type=self.segment_type)
        commands = [encode_arrun(r.segments, command="arrun" if self._use_json else "arrun2") for r in runs]
        self._ensure_open()
        results: list[tuple[float, dict[str, np.ndarray]]] = []
        t0 = None
        if self._use_json:
            for batch in self._json_batches(runs, commands):
                start = self.clock.time()
                t0 = start if t0 is None else t0
                data = self._run_json([runs[i] for i in batch], [commands[i] for i in batch])
                offset = start - t0
                for run, d in zip([runs[i] for i in batch], data):
                    results.append((offset, d))
                    offset += run.duration_s(self.tick_factor)
        else:
            for run, cmd in zip(runs, commands):
                start = self.clock.time()
                t0 = start if t0 is None else t0
                results.append((start - t0, self._run_text(run, cmd)))
        times, fluo, phase, act = [], [], [], []
        extra: dict[str, list[np.ndarray]] = {}
        end = -math.inf
        for run, (offset, d) in zip(runs, results):
            offset = max(offset, end)
            t = offset + d["time"]
            if t[0] <= end:
                t = t + (end - t[0]) + self.tick_factor / max(s.freq for s in run.segments)
            end = float(t[-1])
            times.append(t)
            fluo.append(d["s_630"])
            phase.append(np.repeat(np.array(run.phases), [s.points for s in run.segments]))
            act.append(np.repeat([self.calibration.to_umol(s.actinic) for s in run.segments], [s.points for s in run.segments]))
            for key, values in d.items():
                if key in _EXTRA_NAMES:
                    extra.setdefault(_EXTRA_NAMES[key], []).append(values)
        n = sum(len(t) for t in times)
        md = {
            "source": "ambit",
            "device": self.identity,
            "tick_factor": self.tick_factor,
            "read_back": self.read_back,
            "firmware": self.firmware,
            "runs": [
                {"start_s": float(tt[0]), "segments": [list(s.to_bytes()) for s in r.segments]}
                for r, tt in zip(runs, times)
            ],
            "protocol_spec": protocol.to_dict(),
        }
        return Trace(
            time_s=np.concatenate(times),
            fluorescence=np.concatenate(fluo).astype(float),
            actinic_umol=np.concatenate(act),
            protocol=protocol.name,
            phase=np.concatenate(phase).astype(np.int64),
            metadata=md,
            extra={k: np.concatenate(v).astype(float) for k, v in extra.items() if sum(len(x) for x in v) == n},
        )

    # --------------------------------------------------------------------------- text mode
    def _run_text(self, run: AmbitRun, command: str) -> dict[str, np.ndarray]:
        for attempt in range(self.retries + 1):
            self._drain()
            self._send(command)
            try:
                return self._read_blocks(run)
            except _Rejected as err:
                self.log.warning("attempt %d: the Ambit rejected the run at once (%s); sending it again", attempt + 1, err)
        raise FirmwareError(f"{self.name}: the Ambit rejected the run {self.retries + 1} times")

    def _read_blocks(self, run: AmbitRun) -> dict[str, np.ndarray]:
        duration = run.duration_s(self.tick_factor)
        sent = self.clock.time()
        deadline = sent + 2.0 * duration + self.timeout_s
        blocks: dict[str, list[int]] = {}
        last_rx = time.monotonic()
        while True:
            t_before = self.clock.time()
            line = self._read_line()
            if line is None:
                if self.clock.time() - t_before < 0.5 * self._read_timeout_s:
                    self.clock.sleep(max(0.1, duration / 20))  # a virtual clock that does not move by itself
                # give up when the clock is past the run's deadline and nothing came for timeout_s
                # real seconds (with a shared virtual clock, the simulator may still be computing)
                if self.clock.time() > deadline and time.monotonic() - last_rx > self.timeout_s:
                    if "timing" in blocks and all(t in blocks for t in ("s_630", "r_630")):
                        break  # everything arrived but "Data sent" was lost
                    raise DeviceTimeoutError(f"{self.name}: the run's data did not arrive in time")
                continue
            last_rx = time.monotonic()
            if line == "Data sent":
                break
            if line in ("bad_arrun", "BAD COMMAND") and not blocks:
                raise _Rejected(line)
            if parse_hello(line) is not None or line.startswith("ESP-ROM") or line == "BOOT":
                raise FirmwareError(f"{self.name}: the Ambit rebooted during the run")
            m = _BLOCK.fullmatch(line)
            if m is None:
                if line.startswith("Data:"):
                    raise FirmwareError(f"{self.name}: malformed data block {line[:40]!r}")
                self.log.debug("ignored line %r", line[:60])
                continue
            tag, length, body = m.group(1), int(m.group(2)), m.group(3)
            values = [v.strip() for v in body.split(",") if v.strip()]
            if len(values) != length or not all(v.isdigit() for v in values):
                raise FirmwareError(f"{self.name}: data block {tag!r} announces {length} values but holds {len(values)} readable ones")
            if tag in blocks:
                raise FirmwareError(f"{self.name}: data block {tag!r} received twice")
            blocks[tag] = [int(v) for v in values]
        return self._check(run, blocks)

    def _check(self, run: AmbitRun, blocks: dict[str, list[int]]) -> dict[str, np.ndarray]:
        n = run.points
        for tag in ("s_630", "r_630", "timing"):
            if tag not in blocks:
                raise FirmwareError(f"{self.name}: the run's data lack the {tag!r} block")
            if len(blocks[tag]) != n:
                raise FirmwareError(f"{self.name}: {tag!r} holds {len(blocks[tag])} values for a run of {n} points")
        for tag in ("s_630", "r_630"):
            if max(blocks[tag]) > 65535:
                raise FirmwareError(f"{self.name}: {tag!r} holds values above 16 bits")
        t = np.asarray(blocks["timing"], dtype=float) / 1e6
        expected = np.concatenate([np.full(s.points, self.tick_factor / s.freq) for s in run.segments])[:-1]
        dt = np.diff(t)
        if n > 1 and not np.all((dt > 0.5 * expected) & (dt < 1.5 * np.maximum(expected, np.roll(expected, 1)))):
            raise FirmwareError(f"{self.name}: the run's timing block does not match the segments' sampling periods")
        out = {"time": t, "s_630": np.asarray(blocks["s_630"], dtype=float), "r_630": np.asarray(blocks["r_630"], dtype=float)}
        for tag in ("sun", "leaf"):
            if len(blocks.get(tag, [])) == n:
                out[tag] = np.asarray(blocks[tag], dtype=float)
        return out

    # --------------------------------------------------------------------------- JSON mode
    def _json_batches(self, runs: list[AmbitRun], commands: list[str]) -> list[list[int]]:
        """Group runs into requests that fit the firmware's 2048-byte JSON buffer."""
        batches: list[list[int]] = [[]]
        for i in range(len(commands)):
            trial = batches[-1] + [i]
            if len(self._json_request([commands[j] for j in trial])) > _JSON_RX_MAX and batches[-1]:
                batches.append([i])
            else:
                batches[-1] = trial
        for b in batches:
            if len(self._json_request([commands[j] for j in b])) > _JSON_RX_MAX:
                raise ProtocolError(f"{self.name}: one run does not fit the Ambit's 2048-byte JSON buffer")
        return batches

    @staticmethod
    def _json_request(commands: list[str]) -> str:
        return json.dumps({"_protocol_set_": [{"label": c} for c in commands]}, separators=(",", ":"))

    def _run_json(self, runs: list[AmbitRun], commands: list[str]) -> list[dict[str, np.ndarray]]:
        request = self._json_request(commands)
        duration = sum(r.duration_s(self.tick_factor) for r in runs)
        for attempt in range(self.retries + 1):
            self._drain()
            self._send(request)
            deadline = 2.0 * duration + self.timeout_s
            line = self._wait_line(lambda s: s.startswith("{") or parse_hello(s) is not None or s.startswith("ESP-ROM") or s == "BOOT", deadline, clock_budget=True)
            if not line.startswith("{"):
                raise FirmwareError(f"{self.name}: the Ambit rebooted during the run")
            if line.endswith(FRAME_TOKEN):
                line = line[: -len(FRAME_TOKEN)]
            try:
                body = json.loads(line)
            except ValueError:
                raise FirmwareError(f"{self.name}: unreadable JSON from the Ambit ({line[:40]!r}...)") from None
            if isinstance(body, dict) and "error" in body:
                if body["error"] in ("bad_arrun", "json_parse", "unknown_command", "json_timeout"):
                    self.log.warning("attempt %d: the Ambit answered %s; sending the run again", attempt + 1, body["error"])
                    continue
                raise FirmwareError(f"{self.name}: the Ambit answered {body['error']!r}")
            try:
                values = body["sample"][0]["set"]
            except (KeyError, IndexError, TypeError):
                raise FirmwareError(f"{self.name}: the Ambit's JSON response has no sample set") from None
            if not isinstance(values, list) or len(values) != len(runs):
                raise FirmwareError(f"{self.name}: the Ambit returned {len(values) if isinstance(values, list) else '?'} results for {len(runs)} runs")
            return [self._parse_trace3(r, v) for r, v in zip(runs, values)]
        raise FirmwareError(f"{self.name}: the Ambit rejected the run {self.retries + 1} times")

    def _parse_trace3(self, run: AmbitRun, value: object) -> dict[str, np.ndarray]:
        try:
            if not isinstance(value, dict) or value.get("schema") != "ambit.trace/3":
                raise FirmwareError(f"{self.name}: not an ambit.trace/3 value")
            segs = value["protocol"]["segments"]
            got = [(int(s["pulses"]), int(s["freq"]), int(s["actinic"])) for s in segs]
            want = [(s.points, s.freq, s.actinic) for s in run.segments]
            if got != want:
                raise FirmwareError(f"{self.name}: the Ambit executed segments {got}, not the requested {want}")
            series = value["series"]
            blocks: dict[str, list[int]] = {}
            sig = series["fluo_630_signal"]
            blocks["s_630"] = [int(v) for v in sig["v"]]
            blocks["r_630"] = [int(v) for v in series["fluo_630_ref"]["v"]]
            if "t" in sig:
                blocks["timing"] = [int(round(float(v) * 1e6)) for v in sig["t"]]
            else:
                blocks["timing"] = [int(round((float(sig["t0"]) + i * float(sig["dt"])) * 1e6)) for i in range(len(sig["v"]))]
            for tag, key in (("sun", "ambient_sun_vis"), ("leaf", "ambient_leaf_ir")):
                if key in series:
                    blocks[tag] = [int(v) for v in series[key]["v"]]
        except FirmwareError:
            raise
        except (KeyError, TypeError, ValueError) as err:
            raise FirmwareError(f"{self.name}: malformed ambit.trace/3 value ({err})") from None
        if any(v < 0 for v in blocks["s_630"] + blocks["r_630"]):
            raise FirmwareError(f"{self.name}: negative counts in the Ambit's data")
        return self._check(run, blocks)

    # -------------------------------------------------------------------------------- serial
    def _send(self, line: str) -> None:
        """Write one line (a lost link raises DeviceError; the next call reconnects)."""
        self._link.write_line(line)
        self.sent_lines.append(line)

    def _read_line(self) -> str | None:
        text = self._link.read_line()
        self._note_boot(text)
        return text

    def _note_boot(self, text: str | None) -> None:
        """Keep the version a boot dump states (``FW: 0.0.4``), for firmware whose ``hello`` has none."""
        boot = _BOOT_FW.fullmatch(text) if text is not None else None
        if boot is not None:
            self._boot_firmware = boot.group(1)

    def _drain(self) -> None:
        """Discard what arrived unasked (noting the version of a boot dump, ``FW: 0.0.4``)."""
        self._link.drain(on_line=self._note_boot)

    def _wait_line(self, accept: Callable[[str], bool], budget_s: float, *, clock_budget: bool = False) -> str:
        """The first line ``accept`` takes; :class:`DeviceTimeoutError` after ``budget_s``
        (real seconds, or clock seconds with ``clock_budget``; silence for ``timeout_s`` real
        seconds after the clock budget is spent ends the wait too)."""
        real_end = time.monotonic() + budget_s
        clock_end = self.clock.time() + budget_s
        last_rx = time.monotonic()
        while True:
            t_before = self.clock.time()
            line = self._read_line()
            if line is not None:
                last_rx = time.monotonic()
                if accept(line):
                    return line
                self.log.debug("ignored line %r", line[:60])
                continue
            if clock_budget:
                if self.clock.time() - t_before < 0.5 * self._read_timeout_s:
                    self.clock.sleep(max(0.1, budget_s / 40))  # a virtual clock that does not move by itself
                if self.clock.time() > clock_end and time.monotonic() - last_rx > self.timeout_s:
                    raise DeviceTimeoutError(f"{self.name}: no answer from the Ambit within {budget_s:.1f} s")
            elif time.monotonic() > real_end:
                raise DeviceTimeoutError(f"{self.name}: no answer from the Ambit within {budget_s:.1f} s")

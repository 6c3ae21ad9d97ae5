"""A byte-level simulator of the JII Ambit fluorescence sensor's serial console.

Re-implemented from ``../shared/reference/fluorescence.md`` §5 (UART 115200 8N1, lines end with
``\\n``):

===========================================  ==================================================
request                                      reply
===========================================  ==================================================
``hello``                                    ``NEW <name> Ready FW:<version>`` (firmware 0.1.0 on),
                                             ``NEW <name> Ready`` before (the name may hold spaces)
``check``                                    the chips' self-test, ``Checking <chip>\t...`` lines
                                             (two shapes, one per generation; see below)
``get_par`` / ``PAR``                        raw / calibrated PAR, then 10 channel counts
``baseline``                                 the 6 dark offsets ``a,b,c,d,e,f`` (``baseline,1`` would
                                             store them in NVS: recorded in :attr:`FakeAmbit.nvs_writes`)
``arrun2,<len>,<persist>,<8 x len bytes>,``  the run, then blocks ``Data:<tag>,Length:N\\t v,v,...,``
                                             for ``env, s_630, r_630, sun, leaf, s_730, r_730,
                                             timing`` and ``Data sent``; ``bad_arrun`` when the
                                             run is malformed or exceeds 16 segments / 1999 points
``arrun1,...``                               one line per point
                                             ``T:<leafT>,F:<S/R>,S:<sig>,R:<ref>,Sun:<sun>,L:<leaf>``,
                                             then ``Done``
``temp``                                     ``<obj>\\t<amb>\\t<obj_r>`` (°C)
``{"command":"INFO"}``                       ``{"status":"success","data":{...}}``
``{"_protocol_set_":[{"label":"arrun,..."}]}``  ``{"device_name":...,"sample":[{"protocol_id":"NaN",
                                             "set":[<ambit.trace/3>, ...]}]}7A1E3AA1``
anything else                                ``BAD COMMAND`` (JSON: ``{"error":"unknown_command"}``)
===========================================  ==================================================

**Firmware generations.** A ``firmware`` version below 0.1.0 (e.g. ``"0.0.4"``) behaves as the
console transcript of that firmware in the Ambit repository (``run_output.txt``): ``hello``
answers without the ``FW:`` token, there is no JSON envelope (a line starting with ``{`` is
ignored, as that firmware's dispatcher drops a command whose first character is not
alphanumeric), ``check`` prints three single-tab ``Checking`` lines, and the boot dump ends with
``FW: <version>``. From 0.1.0 on, ``hello`` carries ``FW:<version>``, the JSON envelope answers,
and ``check`` prints the current ``self_test.cpp`` shape (double tabs, the AS7341 channel counts,
``ESP32Temp`` and eight ``ADPD_readings`` lines). The transcript does not show ``arrun`` on 0.0.4;
the simulator assumes the same array commands in both generations. The readings of the chips
(PAR, spectrum, temperatures, dark offsets) come from :class:`AmbitReadings`.

leafprobe's reading of the blocks: ``timing`` is each point's time in µs from the start of the
run; ``env`` holds the leaf and ambient temperatures in 0.01 °C; ``s_730``/``r_730`` only have
values for type-1 segments; ``sun``/``leaf`` one value per point (subsampling 1), one per 8
points (2) or none (0).

The traces come from :func:`leafprobe.sim.leaf_model.simulate_trace` with a leaf from
:func:`leafprobe.sim.physiology.sample_leaf_physiology` (``dark-acclimated`` by default), run
over the light history since the sensor last rested ``rest_s`` seconds, so that a protocol split
across runs sees one continuous leaf. The LED's true calibration is ``calibration`` (bytes to
µmol m⁻² s⁻¹). Every run is logged in :attr:`FakeAmbit.runs` with its true values and whether a
fault touched its output.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from leafprobe.clock import Clock
from leafprobe.sim.firmware._base import FirmwareSim
from leafprobe.sim.firmware._faults import FaultConfig

__all__ = ["FakeAmbit", "AmbitRunRecord", "AmbitReadings", "FRAME_TOKEN", "NVS_COMMANDS"]

#: What follows the JSON response of the openJII envelope.
FRAME_TOKEN = "7A1E3AA1"
_MAX_SEGMENTS, _MAX_POINTS, _JSON_RX = 16, 1999, 2048
#: Console commands that write calibration or NVS on a real sensor (a host must never send them).
NVS_COMMANDS = ("set_baseline", "set_act", "set_name", "set_emit", "set_spec", "set_spec_offset", "set_spec_sens",
                "set_par_weight", "set_par_slope", "set_par_icept", "clean_nvs")
_CHIPS = ("ADPD", "AS7341", "MLX90632")


def _legacy_version(firmware: str) -> bool:
    """Whether ``firmware`` is a plain ``X.Y.Z`` version below 0.1.0 (the generation without ``FW:``)."""
    parts = firmware.split(".")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        return False
    return tuple(int(p) for p in parts) < (0, 1, 0)


@dataclass
class AmbitReadings:
    """What the simulated sensor's chips read (the console commands that are not runs).

    Parameters
    ----------
    par : float
        ``get_par``: raw PAR (µmol m⁻² s⁻¹ before the device's ``spec_coef``).
    spec_coef : float
        ``PAR`` = ``par`` x ``spec_coef``.
    spectrum : tuple of int
        The AS7341's 10 channel counts.
    mlx : tuple of (float, float)
        Successive MLX90632 readings (object, ambient), °C; each measurement takes the next and
        the last one repeats. Empty: about 24 / 22.5 °C with noise.
    mlx_ms : int
        Time the MLX90632 measurement takes, ms (printed by ``check``).
    baseline : tuple of int
        The 6 dark offsets ``s_630, r_630, sun, leaf, s_730, r_730`` (counts, uint32).
    adpd_version : int
        Chip version the ADPD6100 reports.
    failed_chips : tuple of str
        Chips whose self-test fails (``"ADPD"``, ``"AS7341"``, ``"MLX90632"``).
    esp32_temp_c : float
        The microcontroller's own temperature, °C (``check`` from 0.1.0 on).
    """

    par: float = 8.5
    spec_coef: float = 1.0
    spectrum: tuple[int, ...] = (12, 30, 33, 50, 70, 72, 63, 24, 1, 21)
    mlx: tuple[tuple[float, float], ...] = ()
    mlx_ms: int = 22
    baseline: tuple[int, ...] = (80, 3267, 65568, 65472, 710, 64)
    adpd_version: int = 2
    failed_chips: tuple[str, ...] = ()
    esp32_temp_c: float = 31.5

    def __post_init__(self) -> None:
        if len(self.spectrum) != 10 or len(self.baseline) != 6:
            raise ValueError("spectrum takes 10 channel counts and baseline 6 offsets")
        unknown = set(self.failed_chips) - set(_CHIPS)
        if unknown:
            raise ValueError(f"failed_chips: unknown chips {sorted(unknown)}; use {list(_CHIPS)}")


@dataclass
class AmbitRunRecord:
    """What the simulated sensor really did in one run.

    Parameters
    ----------
    segments : list of tuple of int
        The protocol segments the sensor ran.
    values : dict of str to list of int
        The raw values it sent, per channel.
    corrupted : bool
        Whether a fault corrupted the answer.
    start_time : float
        Clock time the run started, seconds.
    """

    segments: list[tuple[int, ...]]
    values: dict[str, list[int]]
    corrupted: bool = False
    start_time: float = 0.0


@dataclass
class _Seg:
    type: int
    farred: int
    n: int
    f: int
    actinic: int
    sub: int


class FakeAmbit(FirmwareSim):
    """The Ambit console on a simulated leaf.

    Parameters
    ----------
    physiology : dict, optional
        A leaf from :func:`leafprobe.sim.physiology.sample_leaf_physiology`; default one drawn
        with ``seed`` (``dark-acclimated``).
    seed : int
        Seed of the leaf and of the sensor noise.
    calibration : (tuple of int, tuple of float)
        True LED table (bytes, µmol m⁻² s⁻¹), linear in between; default (4, 255) -> (10, 5100).
    tick_factor : float
        Sample period factor of this device.
    name, firmware, device_id : str
        Identity strings; the name may hold spaces. ``firmware`` below ``0.1.0`` selects the older
        console generation (see the module docstring).
    rest_s : float
        Light history is forgotten after this long without a run (the leaf re-acclimates).
    model : {"physiology", "simple"}
        ``physiology``: the Kitajima-Butler leaf of :func:`leafprobe.sim.leaf_model.simulate_trace`
        (when importable); ``simple``: a cheap saturating response, for protocol-level tests.
    readings : AmbitReadings, optional
        What the chips read outside runs (default: :class:`AmbitReadings` with noisy temperatures).
    clock : Clock, optional
        Time base (default: virtual time).
    faults : FaultConfig, optional
        Fault injection.
    """

    kind = "ambit"

    def __init__(
        self,
        *,
        physiology: dict | None = None,
        seed: int = 0,
        calibration: tuple[tuple[int, ...], tuple[float, ...]] = ((4, 255), (10.0, 5100.0)),
        tick_factor: float = 0.854,
        name: str = "ambit-sim",
        firmware: str = "1.4.0-sim",
        device_id: str = "AA:BB:CC:DD:EE:FF",
        rest_s: float = 300.0,
        model: str = "physiology",
        readings: AmbitReadings | None = None,
        clock: Clock | None = None,
        faults: FaultConfig | None = None,
    ) -> None:
        super().__init__(clock=clock, faults=faults, eol=b"\r\n")
        self._rng = np.random.default_rng(seed)
        if physiology is None:
            physiology = self._default_physiology()
        self.physiology = physiology
        self.calibration = (tuple(calibration[0]), tuple(float(v) for v in calibration[1]))
        self.tick_factor = float(tick_factor)
        self.name, self.firmware, self.device_id = name, firmware, device_id
        #: The older console generation (no ``FW:`` token, no JSON envelope).
        self.legacy = _legacy_version(firmware)
        self.readings = readings or AmbitReadings()
        self._mlx_index = 0
        #: Every command received that would write calibration/NVS on a real sensor.
        self.nvs_writes: list[str] = []
        self.rest_s = rest_s
        if model not in ("physiology", "simple"):
            raise ValueError(f"model must be 'physiology' or 'simple', got {model!r}")
        self.model = model
        self._history: list[tuple[int, int, float]] = []  # (points, freq, umol) of past segments
        self._last_end: float | None = None
        self._current: list[AmbitRunRecord] = []
        #: Every run executed, in order.
        self.runs: list[AmbitRunRecord] = []

    def _default_physiology(self) -> dict | None:
        try:
            from leafprobe.sim.physiology import sample_leaf_physiology
        except ImportError:
            return None
        return sample_leaf_physiology("dark-acclimated", self._rng)

    # ---------------------------------------------------------------------------------- boot
    def on_boot(self, *, power_up: bool) -> None:
        """The boot dump of the transcript, shortened: ROM banner, ``BOOT``, the ADPD, the build, the version."""
        self.emit("ESP-ROM:esp32c3-api1-20210207")
        self.emit("BOOT")
        self.emit(str(int(self.clock.time() * 1e6) % 1_000_000 + 250_000))
        self.emit(f"ADPD Found, chip version: {self.readings.adpd_version}")
        self.emit("FW: MAC:" + self.device_id.replace(":", "").lower() + "\tSize:539168\tDate:Mar  5 2026")
        self.emit(f"FW: {self.firmware}")

    def hello_line(self) -> str:
        """The answer to ``hello`` in this firmware generation."""
        if self.legacy:
            return f"NEW {self.name} Ready"
        return f"NEW {self.name} Ready FW:{self.firmware}"

    def inject(self, event: str) -> None:
        super().inject("reset" if event == "alarm" else event)

    def on_corrupted_output(self) -> None:
        for record in self._current:
            record.corrupted = True

    # ------------------------------------------------------------------------------- commands
    def handle_line(self, line: str) -> None:
        text = line.strip()
        if text.startswith("{") or text.startswith("["):
            if not self.legacy:  # 0.0.x: no JSON envelope, a non-alphanumeric command is dropped
                self._json(text)
            return
        if not text or not text[0].isalnum():
            return  # the dispatcher ignores an empty or non-alphanumeric command quietly
        token = text.split(":", 1)[0].split(",", 1)[0].strip()
        args = text[len(token):].lstrip(":,").split(",") if len(text) > len(token) else []
        if token == "hello":
            self.emit(self.hello_line())
        elif token == "temp":
            leaf, amb = self._mlx()
            self.emit(f"{leaf:.4f}\t{amb:.4f}\t{leaf:.4f}")
        elif token == "check":
            self._check()
        elif token in ("get_par", "PAR"):
            r = self.readings
            self.emit(f"{r.par * (r.spec_coef if token == 'PAR' else 1.0):.2f}")
            self.emit(",".join(str(v) for v in r.spectrum))
        elif token == "baseline":
            self.emit(",".join(str(v) for v in self.readings.baseline))
            if args and args[0].strip() == "1":
                self.nvs_writes.append(text)
                self.emit("Baseline saved and verified")
        elif token in NVS_COMMANDS:
            self.nvs_writes.append(text)
            if token == "clean_nvs":
                self.emit("NVS cleaned")
        elif token in ("arrun", "arrun2", "arrun1"):
            segs = self._parse_run(text)
            if segs is None:
                self.emit("bad_arrun")
                return
            record = self._execute(segs)
            self._current = [record]
            if token == "arrun1":
                self._emit_plotting(record)
            else:
                self._emit_blocks(record)
            self._current = []
        else:
            self.emit("BAD COMMAND")

    def _parse_run(self, text: str) -> list[_Seg] | None:
        fields = text.strip().rstrip(",").split(",")
        try:
            values = [int(v) for v in fields[1:]]
        except ValueError:
            return None
        if len(values) < 2:
            return None
        n, data = values[0], values[2:]
        if not 1 <= n <= _MAX_SEGMENTS or len(data) != 8 * n or any(not 0 <= v <= 255 for v in data):
            return None
        segs = []
        for i in range(n):
            b = data[8 * i : 8 * i + 8]
            seg = _Seg(b[0], b[1], 256 * b[2] + b[3], 256 * b[4] + b[5], b[6], b[7])
            if seg.type not in (0, 1, 2) or seg.n < 1 or seg.f < 1 or seg.sub not in (0, 1, 2):
                return None
            segs.append(seg)
        if sum(s.n for s in segs if s.type != 0) > _MAX_POINTS:
            return None
        return segs

    # ---------------------------------------------------------------------------- simulation
    def _umol(self, byte: int) -> float:
        if byte <= 3:
            return 0.0
        return float(np.interp(byte, self.calibration[0], self.calibration[1]))

    def _temperatures(self) -> tuple[float, float]:
        return 24.0 + 0.2 * float(self._rng.standard_normal()), 22.5 + 0.1 * float(self._rng.standard_normal())

    def _mlx(self) -> tuple[float, float]:
        """One MLX90632 measurement (object, ambient), °C."""
        series = self.readings.mlx
        if not series:
            return self._temperatures()
        value = series[min(self._mlx_index, len(series) - 1)]
        self._mlx_index += 1
        return float(value[0]), float(value[1])

    def _check(self) -> None:
        """The ``check`` self-test of the chips, in this generation's shape."""
        r = self.readings
        ok = {chip: chip not in r.failed_chips for chip in _CHIPS}
        sep = "\t" if self.legacy else "\t\t"
        adpd = f"ADPD Found, chip version: {r.adpd_version}" if ok["ADPD"] else "ADPD Not Found"
        self.emit(f"Checking ADPD{sep}{adpd}")
        spec = "Success" if ok["AS7341"] else "Failed"
        if self.legacy or not ok["AS7341"]:
            self.emit(f"Checking AS7341{sep}{spec}")
        else:
            self.emit(f"Checking AS7341{sep}{spec}\t" + ",".join(str(v) for v in r.spectrum[:8]))
        obj, amb = self._mlx()
        mlx = "Success" if ok["MLX90632"] else "Failed"
        if self.legacy:
            self.emit(f"Checking MLX90632\t{mlx}\t{r.mlx_ms}\t{obj:.6f}")
            return
        self.emit(f"Checking MLX90632\t{mlx}\t{r.mlx_ms}\t{obj:.2f}\t{amb:.2f}")
        self.emit(f"ESP32Temp\t\t{r.esp32_temp_c:.2f}")
        self.emit("ADPD_readings:")
        for i in range(8):
            dark = int(r.baseline[i % 6]) % 1000 if ok["ADPD"] else 0
            self.emit(f"{i + 1}:[{dark},{dark + (400 if i in (0, 1) else 5)},{dark}]")

    def _simulate(self, segs: list[_Seg]) -> tuple[np.ndarray, np.ndarray]:
        """Signal and reference counts of every point of ``segs`` (with the light history)."""
        now = self.clock.time()
        if self._last_end is None or now - self._last_end > self.rest_s or sum(h[0] for h in self._history) > 4000:
            self._history = []
        elif now - self._last_end > 0.5:
            self._history.append((max(1, int(round((now - self._last_end) / self.tick_factor))), 1, 0.0))
        new = [(s.n, s.f, self._umol(s.actinic)) for s in segs]
        total_new = sum(n for n, _, _ in new)
        try:
            from leafprobe.fluorescence import FluorescenceProtocol, Phase
            from leafprobe.sim.leaf_model import simulate_trace
        except ImportError:
            simulate_trace = None
        if simulate_trace is not None and self.physiology is not None and self.model == "physiology":
            phases = []
            for i, (n, f, umol) in enumerate(self._history + new):
                kind = "dark" if umol < 1.0 else "actinic"
                phases.append(Phase(f"s{i}", kind, n * self.tick_factor / f, umol if kind != "dark" else 0.0, float(f)))
            trace = simulate_trace(self.physiology, FluorescenceProtocol("ambit-run", tuple(phases)), rng=self._rng)
            sig = np.asarray(trace.fluorescence)[-total_new:]
            ref = trace.extra.get("fluo_630_ref")
            ref = np.asarray(ref)[-total_new:] if ref is not None else None
        else:  # a simple model: Fo in the dark, rising towards Fm with the light
            act = np.concatenate([np.full(n, u) for n, _, u in new])
            sig = 6000.0 + 9000.0 * act / (act + 500.0) + self._rng.normal(0, 30, total_new)
            ref = None
        if ref is None:
            ref = 20000.0 + self._rng.normal(0, 20, total_new)
        self._history += new
        return np.clip(np.rint(sig), 0, 65535).astype(int), np.clip(np.rint(ref), 0, 65535).astype(int)

    def _execute(self, segs: list[_Seg]) -> AmbitRunRecord:
        start = self.clock.time()
        active = [s for s in segs if s.type != 0]
        sig, ref = self._simulate(active)
        timing, sun, leaf, s730, r730 = [], [], [], [], []
        t = 0.0
        for s in active:
            period = self.tick_factor / s.f
            times = t + period * np.arange(s.n)
            timing += [int(round(v * 1e6)) for v in times]
            t += s.n * period
            amb = 120 + self._rng.normal(0, 3, s.n)
            lf = 80 + self._rng.normal(0, 3, s.n)
            if s.sub == 1:
                sun += [int(round(v)) for v in amb]
                leaf += [int(round(v)) for v in lf]
            elif s.sub == 2:
                sun += [int(round(amb[i : i + 8].mean())) for i in range(0, s.n, 8)]
                leaf += [int(round(lf[i : i + 8].mean())) for i in range(0, s.n, 8)]
            if s.type == 1:
                s730 += [int(v) for v in np.rint(30000 + self._rng.normal(0, 40, s.n))]
                r730 += [int(v) for v in np.rint(25000 + self._rng.normal(0, 40, s.n))]
        self.clock.sleep(t)  # the run takes its time
        self._last_end = self.clock.time()
        leaf_t, amb_t = self._temperatures()
        values = {
            "env": [int(round(leaf_t * 100)), int(round(amb_t * 100))],
            "s_630": [int(v) for v in sig],
            "r_630": [int(v) for v in ref],
            "sun": sun,
            "leaf": leaf,
            "s_730": s730,
            "r_730": r730,
            "timing": timing,
        }
        record = AmbitRunRecord([(s.type, s.farred, s.n >> 8, s.n & 255, s.f >> 8, s.f & 255, s.actinic, s.sub) for s in segs], values, start_time=start)
        self.runs.append(record)
        return record

    # -------------------------------------------------------------------------------- output
    def _emit_blocks(self, record: AmbitRunRecord) -> None:
        for tag in ("env", "s_630", "r_630", "sun", "leaf", "s_730", "r_730", "timing"):
            vals = record.values[tag]
            self.emit(f"Data:{tag},Length:{len(vals)}\t" + "".join(f"{v}," for v in vals))
        self.emit("Data sent")

    def _emit_plotting(self, record: AmbitRunRecord) -> None:
        v = record.values
        leaf_t = v["env"][0] / 100
        for i, (s, r) in enumerate(zip(v["s_630"], v["r_630"])):
            sun = v["sun"][i] if i < len(v["sun"]) else 0
            lf = v["leaf"][i] if i < len(v["leaf"]) else 0
            self.emit(f"T:{leaf_t:.2f},F:{s / r if r else 0:.4f},S:{s},R:{r},Sun:{sun},L:{lf}")
        self.emit("Done")

    def _trace3(self, record: AmbitRunRecord) -> dict:
        v = record.values
        t = [round(x / 1e6, 4) for x in v["timing"]]
        segs = [{"pulses": 256 * b[2] + b[3], "freq": 256 * b[4] + b[5], "actinic": b[6]} for b in record.segments if b[0] != 0]
        series = {
            "fluo_630_signal": {"u": "count", "t": t, "v": v["s_630"]},
            "fluo_630_ref": {"u": "count", "t": t, "v": v["r_630"]},
            "leaf_temp": {"u": "Cel", "t": [0.0], "v": [v["env"][0] / 100]},
        }
        if len(v["sun"]) == len(t):
            series["ambient_sun_vis"] = {"u": "count", "t": t, "v": v["sun"]}
            series["ambient_leaf_ir"] = {"u": "count", "t": t, "v": v["leaf"]}
        if v["s_730"]:
            series["refl_730_signal"] = {"u": "count", "v": v["s_730"]}
            series["refl_730_ref"] = {"u": "count", "v": v["r_730"]}
        return {
            "schema": "ambit.trace/3",
            "sensor_id": self.device_id,
            "device": self.name,
            "time": {"duration_ms": int(round(1000 * (t[-1] if t else 0.0)))},
            "protocol": {"segments": segs, "cal_version": "00000000", "tick_factor": self.tick_factor,
                         "gains": [1, 5, 5, 1, 5, 5]},
            "series": series,
        }

    def _json(self, text: str) -> None:
        if len(text) >= _JSON_RX:
            self.emit(json.dumps({"error": "rx_overflow"}))
            return
        try:
            req = json.loads(text)
        except ValueError:
            self.emit(json.dumps({"error": "json_parse"}))
            return
        if isinstance(req, dict) and req.get("command") == "INFO":
            self.emit(json.dumps({"status": "success", "data": {
                "device_name": self.name, "device_type": "ambit", "device_id": self.device_id,
                "firmware_version": self.firmware}}, separators=(",", ":")))
            return
        if isinstance(req, dict) and "_protocol_set_" in req:
            entries = req["_protocol_set_"]
        elif isinstance(req, list):
            entries = req[0].get("set", req) if req and isinstance(req[0], dict) and "set" in req[0] else req
        else:
            self.emit(json.dumps({"error": "unknown_command"}))
            return
        runs = []
        for entry in entries if isinstance(entries, list) else []:
            label = entry.get("label", "") if isinstance(entry, dict) else ""
            repeats = entry.get("protocol_repeats", 1) if isinstance(entry, dict) else 1
            segs = self._parse_run(label) if label.split(",", 1)[0] == "arrun" else None
            if segs is None or not isinstance(repeats, int) or repeats < 1:
                self.emit(json.dumps({"error": "bad_arrun"}))
                return
            runs += [segs] * repeats
        if not runs:
            self.emit(json.dumps({"error": "bad_arrun"}))
            return
        records = [self._execute(segs) for segs in runs]
        self._current = records
        body = {"device_name": "Ambit", "device_version": "1", "device_battery": 0, "device_firmware": self.firmware,
                "sample": [{"protocol_id": "NaN", "set": [self._trace3(r) for r in records]}]}
        self.emit(json.dumps(body, separators=(",", ":")) + FRAME_TOKEN)
        self._current = []

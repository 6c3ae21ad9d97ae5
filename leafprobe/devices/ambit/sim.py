"""Simulated fluorescence sensor backend: measures the leaf of the digital twin that the sensor faces.

On ``run(protocol)`` the sensor's ray (``HeadKinematics.sensor_ray`` at the twin's current CNC
position and gimbal angles) is cast into the plant; the leaf it hits, the aperture-to-leaf gap,
the angle to the leaf's normal and the point's leaf-local coordinates go to
:func:`leafprobe.sim.leaf_model.simulate_trace` with that leaf's ground-truth physiology. A sensor
facing no leaf (the stem, the pot, or nothing within 1 m) records the measuring light's
background only: a trace the analysis flags as low signal. The protocol's duration passes on the
twin's clock.

Ambient light: ``ambient_umol`` (``[rig.ambit] ambient_umol``, 0 in the closed rig) is greenhouse
light reaching the leaf around the sensor in every phase, also in the "dark" ones. The sensor's
ambient channels are read as the Ambit's are: the trace carries ``ambient_par_umol`` (PAR at the
leaf) and ``ambient_sun_vis`` (photodiode counts) per sample, and the analysis flags a dark phase
with ambient light (``ambient_light:<phase>``).
"""

from __future__ import annotations

import logging

import numpy as np

from leafprobe.devices._base import require_connected
from leafprobe.devices.ambit.base import FluorometerBackend
from leafprobe.devices.ambit._segments import encode_protocol

logger = logging.getLogger(__name__)

__all__ = ["SimFluorometer"]

#: Gap (metres) assumed when the sensor faces no leaf: far enough for the gain to vanish.
_NO_LEAF_GAP_M = 0.05


class SimFluorometer(FluorometerBackend):
    """Fluorometer backend over a :class:`~leafprobe.sim.twin.DigitalTwin`.

    Parameters
    ----------
    twin : DigitalTwin
        The plant (with per-leaf physiology) and the robot state.
    seed : int
        Seed of the sensor noise (each run draws from one seeded stream).
    name : str
    ambient_umol : float
        Ambient light at the leaf, µmol m⁻² s⁻¹ (≥ 0).
    """

    def __init__(self, twin, *, seed: int = 0, name: str = "sim-ambit", ambient_umol: float = 0.0) -> None:
        super().__init__(name)
        if not ambient_umol >= 0:
            raise ValueError(f"ambient_umol must be >= 0 umol m-2 s-1, got {ambient_umol}")
        self.ambient_umol = float(ambient_umol)
        self.twin = twin
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
        #: What the sensor faced on the last run (``SensorHit`` or None).
        self.last_hit = None

    @classmethod
    def from_config(cls, backend_config, rig_config, *, twin) -> "SimFluorometer":
        """Build from the rig configuration (``[rig.ambit] backend = "sim"``, ``ambient_umol``)."""
        return cls(twin, ambient_umol=getattr(backend_config, "ambient_umol", 0.0))

    def _connect(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def check(self, protocol) -> None:
        """The real sensor's limits: the protocol must encode into Ambit runs (segments of at most
        1999 points, the default actinic calibration); raises ProtocolError otherwise."""
        encode_protocol(protocol)

    @require_connected
    def identify(self) -> str:
        return "leafprobe simulated Ambit (Kitajima-Butler leaf model)"

    @require_connected
    def run(self, protocol):
        """Measure now with ``protocol``; returns a :class:`~leafprobe.fluorescence.Trace`."""
        from leafprobe.sim.leaf_model import simulate_trace
        from leafprobe.sim.physiology import sample_leaf_physiology

        hit = self.twin.sensor_target()
        self.last_hit = hit
        leaves = {leaf.id: leaf for leaf in self.twin.plant.leaves}
        if hit is not None and hit.leaf_id in leaves:
            physiology = leaves[hit.leaf_id].physiology
            gap, angle, location = hit.gap_m, hit.angle_rad, hit.location
        else:  # background only: any physiology, gain ~ 0 at this distance
            physiology = sample_leaf_physiology("dark-acclimated", np.random.default_rng(0))
            gap, angle, location = _NO_LEAF_GAP_M, 0.0, None
        trace = simulate_trace(physiology, protocol, gap_m=gap, angle_rad=angle, location=location, rng=self._rng,
                               ambient_umol=self.ambient_umol)
        self.twin.clock.sleep(protocol.duration_s)
        leaf_id = hit.leaf_id if hit is not None else None
        return trace.with_metadata(device=self.identify(), sim_leaf_id=leaf_id,
                                   sim_gap_mm=round(gap * 1000.0, 3))

"""The fluorometer backend behind an RCOM node (the Pi Zero node serves it under topic ``gimbal``).

``fluo:run-protocol`` carries :meth:`FluorescenceProtocol.to_dict` and answers the trace as a
JSON object (:meth:`Trace.to_dict`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from leafprobe.devices._base import require_connected
from leafprobe.devices.ambit.base import FluorometerBackend
from leafprobe.rcom import methods as M
from leafprobe.devices._rcom import RcomDevice
from leafprobe.devices.ambit.serial import AmbitSelfTest

if TYPE_CHECKING:
    from leafprobe.config import RcomBackend, RigConfig
    from leafprobe.fluorescence import FluorescenceProtocol, Trace

__all__ = ["RcomFluorometer"]


class RcomFluorometer(RcomDevice, FluorometerBackend):
    """Fluorometer backend over RCOM (the node's own frontend checks the sample limit).

    Parameters
    ----------
    topic, registry, timeout_s
        Where the node is (see :class:`~leafprobe.config.RcomBackend`).
    name : str
        Device name in messages and logs.
    """

    def __init__(self, *, topic: str = "gimbal", registry: str = "127.0.0.1:10101", timeout_s: float = 10.0,
                 name: str = "rcom-fluorometer") -> None:
        super().__init__(topic=topic, registry=registry, timeout_s=timeout_s, name=name)

    @classmethod
    def from_config(cls, backend_config: "RcomBackend", rig_config: "RigConfig") -> "RcomFluorometer":
        """Build from the rig configuration (``[rig.ambit] backend = "rcom"``)."""
        return cls(topic=backend_config.topic, registry=backend_config.registry,
                   timeout_s=backend_config.timeout_s).with_token_file(rig_config.rcom.token_file)

    @require_connected
    def identify(self) -> str:
        """The sensor's identification string, as the node reads it."""
        return str(self._call(M.FLUO_IDENTIFY)["id"])

    @require_connected
    def self_test(self) -> "AmbitSelfTest | None":
        """The node's sensor's own chip check (``fluo:self-test``); None when its sensor has none."""
        answer = self._call(M.FLUO_SELF_TEST, timeout_s=max(self.timeout_s, 30.0))
        return AmbitSelfTest.from_dict(answer["result"]) if answer.get("supported") else None

    @require_connected
    def read_dark_baseline(self) -> "dict[str, int] | None":
        """The node's sensor's dark offsets (``fluo:dark-baseline``); None when its sensor has none."""
        answer = self._call(M.FLUO_DARK_BASELINE, timeout_s=max(self.timeout_s, 30.0))
        return {str(k): int(v) for k, v in answer["offsets"].items()} if answer.get("supported") else None

    @require_connected
    def run(self, protocol: "FluorescenceProtocol") -> "Trace":
        """Run ``protocol`` on the node's sensor and return the trace.

        The call's timeout is the protocol's duration times 1.5 plus 30 s.
        """
        from leafprobe.fluorescence import Trace

        timeout = max(self.timeout_s, 1.5 * float(protocol.duration_s) + 30.0)
        result = self._call(M.FLUO_RUN_PROTOCOL, {"protocol": protocol.to_dict()}, timeout_s=timeout)
        return Trace.from_dict(result)

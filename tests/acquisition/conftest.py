"""Set-up shared by the probe tests: one small planned twin scan per session, a fresh copy of it
per test, and the simulated rig of a scan's plant (optionally with a sensor that loses its link)."""

from __future__ import annotations

import shutil

import pytest

from leafprobe.config import Config
from leafprobe.devices.ambit.frontend import Fluorometer
from leafprobe.devices.ambit.sim import SimFluorometer
from leafprobe.devices.factory import SimPlant, open_rig
from leafprobe.errors import DeviceError
from leafprobe.planning import plan
from leafprobe.store import open_scan
from leafprobe.testing import make_test_scan

#: Quarter-resolution camera (410 x 308), so that the leaf photos render fast.
QUARTER_INTRINSICS = {"width": 410, "height": 308, "fx": 325.0, "fy": 325.0, "cx": 204.625, "cy": 153.625}


class FailingSensor(SimFluorometer):
    """The simulated sensor, losing its connection at its ``fail_at``-th run."""

    def __init__(self, twin, fail_at: int):
        super().__init__(twin)
        self.fail_at, self.runs = fail_at, 0

    def run(self, protocol):
        self.runs += 1
        if self.runs == self.fail_at:
            raise DeviceError("sensor disconnected")
        return super().run(protocol)


@pytest.fixture(scope="session")
def planned_scan(tmp_path_factory):
    """A small simulated scan (pilea 0, 8 views at quarter resolution) planned from its ground truth."""
    cfg = Config.model_validate({"rig": {"intrinsics": QUARTER_INTRINSICS}})
    path = make_test_scan(tmp_path_factory.mktemp("probe"), "pilea", 0, views=8, scale=0.25)
    plan(open_scan(path), cfg, leaves_from="ground_truth")
    return path


@pytest.fixture
def scan(planned_scan, tmp_path):
    """A copy of :func:`planned_scan` the test may change."""
    shutil.copytree(planned_scan.parent, tmp_path / "db")
    return open_scan(tmp_path / "db" / planned_scan.name)


@pytest.fixture
def twin_rig():
    """``twin_rig(scan, config, fail_at=None)``: the simulated rig of the scan's plant, not connected;
    with ``fail_at`` its sensor loses its link at that run (a :class:`FailingSensor`)."""

    def make(scan, config: Config, *, fail_at: int | None = None):
        p = scan.get_metadata("leafprobe")["plant"]
        rig = open_rig(config, plant=SimPlant(p["kind"], seed=p["seed"], leaves=p["leaves"]))
        if fail_at is not None:
            rig.ambit = Fluorometer(FailingSensor(rig.twin, fail_at=fail_at))
        return rig

    return make

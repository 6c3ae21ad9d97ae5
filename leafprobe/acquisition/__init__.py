"""Acquisition sequences on the rig: the scan (views around the plant) and the probe (leaf
measurements).

``run_scan`` (``_scan.py``) takes the ~80 views of ``leafprobe scan``; ``probe`` (``_probe.py``)
executes a measurement plan.
"""

from __future__ import annotations

from leafprobe.acquisition._probe import AdaptivePolicy, ProbeResult, location_offsets, probe, run_probe
from leafprobe.acquisition._rigcheck import RigCheckReport, check_rig, run_rig_check
from leafprobe.acquisition._scan import ScanResult, acquire_scan, carving_workspace, run_scan, scan_views

__all__ = [
    "run_scan",
    "acquire_scan",
    "scan_views",
    "carving_workspace",
    "ScanResult",
    "probe",
    "run_probe",
    "location_offsets",
    "ProbeResult",
    "AdaptivePolicy",
    "check_rig",
    "run_rig_check",
    "RigCheckReport",
]

"""``cnc-get-position`` round trip over RCOM on loopback: p50 and p99 (ms).

Starts a registry and a CNC node (``leafprobe node cnc --device sim``) as subprocesses on
127.0.0.1, looks the node up through the registry, then times ``--calls`` synchronous calls
(``RcomClient.call``, i.e. the path every RCOM device backend takes) after ``--warmup`` untimed
ones; also through the device backend (``RcomCNC.get_position``), and with the node's server in
the benchmark's own process (same wire, no process boundary) for comparison.

Usage: ``python benchmarks/run.py rcom [--calls 2000] [--warmup 200] --json``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _stats(samples_s: list[float]) -> dict:
    ms = np.asarray(samples_s) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "max_ms": float(ms.max()),
        "calls_per_s": float(len(ms) / (ms.sum() / 1e3)),
    }


def run(args: list[str]) -> dict:
    parser = argparse.ArgumentParser(prog="bench_rcom")
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    opts = parser.parse_args(args)

    from leafprobe.config import RcomBackend, RigConfig
    from leafprobe.devices.cnc.rcom import RcomCNC
    from leafprobe.rcom import RcomClient
    from leafprobe.rcom._process import start_nodes

    t0 = time.perf_counter()
    with start_nodes(cnc=("--device", "sim"), gimbal=None, timeout_s=120) as nodes:
        startup_s = time.perf_counter() - t0
        with RcomClient(topic="cnc", registry=nodes.registry, timeout_s=5) as client:
            client.call("cnc-homing")
            for _ in range(opts.warmup):
                client.call("cnc-get-position")
            samples = []
            for _ in range(opts.calls):
                t = time.perf_counter()
                client.call("cnc-get-position")
                samples.append(time.perf_counter() - t)
        cnc = RcomCNC.from_config(RcomBackend(topic="cnc", registry=nodes.registry), RigConfig())
        with cnc:
            for _ in range(opts.warmup):
                cnc.get_position()
            backend = []
            for _ in range(opts.calls):
                t = time.perf_counter()
                cnc.get_position()
                backend.append(time.perf_counter() - t)
    # the same round trip with the node in this process (its threads): no process boundary
    from leafprobe.devices.cnc.sim import SimCNC
    from leafprobe.geometry import Workspace
    from leafprobe.rcom import RcomServer
    from leafprobe.rcom.nodes import DeviceGuard, cnc_methods

    guard = DeviceGuard("cnc", lambda: SimCNC())
    guard.open()
    with RcomServer(cnc_methods(guard, workspace=Workspace(), max_speed_m_s=0.1), name="cnc") as server:
        with RcomClient(server.address, timeout_s=5) as client:
            for _ in range(opts.warmup):
                client.call("cnc-get-position")
            inproc = []
            for _ in range(opts.calls):
                t = time.perf_counter()
                client.call("cnc-get-position")
                inproc.append(time.perf_counter() - t)
    guard.close()
    return {
        "method": "cnc-get-position",
        "transport": "ws loopback, separate processes",
        "calls": opts.calls,
        "client": _stats(samples),
        "backend_RcomCNC": _stats(backend),
        "node_in_process": _stats(inproc),
        "node_startup_s": startup_s,
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(sys.argv[1:]), indent=2))

"""The simulated robot as RCOM subprocesses, shared by the end-to-end, wire-format and serial tests.

All nodes start in parallel (start-up dominates these tests): the registry, the CNC node and the
gimbal node on the digital twin, and a second CNC node (topic ``grbl``) in front of a serial URL
``socket://127.0.0.1:GRBL_PORT`` where nothing listens yet: it starts with its device lost, and
``test_rcom_serial_node.py`` brings the fake grbl up on that port; likewise a gimbal node (topic
``feather``) in front of the fake Feather M0 gimbal firmware.
"""

from __future__ import annotations

import pytest

from leafprobe.rcom._process import free_port, start_nodes

#: Picture scale of the simulated camera in these tests (1640 x 1232 -> 164 x 123).
IMAGE_SCALE = 0.1


@pytest.fixture(scope="session")
def grbl_port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def feather_port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def robot_nodes(grbl_port, feather_port):
    """Registry + CNC node + gimbal node (``--device sim``) + grbl CNC node, on 127.0.0.1."""
    with start_nodes(cnc=("--device", "sim"),
                     gimbal=("--device", "sim", "--image-scale", str(IMAGE_SCALE)),
                     extra={"grbl": ("cnc", ("--device", f"socket://127.0.0.1:{grbl_port}", "--topic", "grbl")),
                            "feather": ("gimbal", ("--device", f"socket://127.0.0.1:{feather_port}", "--camera",
                                                   "none", "--fluorometer", "none", "--topic", "feather"))},
                     timeout_s=120) as nodes:
        yield nodes

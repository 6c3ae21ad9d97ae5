"""leafprobe.testing.make_test_scan and the shared ``sim_scan`` fixture."""

from __future__ import annotations

import numpy as np
from PIL import Image

from leafprobe.config import IntrinsicsConfig
from leafprobe.artifacts import read_true_leaves
from leafprobe.sim.render import decode_leaf_id_png
from leafprobe.store import GROUND_TRUTH, IMAGES, open_scan


def test_sim_scan_fixture(sim_scan):
    scan = open_scan(sim_scan)
    images = scan.get_fileset(IMAGES)
    assert len(images.list_files()) == 80
    md = scan.get_metadata("leafprobe")
    half = IntrinsicsConfig().to_intrinsics().scaled(0.5)
    assert md["intrinsics"] == half.to_colmap()
    assert md["plant"] == {"kind": "pilea", "seed": 0, "leaves": 9}
    assert [r["views"] for r in md["scan_path"]["rings"]] == [40, 40]
    first = images.get_files()[0]
    with Image.open(first.path) as im:
        assert im.size == (820, 616)
    gt = scan.get_fileset(GROUND_TRUTH)
    leaves = read_true_leaves(gt.get_file("leaves")).leaves
    assert [leaf.id for leaf in leaves] == list(range(9))
    # every leaf is seen in some view of the scan
    seen = set()
    for i in range(0, 80, 8):
        ids = decode_leaf_id_png(gt.get_file(f"{i:05d}_leafid").read_raw())
        seen |= set(np.unique(ids[ids >= 0]).tolist())
    assert seen == set(range(9))

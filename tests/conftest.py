"""Shared fixtures. Paths to the read-only shared data live here."""

from __future__ import annotations

from pathlib import Path

import os

import pytest
from hypothesis import settings

# Tests are deterministic: hypothesis draws the same examples on every run and keeps no example
# database between runs. A counter-example it finds becomes an explicit ``@example``.
# ``HYPOTHESIS_PROFILE=explore`` searches afresh (random seeds) when hunting for new bugs.
settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder holding every real data set (``../shared/data`` here; read-only: copy before
    writing). Tests that need it are skipped, naming the fetch command, where it is missing."""
    from leafprobe import datasets

    root = datasets.locate_root()
    if root is None:
        pytest.skip(datasets.missing_message())
    return root


@pytest.fixture(scope="session")
def sim_scan(tmp_path_factory) -> Path:
    """A simulated pilea scan (seed 0, 80 views at half resolution, 820 x 616), made once per
    session. READ-ONLY: copy it (``shutil.copytree``) before writing into it."""
    from leafprobe.testing import make_test_scan

    return make_test_scan(tmp_path_factory.mktemp("sim_scan"), "pilea", 0, scale=0.5)


@pytest.fixture(scope="session")
def real_plant_subset(tmp_path_factory, shared_data) -> Path:
    """A database holding 20 consecutive views (120 degrees of the circle) of romi-real_plant.

    Returns the scan folder ``DB/real_plant_20``; read-only for tests (copy it to modify).
    """
    import json
    import shutil

    src = shared_data / "romi-real_plant"
    db = tmp_path_factory.mktemp("colmap_db")
    (db / "romidb").touch()
    scan = db / "real_plant_20"
    files = json.loads((src / "files.json").read_text())
    images = next(fs for fs in files["filesets"] if fs["id"] == "images")
    images["files"] = images["files"][:20]
    (scan / "images").mkdir(parents=True)
    (scan / "metadata" / "images").mkdir(parents=True)
    for f in images["files"]:
        shutil.copyfile(src / "images" / f["file"], scan / "images" / f["file"])
        shutil.copyfile(src / "metadata" / "images" / f"{f['id']}.json", scan / "metadata" / "images" / f"{f['id']}.json")
    shutil.copyfile(src / "metadata" / "images.json", scan / "metadata" / "images.json")
    (scan / "files.json").write_text(json.dumps({"filesets": [images]}))
    return scan


@pytest.fixture(scope="session")
def colmap_subset_workdir(tmp_path_factory) -> Path:
    """A COLMAP work folder shared by the tests of one session (a model is computed once, reused)."""
    return tmp_path_factory.mktemp("colmap_work")


@pytest.fixture(scope="session")
def sim_reconstructed_scan(tmp_path_factory, sim_scan) -> Path:
    """``sim_scan`` copied into a new database and reconstructed (robot poses, 1 mm voxels, default
    ``ReconstructParams``): filesets ``masks``, ``cameras``, ``pointcloud``. Returns the scan
    folder; READ-ONLY: copy it before writing into it. ``summary.json`` beside the database holds
    the runner's summary."""
    import json
    import shutil

    from leafprobe.config import Config, ReconstructParams
    from leafprobe.perception import reconstruct
    from leafprobe.store import open_scan

    db = tmp_path_factory.mktemp("sim_reconstructed")
    (db / "romidb").touch()
    dst = db / sim_scan.name
    shutil.copytree(sim_scan, dst)
    summary = reconstruct(open_scan(dst), Config(reconstruct=ReconstructParams(voxel_mm=1.0)), rig_from="scan").to_dict()
    (db.parent / f"{db.name}-summary.json").write_text(json.dumps(summary))
    return dst


@pytest.fixture(scope="session")
def sim_segmented_scan(tmp_path_factory, sim_reconstructed_scan) -> Path:
    """``sim_reconstructed_scan`` copied into a new database and segmented (default
    ``SegmentParams``): adds fileset ``leaves`` (``leaves.json``, ``segmented.ply``). Returns the
    scan folder; READ-ONLY: copy it before writing into it."""
    import shutil

    from leafprobe.config import Config
    from leafprobe.perception import segment
    from leafprobe.store import open_scan

    db = tmp_path_factory.mktemp("sim_segmented")
    (db / "romidb").touch()
    dst = db / sim_reconstructed_scan.name
    shutil.copytree(sim_reconstructed_scan, dst)
    segment(open_scan(dst), Config())
    return dst

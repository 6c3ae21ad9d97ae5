"""The scan store: plantdb layout, atomic writes, locks, import of the shared scans, errors."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from leafprobe.errors import (
    FilesetMissingError,
    InputDataError,
    ScanExistsError,
    ScanLockedError,
    ScanNotFoundError,
    StoreError,
)
from leafprobe.store import (
    IMAGES,
    MARKER_FILE_NAME,
    Database,
    import_scan,
    open_scan,
    scan_summary,
)

SHARED_SCANS = {
    "chenopodium-20250728": 79,
    "chenopodium-20250729": 79,
    "romi-real_plant": 60,
    "romi-virtual_plant": 18,
}


def _tiny_scan(tmp_path: Path):
    scan = open_scan(tmp_path / "db" / "s1", create=True)
    with scan.write_fileset(IMAGES, metadata={"channels": ["rgb"]}) as w:
        for i in range(3):
            w.write_raw(f"{i:05d}_rgb", bytes([i]) * 10, "jpg",
                        metadata={"approximate_pose": [i, 0, 0, 0, 0], "channel": "rgb"})
    scan.set_metadata({"object": {"species": "pilea"}})
    return scan


def test_layout_on_disk(tmp_path):
    scan = _tiny_scan(tmp_path)
    root = tmp_path / "db"
    assert (root / MARKER_FILE_NAME).is_file()
    files = json.loads((root / "s1" / "files.json").read_text())
    assert files == {"filesets": [{"id": "images", "files": [
        {"id": "00000_rgb", "file": "00000_rgb.jpg"},
        {"id": "00001_rgb", "file": "00001_rgb.jpg"},
        {"id": "00002_rgb", "file": "00002_rgb.jpg"}]}]}
    assert json.loads((root / "s1/metadata/images/00001_rgb.json").read_text())["approximate_pose"] == [1, 0, 0, 0, 0]
    assert json.loads((root / "s1/metadata/images.json").read_text()) == {"channels": ["rgb"]}
    assert json.loads((root / "s1/metadata/metadata.json").read_text()) == {"object": {"species": "pilea"}}
    assert scan.get_fileset(IMAGES).get_file("00002_rgb").read_raw() == b"\x02" * 10
    assert not list((root / "s1").glob(".staging-*"))


def test_plantdb_commons_opens_a_leafprobe_scan(tmp_path):
    _tiny_scan(tmp_path)
    from plantdb.commons.fsdb.core import FSDB

    with contextlib.redirect_stdout(io.StringIO()):  # plantdb prints a default admin password
        db = FSDB(str(tmp_path / "db"), no_auth=True)
        db.connect()
    try:
        assert db.list_scans(owner_only=False) == ["s1"]
        scan = db.get_scan("s1")
        assert scan.list_filesets() == ["images"]
        fs = scan.get_fileset("images")
        assert fs.list_files() == ["00000_rgb", "00001_rgb", "00002_rgb"]
        f = fs.get_file("00001_rgb")
        assert f.get_metadata("approximate_pose") == [1, 0, 0, 0, 0]
        assert f.read_raw() == b"\x01" * 10
        assert scan.get_metadata("object") == {"species": "pilea"}
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            db.disconnect()


def test_failed_fileset_write_changes_nothing(tmp_path):
    scan = _tiny_scan(tmp_path)
    before = (scan.path / "files.json").read_text()
    with pytest.raises(RuntimeError, match="boom"):
        with scan.write_fileset(IMAGES) as w:
            w.write_raw("new", b"x", "jpg")
            raise RuntimeError("boom")
    assert (scan.path / "files.json").read_text() == before
    assert scan.get_fileset(IMAGES).list_files() == ["00000_rgb", "00001_rgb", "00002_rgb"]
    assert not (scan.path / IMAGES / "new.jpg").exists()
    assert not list(scan.path.glob(".staging-*"))


def test_rewriting_a_fileset_replaces_it_whole(tmp_path):
    scan = _tiny_scan(tmp_path)
    with scan.write_fileset(IMAGES) as w:
        w.write_raw("only", b"y", "png", metadata={"k": 1})
    fs = scan.get_fileset(IMAGES)
    assert fs.list_files() == ["only"]
    assert sorted(p.name for p in fs.path.iterdir()) == ["only.png"]
    assert fs.get_file("only").get_metadata() == {"k": 1}
    assert not (scan.path / "metadata" / IMAGES / "00000_rgb.json").exists()


def test_append_file_is_listed_only_when_complete(tmp_path):
    scan = _tiny_scan(tmp_path)
    scan.append_file("measurements", "leaf1_loc0", b"{}", "json", {"leaf_id": 1})
    with pytest.raises(TypeError):
        scan.append_file("measurements", "leaf2_loc0", "not bytes", "json")  # type: ignore[arg-type]
    fs = scan.get_fileset("measurements")
    assert fs.list_files() == ["leaf1_loc0"]
    assert fs.get_file("leaf1_loc0").get_metadata("leaf_id") == 1
    assert not (scan.path / "measurements" / "leaf2_loc0.json").exists()
    assert not list((scan.path / "measurements").glob(".*tmp"))
    # replacing a file keeps one entry
    scan.append_file("measurements", "leaf1_loc0", b'{"v": 2}', "json")
    assert scan.get_fileset("measurements").list_files() == ["leaf1_loc0"]


def test_second_process_writing_the_same_scan_is_refused(tmp_path):
    scan = _tiny_scan(tmp_path)
    holder = textwrap.dedent(f"""
        import sys, time
        from leafprobe.store import open_scan
        scan = open_scan({str(scan.path)!r})
        with scan.lock():
            print("locked", flush=True)
            sys.stdin.readline()
    """)
    proc = subprocess.Popen([sys.executable, "-c", holder], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        other = open_scan(scan.path)
        with pytest.raises(ScanLockedError, match="being written by another process"):
            with other.write_fileset("masks") as w:
                w.write_raw("a", b"1", "png")
        assert not other.has_fileset("masks")
    finally:
        proc.communicate("\n", timeout=20)
    # once released, writing works
    with open_scan(scan.path).write_fileset("masks") as w:
        w.write_raw("a", b"1", "png")


@pytest.mark.parametrize("name", sorted(SHARED_SCANS))
def test_import_shared_scans(shared_data, tmp_path, name):
    scan = import_scan(shared_data / name, tmp_path / "db", name.replace("romi-", ""))
    images = scan.get_fileset(IMAGES).get_files(query={"channel": "rgb"})
    assert len(images) == SHARED_SCANS[name]
    pose = images[0].get_metadata("approximate_pose")
    assert len(pose) == 5 and all(isinstance(v, (int, float)) for v in pose)
    assert images[0].path.is_file()
    summary = scan_summary(scan)
    assert summary["images"] >= SHARED_SCANS[name]
    assert "scan" in summary["stages"]


def test_missing_scan_errors(tmp_path):
    with pytest.raises(ScanNotFoundError, match="database folder"):
        open_scan(tmp_path / "nowhere" / "s")
    Database(tmp_path / "db", create=True)
    with pytest.raises(ScanNotFoundError, match="unknown scan id 'nope'.*leafprobe ls"):
        open_scan(tmp_path / "db" / "nope")
    (tmp_path / "plain").mkdir()
    with pytest.raises(StoreError, match="no 'romidb' marker"):
        Database(tmp_path / "plain")


def test_missing_fileset_names_the_command(tmp_path):
    scan = _tiny_scan(tmp_path)
    with pytest.raises(FilesetMissingError, match=r"has no fileset 'masks'; run `leafprobe reconstruct .*s1` first"):
        scan.get_fileset("masks")


def test_corrupt_scan_index_is_reported(tmp_path):
    scan = _tiny_scan(tmp_path)
    (scan.path / "files.json").write_text("{not json")
    with pytest.raises(StoreError, match="files.json' is corrupt"):
        scan.list_filesets()


def test_existing_scan_and_bad_ids(tmp_path):
    _tiny_scan(tmp_path)
    with pytest.raises(ScanExistsError, match="already exists"):
        open_scan(tmp_path / "db" / "s1", create=True)
    with pytest.raises(InputDataError, match="invalid scan id"):
        open_scan(tmp_path / "db" / "bad id", create=True)


def test_unwritable_database_leaves_nothing(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreError, match="cannot create database"):
        open_scan(blocker / "db" / "s", create=True)


def test_import_refuses_bad_sources_and_writes_nothing(shared_data, tmp_path):
    db = tmp_path / "db"
    with pytest.raises(ScanNotFoundError, match="no files.json"):
        import_scan(shared_data, db, "x")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "files.json").write_text(json.dumps({"filesets": [{"id": "images", "files": [{"id": "a", "file": "a.jpg"}]}]}))
    with pytest.raises(StoreError, match="lists files that do not exist: images/a.jpg"):
        import_scan(broken, db, "x")
    (broken / "files.json").write_text("garbage")
    with pytest.raises(StoreError, match="corrupt"):
        import_scan(broken, db, "x")
    assert not (db / "x").exists()
    assert not [p for p in db.glob(".import-*")] if db.exists() else True

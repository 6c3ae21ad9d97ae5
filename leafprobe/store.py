"""The scan database, in plantdb's "FSDB" layout, with atomic writes and per-scan locks.

Four nouns, as in plantdb: a :class:`Database` holds :class:`Scan` s, a scan holds
:class:`Fileset` s, a fileset holds :class:`File` s; each level has ``get_metadata`` and
``set_metadata``. The layout on disk is plantdb's, so ROMI's tools open a leafprobe scan and
leafprobe opens a ROMI scan::

    DB/                         the database folder
    ├── romidb                  marker file (MARKER_FILE_NAME), required
    ├── .locks/                 plantdb lock files (one exclusive lock per scan being written)
    └── SCAN_ID/
        ├── files.json          {"filesets": [{"id": "images", "files": [{"id": "00000_rgb",
        │                                      "file": "00000_rgb.jpg"}, ...]}, ...]}
        ├── images/ masks/ ...  one folder per fileset
        └── metadata/
            ├── metadata.json           scan metadata
            ├── <fileset>.json          fileset metadata
            └── <fileset>/<file>.json   file metadata

Why not plantdb-commons' own write path: its ``File.write_raw`` writes the final file in place and
``create_file`` lists a file in ``files.json`` before its data exist, so a crash can leave a
half-written file listed; its ``FSDB.connect`` also prints an admin password on standard output and
takes ~0.5 s. leafprobe therefore reads and writes the same layout itself, atomically:

* a stage writes its whole fileset through :meth:`Scan.write_fileset`, a staging folder that
  replaces the fileset (data, metadata and ``files.json``) only when the block ends without error;
* incremental stages (the probe's measurements) add files one by one with
  :meth:`Scan.append_file`, each data file renamed into place before it is listed;
* every JSON file (``files.json``, metadata) is written to a temporary file, fsynced and renamed.

Writers hold the scan's exclusive lock through plantdb-commons' :class:`LockManager`
(``fcntl`` file locks under ``DB/.locks``), so a second process writing the same scan is refused
with :class:`~leafprobe.errors.ScanLockedError`. plantdb-commons itself opens scans written here
(a test checks it).

Fileset ids of leafprobe's stages are the constants below; filesets with other ids (ROMI's
luigi-task ids such as ``PointCloud_1_0_1_0_10_0_7ee836e5a9``) are read like any other.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any, Iterator

from leafprobe._json import json_default
from leafprobe.errors import (
    FilesetMissingError,
    InputDataError,
    ScanExistsError,
    ScanLockedError,
    ScanNotFoundError,
    StoreError,
)

logger = logging.getLogger(__name__)

__all__ = [
    "Database",
    "Scan",
    "Fileset",
    "File",
    "FilesetWriter",
    "open_scan",
    "import_scan",
    "scan_summary",
    "MARKER_FILE_NAME",
    "IMAGES",
    "MASKS",
    "CAMERAS",
    "POINTCLOUD",
    "LEAVES",
    "PLAN",
    "MEASUREMENTS",
    "ANALYSIS",
    "GROUND_TRUTH",
    "STAGE_FILESETS",
]

#: Marker file that makes a folder a plantdb database.
MARKER_FILE_NAME = "romidb"
#: Fileset ids written by the pipeline stages, in pipeline order.
IMAGES = "images"
MASKS = "masks"
CAMERAS = "cameras"
POINTCLOUD = "pointcloud"
LEAVES = "leaves"
PLAN = "plan"
MEASUREMENTS = "measurements"
ANALYSIS = "analysis"
#: Written by the simulator only: the digital twin's truth.
GROUND_TRUTH = "ground_truth"
STAGE_FILESETS = (IMAGES, MASKS, CAMERAS, POINTCLOUD, LEAVES, PLAN, MEASUREMENTS, ANALYSIS)

#: Which command writes each fileset (used in "run ... first" messages).
PRODUCED_BY = {
    IMAGES: "scan",
    MASKS: "reconstruct",
    CAMERAS: "reconstruct",
    POINTCLOUD: "reconstruct",
    LEAVES: "segment",
    PLAN: "plan",
    MEASUREMENTS: "probe",
    ANALYSIS: "analyze",
}

_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_FILES_JSON = "files.json"
_METADATA_DIR = "metadata"
_LOCK_TIMEOUT_S = 1.0


def _check_id(kind: str, value: str) -> str:
    if not value or not _ID_RE.match(value) or value in (".", ".."):
        raise InputDataError(
            f"invalid {kind} id {value!r}: use letters, digits, '_', '-' and '.' only"
        )
    return value


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a fsynced temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _write_json_atomic(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=4, sort_keys=True, separators=(",", ": "), default=json_default)
    _write_bytes_atomic(path, text.encode("utf-8"))


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise StoreError(f"{what} '{path}' is corrupt ({err}); restore it or re-run the stage that wrote it") from None


def _merge_metadata(current: dict, data: dict | str, value: Any) -> dict:
    if isinstance(data, str):
        current = dict(current)
        current[data] = value
        return current
    if value is not None:
        raise TypeError("set_metadata(dict) takes no value")
    merged = dict(current)
    merged.update(data)
    return merged


def _get_key(md: dict, key: str | None, default: Any) -> Any:
    if key is None:
        return md
    return md.get(key, default)


class Database:
    """A plantdb database: a folder holding the ``romidb`` marker and one folder per scan.

    Parameters
    ----------
    path : str or Path
        The database folder.
    create : bool
        Create the folder and its marker if missing.

    Raises
    ------
    StoreError
        The folder is not a database (no ``romidb`` marker) or cannot be created.
    """

    def __init__(self, path: str | Path, *, create: bool = False) -> None:
        self.path = Path(path).absolute()
        marker = self.path / MARKER_FILE_NAME
        if not marker.is_file():
            if not create:
                if not self.path.is_dir():
                    raise StoreError(f"database folder '{self.path}' does not exist")
                raise StoreError(
                    f"'{self.path}' is not a leafprobe/plantdb database: it has no '{MARKER_FILE_NAME}' "
                    f"marker file; create it with `touch {marker}` if this folder is meant to be one"
                )
            try:
                self.path.mkdir(parents=True, exist_ok=True)
                marker.touch()
            except OSError as err:
                raise StoreError(
                    f"cannot create database '{self.path}': {err.strerror}; choose a writable folder"
                ) from None
        self._lock_manager = None

    def __repr__(self) -> str:
        return f"Database({str(self.path)!r})"

    def list_scans(self) -> list[str]:
        """Scan ids (folders holding a ``files.json`` or a ``metadata`` folder), sorted."""
        return sorted(
            p.name
            for p in self.path.iterdir()
            if p.is_dir() and not p.name.startswith(".") and ((p / _FILES_JSON).is_file() or (p / _METADATA_DIR).is_dir())
        )

    def has_scan(self, scan_id: str) -> bool:
        return (self.path / scan_id).is_dir() and scan_id in self.list_scans()

    def get_scan(self, scan_id: str, create: bool = False) -> "Scan":
        """The scan ``scan_id``; with ``create=True`` it is created when missing.

        Raises
        ------
        ScanNotFoundError
            No such scan and ``create`` is false.
        """
        _check_id("scan", scan_id)
        if self.has_scan(scan_id):
            return Scan(self, scan_id)
        if not create:
            raise ScanNotFoundError(
                f"unknown scan id '{scan_id}' in database '{self.path}'; `leafprobe ls {self.path}` lists the scans"
            )
        return self.create_scan(scan_id)

    def create_scan(self, scan_id: str, metadata: dict | None = None) -> "Scan":
        """Create an empty scan.

        Raises
        ------
        ScanExistsError
            The scan (or any folder of that name) already exists.
        """
        _check_id("scan", scan_id)
        path = self.path / scan_id
        if path.exists():
            raise ScanExistsError(
                f"scan '{scan_id}' already exists in database '{self.path}'; choose another id or delete '{path}'"
            )
        try:
            (path / _METADATA_DIR).mkdir(parents=True)
        except OSError as err:
            raise StoreError(f"cannot create scan '{path}': {err.strerror}; choose a writable database") from None
        _write_json_atomic(path / _METADATA_DIR / "metadata.json", dict(metadata or {}))
        _write_json_atomic(path / _FILES_JSON, {"filesets": []})
        return Scan(self, scan_id)

    def delete_scan(self, scan_id: str) -> None:
        """Delete a scan folder and everything in it."""
        scan = self.get_scan(scan_id)
        with scan.lock():
            shutil.rmtree(scan.path)

    @property
    def lock_manager(self):
        """plantdb-commons' lock manager for this database (created on first use)."""
        if self._lock_manager is None:
            from plantdb.commons.fsdb.lock import LockManager

            # plantdb-commons logs INFO lines to standard output by default: keep it quiet.
            self._lock_manager = LockManager(str(self.path), default_timeout=_LOCK_TIMEOUT_S,
                                             log_level="ERROR")
        return self._lock_manager


class Scan:
    """One scan: a folder of filesets plus metadata. Obtain it from :class:`Database`."""

    def __init__(self, db: Database, scan_id: str) -> None:
        self.db = db
        self.id = scan_id
        self.path = db.path / scan_id
        self._lock_depth = 0
        self._lock_cm: contextlib.ExitStack | None = None

    def __repr__(self) -> str:
        return f"Scan({str(self.path)!r})"

    # ------------------------------------------------------------------ structure (files.json)
    def _structure(self) -> dict:
        path = self.path / _FILES_JSON
        if not path.is_file():
            return {"filesets": []}
        data = _read_json(path, "scan index")
        if not isinstance(data, dict) or not isinstance(data.get("filesets", []), list):
            raise StoreError(f"scan index '{path}' is not a plantdb files.json; restore it")
        data.setdefault("filesets", [])
        return data

    def _store_structure(self, data: dict) -> None:
        _write_json_atomic(self.path / _FILES_JSON, data)

    def list_filesets(self) -> list[str]:
        """Fileset ids in ``files.json`` order."""
        return [fs["id"] for fs in self._structure()["filesets"]]

    def has_fileset(self, fileset_id: str) -> bool:
        return fileset_id in self.list_filesets()

    def get_fileset(self, fileset_id: str) -> "Fileset":
        """The fileset ``fileset_id``.

        Raises
        ------
        FilesetMissingError
            The scan has no such fileset; the message names the command that writes it.
        """
        for fs in self._structure()["filesets"]:
            if fs["id"] == fileset_id:
                return Fileset(self, fileset_id, fs.get("files", []))
        hint = PRODUCED_BY.get(fileset_id)
        fix = f"; run `leafprobe {hint} {self.path}` first" if hint else ""
        raise FilesetMissingError(f"scan '{self.id}' has no fileset '{fileset_id}'{fix}")

    def get_filesets(self) -> list["Fileset"]:
        return [Fileset(self, fs["id"], fs.get("files", [])) for fs in self._structure()["filesets"]]

    # --------------------------------------------------------------------------- metadata
    @property
    def _metadata_path(self) -> Path:
        return self.path / _METADATA_DIR / "metadata.json"

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        """Scan metadata (the whole dict, or one key)."""
        path = self._metadata_path
        md = _read_json(path, "scan metadata") if path.is_file() else {}
        return _get_key(md, key, default)

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        """Merge a dict into the scan metadata, or set one key (``set_metadata("key", value)``)."""
        with self.lock():
            _write_json_atomic(self._metadata_path, _merge_metadata(self.get_metadata(), data, value))

    # ------------------------------------------------------------------------------ locking
    @contextlib.contextmanager
    def lock(self) -> Iterator["Scan"]:
        """Hold the scan's exclusive write lock (re-entrant within this object).

        Raises
        ------
        ScanLockedError
            Another process (or another ``Scan`` object) is writing this scan.
        """
        if self._lock_depth:
            self._lock_depth += 1
            try:
                yield self
            finally:
                self._lock_depth -= 1
            return
        from plantdb.commons.fsdb.lock import LockError, LockLevel, LockTimeoutError, LockType

        manager = self.db.lock_manager
        stack = contextlib.ExitStack()
        try:
            stack.enter_context(
                manager.acquire_lock(self.id, LockType.EXCLUSIVE, f"leafprobe-{os.getpid()}-{id(self)}",
                                     LockLevel.SCAN, timeout=_LOCK_TIMEOUT_S)
            )
        except (LockTimeoutError, LockError):
            raise ScanLockedError(
                f"scan '{self.id}' is being written by another process; wait for it to finish "
                f"(lock files in '{self.db.path / '.locks'}')"
            ) from None
        self._lock_depth = 1
        try:
            yield self
        finally:
            self._lock_depth = 0
            stack.close()

    # ------------------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def write_fileset(self, fileset_id: str, *, metadata: dict | None = None,
                      replace: bool = True) -> Iterator["FilesetWriter"]:
        """Write a whole fileset atomically.

        Files and metadata go to a staging folder; when the block ends without an exception the
        staging folder replaces the fileset (data, per-file metadata, fileset metadata and its
        entry in ``files.json``). On an exception nothing changes.

        Parameters
        ----------
        fileset_id : str
            The fileset to (re)write.
        metadata : dict, optional
            Fileset metadata (``metadata/<fileset>.json``).
        replace : bool
            If false and the fileset exists, raise :class:`StoreError` instead of replacing it.
        """
        _check_id("fileset", fileset_id)
        with self.lock():
            if not replace and self.has_fileset(fileset_id):
                raise StoreError(f"scan '{self.id}' already has fileset '{fileset_id}'")
            staging = self.path / f".staging-{fileset_id}-{uuid.uuid4().hex[:8]}"
            writer = FilesetWriter(fileset_id, staging, metadata)
            try:
                yield writer
                self._commit(writer)
            finally:
                shutil.rmtree(staging, ignore_errors=True)

    def _commit(self, writer: "FilesetWriter") -> None:
        fs_id = writer.fileset_id
        os.sync()  # the staged files are durable before anything is renamed or listed
        final = self.path / fs_id
        md_file = self.path / _METADATA_DIR / f"{fs_id}.json"
        md_dir = self.path / _METADATA_DIR / fs_id
        trash = self.path / f".trash-{fs_id}-{uuid.uuid4().hex[:8]}"
        trash.mkdir()
        # Unlist first, so that a crash in between never lists files that are gone or partial.
        structure = self._structure()
        structure["filesets"] = [fs for fs in structure["filesets"] if fs["id"] != fs_id]
        self._store_structure(structure)
        if final.exists():
            os.replace(final, trash / "data")
        if md_dir.exists():
            os.replace(md_dir, trash / "metadata")
        os.replace(writer.data_dir, final)
        if writer.metadata_dir.exists():
            os.replace(writer.metadata_dir, md_dir)
        _write_json_atomic(md_file, writer.metadata)
        structure["filesets"].append({"id": fs_id, "files": writer.entries})
        self._store_structure(structure)
        shutil.rmtree(trash, ignore_errors=True)

    def append_file(self, fileset_id: str, file_id: str, data: bytes, ext: str,
                    metadata: dict | None = None) -> "File":
        """Add (or replace) one file in a fileset, atomically, creating the fileset if needed.

        The data file is fsynced and renamed into place, then its metadata written, then it is
        listed in ``files.json``: a crash at any point leaves either the old state or the new one.
        """
        _check_id("fileset", fileset_id)
        _check_id("file", file_id)
        filename = f"{file_id}.{ext.lstrip('.')}" if ext else file_id
        with self.lock():
            _write_bytes_atomic(self.path / fileset_id / filename, data)
            if metadata is not None:
                _write_json_atomic(self.path / _METADATA_DIR / fileset_id / f"{file_id}.json", metadata)
            structure = self._structure()
            for fs in structure["filesets"]:
                if fs["id"] == fileset_id:
                    break
            else:
                fs = {"id": fileset_id, "files": []}
                structure["filesets"].append(fs)
                md_file = self.path / _METADATA_DIR / f"{fileset_id}.json"
                if not md_file.exists():
                    _write_json_atomic(md_file, {})
            old = [f for f in fs["files"] if f["id"] == file_id]
            fs["files"] = [f for f in fs["files"] if f["id"] != file_id] + [{"id": file_id, "file": filename}]
            self._store_structure(structure)
            for entry in old:
                if entry["file"] != filename:
                    with contextlib.suppress(FileNotFoundError):
                        (self.path / fileset_id / entry["file"]).unlink()
        return File(self, fileset_id, file_id, filename)

    def delete_fileset(self, fileset_id: str) -> None:
        """Remove a fileset, its data and its metadata."""
        with self.lock():
            structure = self._structure()
            structure["filesets"] = [fs for fs in structure["filesets"] if fs["id"] != fileset_id]
            self._store_structure(structure)
            shutil.rmtree(self.path / fileset_id, ignore_errors=True)
            shutil.rmtree(self.path / _METADATA_DIR / fileset_id, ignore_errors=True)
            with contextlib.suppress(FileNotFoundError):
                (self.path / _METADATA_DIR / f"{fileset_id}.json").unlink()


class Fileset:
    """A named group of files in a scan (read side)."""

    def __init__(self, scan: Scan, fileset_id: str, entries: list[dict]) -> None:
        self.scan = scan
        self.id = fileset_id
        self.path = scan.path / fileset_id
        self._entries = entries

    def __repr__(self) -> str:
        return f"Fileset({self.scan.id!r}, {self.id!r}, {len(self._entries)} files)"

    def list_files(self) -> list[str]:
        return [e["id"] for e in self._entries]

    def get_files(self, query: dict | None = None) -> list["File"]:
        """Files in listing order; ``query`` keeps those whose metadata has all its key/values."""
        files = [File(self.scan, self.id, e["id"], e.get("file") or e["id"]) for e in self._entries]
        if query:
            files = [f for f in files if all(f.get_metadata(k) == v for k, v in query.items())]
        return files

    def get_file(self, file_id: str) -> "File":
        for e in self._entries:
            if e["id"] == file_id:
                return File(self.scan, self.id, file_id, e.get("file") or file_id)
        raise StoreError(f"fileset '{self.id}' of scan '{self.scan.id}' has no file '{file_id}'")

    def has_file(self, file_id: str) -> bool:
        return file_id in self.list_files()

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        path = self.scan.path / _METADATA_DIR / f"{self.id}.json"
        md = _read_json(path, "fileset metadata") if path.is_file() else {}
        return _get_key(md, key, default)

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        with self.scan.lock():
            path = self.scan.path / _METADATA_DIR / f"{self.id}.json"
            _write_json_atomic(path, _merge_metadata(self.get_metadata(), data, value))


class File:
    """One file of a fileset (read side): bytes and metadata."""

    def __init__(self, scan: Scan, fileset_id: str, file_id: str, filename: str) -> None:
        self.scan = scan
        self.fileset_id = fileset_id
        self.id = file_id
        self.filename = filename
        self.path = scan.path / fileset_id / filename

    def __repr__(self) -> str:
        return f"File({self.scan.id!r}, {self.fileset_id!r}, {self.id!r})"

    @property
    def ext(self) -> str:
        return Path(self.filename).suffix.lstrip(".").lower()

    def read_raw(self) -> bytes:
        try:
            return self.path.read_bytes()
        except FileNotFoundError:
            raise StoreError(
                f"file '{self.filename}' of fileset '{self.fileset_id}' in scan '{self.scan.id}' is listed "
                f"but missing on disk; re-run the stage that wrote it"
            ) from None

    def read_text(self) -> str:
        return self.read_raw().decode("utf-8")

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        path = self.scan.path / _METADATA_DIR / self.fileset_id / f"{self.id}.json"
        md = _read_json(path, "file metadata") if path.is_file() else {}
        return _get_key(md, key, default)


class FilesetWriter:
    """Collects a fileset's files and metadata in a staging folder (see :meth:`Scan.write_fileset`)."""

    def __init__(self, fileset_id: str, staging: Path, metadata: dict | None) -> None:
        self.fileset_id = fileset_id
        self.data_dir = staging / "data"
        self.metadata_dir = staging / "metadata"
        self.data_dir.mkdir(parents=True)
        self.metadata: dict = dict(metadata or {})
        self.entries: list[dict] = []

    def write_raw(self, file_id: str, data: bytes, ext: str, metadata: dict | None = None) -> Path:
        """Add a file; returns its staging path (valid until the block ends)."""
        _check_id("file", file_id)
        if any(e["id"] == file_id for e in self.entries):
            raise StoreError(f"file '{file_id}' written twice to fileset '{self.fileset_id}'")
        filename = f"{file_id}.{ext.lstrip('.')}" if ext else file_id
        path = self.data_dir / filename
        path.write_bytes(data)
        if metadata is not None:
            self.set_file_metadata(file_id, metadata)
        self.entries.append({"id": file_id, "file": filename})
        return path

    def set_file_metadata(self, file_id: str, metadata: dict) -> None:
        self.metadata_dir.mkdir(exist_ok=True)
        text = json.dumps(metadata, indent=4, sort_keys=True, separators=(",", ": "), default=json_default)
        (self.metadata_dir / f"{file_id}.json").write_text(text, encoding="utf-8")  # synced at commit

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        """Fileset metadata, merged."""
        self.metadata = _merge_metadata(self.metadata, data, value)


def open_scan(scan_path: str | Path, *, create: bool = False) -> Scan:
    """Open ``DB/SCAN_ID`` (the parent folder is the database).

    With ``create=True`` the database is created if needed and the scan must not exist yet.

    Raises
    ------
    ScanNotFoundError, ScanExistsError, StoreError
    """
    scan_path = Path(scan_path)
    if not scan_path.name:
        raise InputDataError(f"'{scan_path}' does not name a scan; give DB/SCAN_ID")
    if create:
        db = Database(scan_path.parent, create=True)
        return db.create_scan(scan_path.name)
    if not scan_path.parent.is_dir():
        raise ScanNotFoundError(f"database folder '{scan_path.parent}' does not exist; check the path DB/SCAN_ID")
    db = Database(scan_path.parent)
    return db.get_scan(scan_path.name)


def import_scan(source: str | Path, db_path: str | Path, scan_id: str) -> Scan:
    """Copy a plantdb-layout scan folder into a database, atomically.

    The source must hold ``files.json``; every file it lists must exist. The copy is made in a
    hidden staging folder of the database and renamed into place, so an interrupted import leaves
    no partial scan behind.

    Parameters
    ----------
    source : str or Path
        A scan folder in plantdb's layout (e.g. a ROMI or Plant3DImager scan).
    db_path : str or Path
        The database folder (created with its ``romidb`` marker if missing).
    scan_id : str
        Id of the new scan.

    Raises
    ------
    ScanNotFoundError
        ``source`` is not a folder or has no ``files.json``.
    StoreError
        ``files.json`` is corrupt or lists files that are missing.
    ScanExistsError
        ``scan_id`` exists already.
    """
    src = Path(source)
    if not src.is_dir():
        raise ScanNotFoundError(f"source scan '{src}' is not a folder; give the folder that holds files.json")
    if not (src / _FILES_JSON).is_file():
        raise ScanNotFoundError(
            f"'{src}' is not a plantdb scan: it has no {_FILES_JSON}; give the scan folder itself"
        )
    structure = _read_json(src / _FILES_JSON, "scan index")
    if not isinstance(structure, dict) or not isinstance(structure.get("filesets"), list):
        raise StoreError(f"'{src / _FILES_JSON}' is not a plantdb files.json (no 'filesets' list)")
    missing = [
        f"{fs.get('id')}/{f.get('file')}"
        for fs in structure["filesets"]
        for f in fs.get("files", [])
        if not (src / str(fs.get("id")) / str(f.get("file"))).is_file()
    ]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise StoreError(
            f"source scan '{src}' lists files that do not exist: {', '.join(missing[:3])}{more}; "
            "repair its files.json or copy the missing files"
        )
    db = Database(db_path, create=True)
    _check_id("scan", scan_id)
    final = db.path / scan_id
    if final.exists():
        raise ScanExistsError(
            f"scan '{scan_id}' already exists in database '{db.path}'; choose another id or delete '{final}'"
        )
    staging = db.path / f".import-{scan_id}-{uuid.uuid4().hex[:8]}"
    try:
        shutil.copytree(src, staging, copy_function=shutil.copy2)
        for p in staging.rglob("*"):  # shared data may be read-only: make the copy writable
            p.chmod(p.stat().st_mode | 0o200)
        staging.chmod(staging.stat().st_mode | 0o200)
        (staging / _METADATA_DIR).mkdir(exist_ok=True)
        os.rename(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return Scan(db, scan_id)


def scan_summary(scan: Scan) -> dict:
    """What ``leafprobe ls`` shows of a scan: its filesets, file counts and completed stages."""
    filesets = {fs.id: len(fs.list_files()) for fs in scan.get_filesets()}
    return {
        "id": scan.id,
        "images": filesets.get(IMAGES, 0),
        "stages": [PRODUCED_BY[f] for f in STAGE_FILESETS if f in filesets and f != CAMERAS and f != MASKS],
        "filesets": filesets,
        "simulated": GROUND_TRUTH in filesets,
    }

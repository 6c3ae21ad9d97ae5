"""The scan database, in plantdb's "FSDB" layout: old-or-new commits, untrusted indexes, locks.

Four nouns, as in plantdb: a :class:`Database` holds :class:`Scan` s, a scan holds
:class:`Fileset` s, a fileset holds :class:`File` s; each level has ``get_metadata`` and
``set_metadata``. The layout on disk is plantdb's, so ROMI's tools open a leafprobe scan and
leafprobe opens a ROMI scan::

    DB/                         the database folder
    ├── romidb                  marker file (MARKER_FILE_NAME), required
    ├── .locks/                 lock files (:mod:`leafprobe.locks`): scan writer, stages
    └── SCAN_ID/
        ├── files.json          {"filesets": [{"id": "images", "files": [{"id": "00000_rgb",
        │                                      "file": "00000_rgb.jpg"}, ...]}, ...]}
        ├── images/ masks/ ...  one folder per fileset
        └── metadata/
            ├── metadata.json           scan metadata
            ├── <fileset>.json          fileset metadata
            └── <fileset>/<file>.json   file metadata

**Commits are old-or-new.** Every change of the listing (:meth:`Scan.write_filesets`,
:meth:`Scan.write_fileset`, :meth:`Scan.append_file`, :meth:`Scan.delete_fileset`) is one
transaction:

1. the new data and metadata are written, each file fsynced, under a new name in
   ``SCAN/.staging-<T>/`` (nothing the listing names is touched);
2. the new ``files.json`` is written to a temporary file, fsynced, and renamed over the old one,
   then the scan folder is fsynced: **this one rename is the commit**. The new index carries a
   ``leafprobe_commit`` record: the renames that put the staged data in place (old data go to
   ``SCAN/.trash-<T>/``) and the paths to remove;
3. those renames are done (each idempotent), the folders fsynced, and the record removed from
   ``files.json`` (a second atomic rename, not fsynced: losing it only replays the renames);
   staging and trash are deleted.

A crash before step 2 leaves the old state (plus a staging folder); a crash after it leaves the
new state with its record. Opening a scan (:meth:`Scan.recover`, called by :func:`open_scan` and
:meth:`Database.get_scan`) finishes a recorded commit and deletes what a crash left behind
(``.staging-*``, ``.trash-*``, ``.*.tmp``), under the scan's write lock; a reader that meets a
commit record waits for that lock. Several filesets written in one :meth:`Scan.write_filesets`
block (reconstruct's ``masks``, ``cameras`` and ``pointcloud``) change together or not at all.

**files.json is untrusted input.** It is validated against a schema (:class:`ScanIndex`) on every
read: fileset and file ids are plain ids, file names plain names inside their fileset folder (no
absolute paths, no ``..``, no leading ``.``); every path the store reads, writes or deletes is
resolved through :meth:`Scan.member_path`, which refuses symbolic links. A bad index raises a
one-line :class:`StoreError` naming the scan. :func:`import_scan` copies only regular files and
refuses links that leave the source scan.

**Permissions:** files are written 0644 and folders 0755, whatever the umask (scans are shared
data; nothing secret is stored in them).

Writers hold the scan's write lock (``fcntl.flock``, :mod:`leafprobe.locks`), so a second process
writing the same scan is refused with :class:`~leafprobe.errors.ScanLockedError`; whole stages
hold a stage lock (:meth:`Scan.stage_lock`, the :func:`stage` decorator). plantdb-commons itself
opens scans written here (a test checks it); leafprobe does not use its write path, whose
``create_file`` lists a file before its data exist and whose ``write_raw`` writes in place.

Fileset ids of leafprobe's stages are the constants below; filesets with other ids (ROMI's
luigi-task ids such as ``PointCloud_1_0_1_0_10_0_7ee836e5a9``) are read like any other.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import re
import shutil
import socket
import stat
import tempfile
import uuid
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence, TypeVar

from pydantic import BaseModel, ConfigDict, StrictStr, ValidationError, field_validator, model_validator

from leafprobe import locks
from leafprobe._json import json_default
from leafprobe.errors import (
    FilesetMissingError,
    InputDataError,
    LeafprobeError,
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
    "ScanIndex",
    "open_scan",
    "import_scan",
    "scan_summary",
    "list_scan_summaries",
    "check_name",
    "db_temp_name",
    "stage",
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

#: Ids (scans, filesets, files): letters, digits, ``_ - .``, not starting with ``.``.
_ID_RE = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,199}$")
_BAD_NAME_CHARS = re.compile(r"[/\\\x00-\x1f\x7f]")
_FILES_JSON = "files.json"
_METADATA_DIR = "metadata"
_LOCK_DIR = ".locks"
_COMMIT_KEY = "leafprobe_commit"
_STAGING = ".staging-"
_TRASH = ".trash-"
_FILE_MODE = 0o644
_DIR_MODE = 0o755
_WRITE_LOCK_TIMEOUT_S = 1.0
#: How long a reader that meets an unfinished commit waits for its writer, seconds.
_RECOVERY_WAIT_S = 10.0

F = TypeVar("F", bound=Callable[..., Any])


# ------------------------------------------------------------------------------- names & paths
def _check_id(kind: str, value: Any) -> str:
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise InputDataError(
            f"invalid {kind} id {value!r}: use letters, digits, '_', '-' and '.' only, not starting with '.'"
        )
    return value


def check_name(value: Any, kind: str = "file name") -> str:
    """A file name that stays inside its folder: no separator, not ``.``/``..``, no leading ``.``.

    Parameters
    ----------
    value : object
        The name to check.
    kind : str
        What it names, for the error message.

    Raises
    ------
    InputDataError
        The name could leave its folder (``..``, ``/``, an absolute path) or is hidden.
    """
    if (not isinstance(value, str) or not value or len(value) > 255 or _BAD_NAME_CHARS.search(value)
            or value.startswith(".")):
        raise InputDataError(f"invalid {kind} {value!r}: a plain name inside its folder is required "
                             "(no '/', no '..', no leading '.')")
    return value


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _mkdirs(path: Path) -> None:
    """Create ``path`` and missing parents with mode 0755 (the permission policy)."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        with contextlib.suppress(FileExistsError):
            os.mkdir(d, _DIR_MODE)
            os.chmod(d, _DIR_MODE)


def _write_new_file(path: Path, data: bytes) -> None:
    """Write a new staged file (mode 0644); :func:`_sync_tree` makes it durable before the commit."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"file data must be bytes, got {type(data).__name__}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _FILE_MODE)
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb", closefd=False) as fh:
            fh.write(data)
    finally:
        os.close(fd)


def _fsync_path(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sync_tree(root: Path) -> None:
    """fsync every file, then every folder, of a staging tree (files in parallel: fsync waits on the disk)."""
    if not root.exists():
        return
    files: list[str] = []
    folders: list[str] = []
    for dirpath, _, filenames in os.walk(root):
        folders.append(dirpath)
        files.extend(os.path.join(dirpath, f) for f in filenames)
    if len(files) > 4:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=8) as pool:
            list(pool.map(_fsync_path, files))
    else:
        for f in files:
            _fsync_path(f)
    for d in reversed(folders):
        _fsync_dir(Path(d))


def _write_bytes_atomic(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (old or new content, never a mix).

    With ``durable`` (default) the temporary file is fsynced before the rename and the folder after it.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"file data must be bytes, got {type(data).__name__}")
    _mkdirs(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if durable:
        _fsync_dir(path.parent)


def _json_bytes(data: Any) -> bytes:
    text = json.dumps(data, indent=4, sort_keys=True, separators=(",", ": "), default=json_default,
                      allow_nan=False)
    return text.encode("utf-8")


def _write_json_atomic(path: Path, data: Any) -> None:
    _write_bytes_atomic(path, _json_bytes(data))


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except IsADirectoryError:
        raise StoreError(f"{what} '{path}' is a folder, not a file; restore it") from None
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise StoreError(f"{what} '{path}' is corrupt ({err}); restore it or re-run the stage that wrote it") from None
    except OSError as err:
        raise StoreError(f"cannot read {what} '{path}': {err.strerror}") from None


def _read_metadata(path: Path, what: str) -> dict:
    if not path.is_file():
        return {}
    md = _read_json(path, what)
    if not isinstance(md, dict):
        raise StoreError(f"{what} '{path}' is not a JSON object; restore it or re-run the stage that wrote it")
    return md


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


# ------------------------------------------------------------------------- the index (schema)
class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class FileEntry(_Open):
    """One file of ``files.json``: ``{"id": ..., "file": ...}`` (``file`` defaults to the id)."""

    id: StrictStr
    file: StrictStr | None = None

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return _check_id("file", v)

    @field_validator("file")
    @classmethod
    def _file(cls, v: str | None) -> str | None:
        return None if v is None else check_name(v)

    @property
    def filename(self) -> str:
        return self.file or self.id


class FilesetEntry(_Open):
    """One fileset of ``files.json``."""

    id: StrictStr
    files: list[FileEntry] = []

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return _check_id("fileset", v)

    @model_validator(mode="after")
    def _unique(self) -> "FilesetEntry":
        ids = [f.id for f in self.files]
        names = [f.filename for f in self.files]
        if len(set(ids)) != len(ids) or len(set(names)) != len(names):
            raise ValueError(f"fileset '{self.id}' lists a file id or file name twice")
        return self


class CommitRecord(BaseModel):
    """An unfinished commit (``leafprobe_commit``): renames ``install`` [staged, target], removals ``delete``."""

    model_config = ConfigDict(extra="forbid")
    id: StrictStr
    install: list[tuple[StrictStr, StrictStr]] = []
    delete: list[StrictStr] = []

    @model_validator(mode="after")
    def _inside(self) -> "CommitRecord":
        if not re.fullmatch(r"[0-9a-f]{8,32}", self.id):
            raise ValueError(f"commit id {self.id!r} is not a leafprobe commit id")
        for src, dst in self.install:
            parts = src.split("/")
            if parts[0] != f"{_STAGING}{self.id}" or not all(_safe_part(p) for p in parts[1:]):
                raise ValueError(f"commit source {src!r} is not inside its staging folder")
            _check_target(dst)
        for dst in self.delete:
            _check_target(dst)
        return self


def _safe_part(p: str) -> bool:
    try:
        check_name(p)
    except InputDataError:
        return False
    return True


def _check_target(rel: str) -> None:
    parts = rel.split("/")
    if not parts or len(parts) > 3 or not all(_safe_part(p) for p in parts):
        raise ValueError(f"commit target {rel!r} is not a plain path inside the scan")


class ScanIndex(_Open):
    """The schema of ``files.json`` (plantdb's, plus leafprobe's commit record while one runs)."""

    filesets: list[FilesetEntry] = []
    leafprobe_commit: CommitRecord | None = None

    @model_validator(mode="after")
    def _unique(self) -> "ScanIndex":
        ids = [fs.id for fs in self.filesets]
        if len(set(ids)) != len(ids):
            raise ValueError("a fileset id is listed twice")
        return self


def _validate_index(data: Any, where: str) -> dict:
    """Validate a parsed ``files.json``; returns it as a plain dict (unknown keys kept)."""
    try:
        ScanIndex.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
        msg = first["msg"].removeprefix("Value error, ")
        raise StoreError(f"{where}: files.json is not a valid scan index ({loc}: {msg}); restore it from a "
                         "backup or re-import the scan") from None
    except RecursionError:
        raise StoreError(f"{where}: files.json is nested too deeply to be a scan index; restore it") from None
    data = dict(data)
    data.setdefault("filesets", [])
    return data


# ----------------------------------------------------------------------------------- database
_DB_TEMP_RE = re.compile(r"^\.(create|import|trash)-(?P<scan>.+)-(?P<host>[^-]+)-(?P<pid>\d+)-[0-9a-f]{8}$")


def db_temp_name(kind: str, scan_id: str) -> str:
    """A hidden folder of the database for a scan being created, imported or deleted by this process.

    Parameters
    ----------
    kind : str
        ``"create"``, ``"import"`` or ``"trash"``.
    scan_id : str
        The scan.
    """
    host = re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname()) or "host"
    return f".{kind}-{scan_id}-{host}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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
                _mkdirs(self.path)
                marker.touch(mode=_FILE_MODE)
            except OSError as err:
                raise StoreError(
                    f"cannot create database '{self.path}': {err.strerror}; choose a writable folder"
                ) from None

    def __repr__(self) -> str:
        return f"Database({str(self.path)!r})"

    def clean_leftovers(self) -> list[str]:
        """Delete the hidden folders of scans a dead process was creating, importing or deleting.

        Only folders made by a process of this host that no longer runs are removed.

        Returns
        -------
        list of str
            The names removed.
        """
        host = re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname()) or "host"
        removed = []
        with contextlib.suppress(OSError):
            for entry in os.scandir(self.path):
                m = _DB_TEMP_RE.match(entry.name)
                if (m and m["host"] == host and not _pid_alive(int(m["pid"]))
                        and entry.is_dir(follow_symlinks=False)):
                    shutil.rmtree(entry.path, ignore_errors=True)
                    removed.append(entry.name)
        if removed:
            logger.info("database '%s': removed %d leftovers of interrupted commands", self.path, len(removed))
        return removed

    def list_scans(self) -> list[str]:
        """Scan ids (folders holding a ``files.json`` or a ``metadata`` folder), sorted."""
        return sorted(
            p.name
            for p in self.path.iterdir()
            if not p.name.startswith(".") and not p.is_symlink() and p.is_dir()
            and ((p / _FILES_JSON).is_file() or (p / _METADATA_DIR).is_dir())
        )

    def has_scan(self, scan_id: str) -> bool:
        return (self.path / scan_id).is_dir() and scan_id in self.list_scans()

    def get_scan(self, scan_id: str, create: bool = False) -> "Scan":
        """The scan ``scan_id`` (an interrupted commit is finished first, see :meth:`Scan.recover`).

        Raises
        ------
        ScanNotFoundError
            No such scan and ``create`` is false.
        """
        _check_id("scan", scan_id)
        if self.has_scan(scan_id):
            scan = Scan(self, scan_id)
            scan.recover()
            return scan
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
        if os.path.lexists(path):
            raise ScanExistsError(
                f"scan '{scan_id}' already exists in database '{self.path}'; choose another id or delete '{path}'"
            )
        self.clean_leftovers()
        staging = self.path / db_temp_name("create", scan_id)
        try:
            _mkdirs(staging / _METADATA_DIR)
            _write_json_atomic(staging / _METADATA_DIR / "metadata.json", dict(metadata or {}))
            _write_json_atomic(staging / _FILES_JSON, {"filesets": []})
            os.rename(staging, path)
            _fsync_dir(self.path)
        except OSError as err:
            shutil.rmtree(staging, ignore_errors=True)
            if os.path.lexists(path):
                raise ScanExistsError(f"scan '{scan_id}' already exists in database '{self.path}'; "
                                      "choose another id") from None
            raise StoreError(f"cannot create scan '{path}': {err.strerror}; choose a writable database") from None
        return Scan(self, scan_id)

    def delete_scan(self, scan_id: str) -> None:
        """Delete a scan folder and everything in it (renamed away first, so it vanishes at once)."""
        scan = self.get_scan(scan_id)
        with scan.lock():
            trash = self.path / db_temp_name("trash", scan_id)
            os.rename(scan.path, trash)
            _fsync_dir(self.path)
        shutil.rmtree(trash, ignore_errors=True)

    def lock_path(self, scan_id: str, name: str) -> Path:
        """The lock file ``name`` of scan ``scan_id`` (``DB/.locks/SCAN.NAME.lock``)."""
        return self.path / _LOCK_DIR / f"{_check_id('scan', scan_id)}.{name}.lock"

    @contextlib.contextmanager
    def stage_lock(self, scan_id: str, stage_name: str) -> Iterator[dict]:
        """Hold the lock of stage ``stage_name`` of scan ``scan_id`` (the scan need not exist yet).

        Raises
        ------
        ScanLockedError
            Another run of that stage holds it; the message names its pid, host and start time.
        """
        _check_id("stage", stage_name)
        with locks.hold(self.lock_path(scan_id, f"stage-{stage_name}"), command=stage_name,
                        what=f"stage '{stage_name}' of scan '{scan_id}'",
                        fix="wait for that run to finish (or stop it), then run again") as info:
            yield info


# --------------------------------------------------------------------------------------- scan
class Scan:
    """One scan: a folder of filesets plus metadata. Obtain it from :class:`Database`.

    Parameters
    ----------
    db : Database
        The database.
    scan_id : str
        The scan's id (its folder name).
    """

    def __init__(self, db: Database, scan_id: str) -> None:
        self.db = db
        self.id = scan_id
        self.path = db.path / scan_id
        self._lock_depth = 0
        self._stages: dict[str, int] = {}

    def __repr__(self) -> str:
        return f"Scan({str(self.path)!r})"

    # ------------------------------------------------------------------------------ paths
    def member_path(self, *parts: str) -> Path:
        """The path of ``parts`` inside the scan folder, refusing anything that would leave it.

        Each part must be a plain name (:func:`check_name`); no existing component below the scan
        folder may be a symbolic link.

        Raises
        ------
        StoreError
            A part is not a plain name, or a component is a symbolic link.
        """
        p = self.path
        for part in parts:
            try:
                check_name(part, "path component")
            except InputDataError as err:
                raise StoreError(f"scan '{self.id}': {err}") from None
            p = p / part
            if p.is_symlink():
                raise StoreError(f"scan '{self.id}': '{p.relative_to(self.path)}' is a symbolic link; leafprobe "
                                 "never follows links out of a scan (replace it by the real file)")
        return p

    def listed_path(self, fileset_id: str, filename: str) -> Path:
        """The path of a file the scan's ``files.json`` lists (by file name or id), checked to stay inside.

        This is what a server should use to send a scan's files: anything not listed is refused.

        Raises
        ------
        FilesetMissingError, StoreError
            Not listed, or not a safe path.
        """
        fs = self.get_fileset(fileset_id)
        for e in fs._entries:
            name = e.get("file") or e["id"]
            if filename in (name, e["id"]):
                return self.member_path(fileset_id, name)
        raise StoreError(f"fileset '{fileset_id}' of scan '{self.id}' lists no file '{filename}'")

    # ------------------------------------------------------------------ structure (files.json)
    def _read_index(self) -> dict:
        path = self.member_path(_FILES_JSON)
        if not path.is_file():
            return {"filesets": []}
        return _validate_index(_read_json(path, "scan index"), f"scan '{self.id}'")

    def _structure(self) -> dict:
        """The validated listing; an unfinished commit of a dead writer is finished first."""
        data = self._read_index()
        if data.get(_COMMIT_KEY) is not None and not self._lock_depth:
            self.recover(wait_s=_RECOVERY_WAIT_S)
            data = self._read_index()
            if data.get(_COMMIT_KEY) is not None:
                raise StoreError(f"scan '{self.id}' has an unfinished commit that could not be completed; "
                                 "run the command again")
        data.pop(_COMMIT_KEY, None)
        return data

    def _store_structure(self, data: dict, *, durable: bool = True) -> None:
        _write_bytes_atomic(self.member_path(_FILES_JSON), _json_bytes(data), durable=durable)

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
        return self.member_path(_METADATA_DIR, "metadata.json")

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        """Scan metadata (the whole dict, or one key)."""
        return _get_key(_read_metadata(self._metadata_path, f"metadata of scan '{self.id}'"), key, default)

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        """Merge a dict into the scan metadata, or set one key (``set_metadata("key", value)``)."""
        with self.lock():
            _write_json_atomic(self._metadata_path, _merge_metadata(self.get_metadata(), data, value))

    # ------------------------------------------------------------------------------ locking
    @contextlib.contextmanager
    def lock(self, *, timeout_s: float = _WRITE_LOCK_TIMEOUT_S) -> Iterator["Scan"]:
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
        with locks.hold(self.db.lock_path(self.id, "write"), timeout_s=timeout_s, command="write",
                        what=f"scan '{self.id}' (being written by another process)",
                        fix="wait for it to finish"):
            self._lock_depth = 1
            try:
                self._finish_interrupted()
                yield self
            finally:
                self._lock_depth = 0

    @contextlib.contextmanager
    def stage_lock(self, stage_name: str) -> Iterator["Scan"]:
        """Hold the whole-stage lock ``stage_name`` (``"reconstruct"``, ``"probe"``, ...) for the block.

        Re-entrant within this object; a second run of the stage on the same scan (another process,
        or another ``Scan`` object) fails at once.

        Raises
        ------
        ScanLockedError
            The stage is running elsewhere; the message names its pid, host and start time.
        """
        if self._stages.get(stage_name):
            self._stages[stage_name] += 1
            try:
                yield self
            finally:
                self._stages[stage_name] -= 1
            return
        with self.db.stage_lock(self.id, stage_name):
            self._stages[stage_name] = 1
            try:
                yield self
            finally:
                self._stages.pop(stage_name, None)

    # ----------------------------------------------------------------------------- recovery
    def _leftovers(self) -> list[Path]:
        """What an interrupted writer leaves: staging and trash folders, hidden temporary files."""
        out: list[Path] = []
        with contextlib.suppress(OSError):
            for entry in os.scandir(self.path):
                name = entry.name
                if name.startswith((_STAGING, _TRASH)) or (name.startswith(".") and name.endswith(".tmp")):
                    out.append(Path(entry.path))
                elif entry.is_dir(follow_symlinks=False) and not name.startswith("."):
                    out.extend(self._tmp_files(Path(entry.path), depth=2 if name == _METADATA_DIR else 1))
        return out

    @staticmethod
    def _tmp_files(folder: Path, depth: int) -> list[Path]:
        out: list[Path] = []
        with contextlib.suppress(OSError):
            for entry in os.scandir(folder):
                if entry.name.startswith(".") and entry.name.endswith(".tmp"):
                    out.append(Path(entry.path))
                elif depth > 1 and entry.is_dir(follow_symlinks=False):
                    out.extend(Scan._tmp_files(Path(entry.path), depth - 1))
        return out

    def recover(self, *, wait_s: float = 0.0) -> bool:
        """Finish an interrupted commit and delete what a crash left behind.

        Takes the write lock (which does the work, see :meth:`lock`); if a live writer holds it,
        nothing is done (its staging data are not leftovers) unless ``wait_s`` > 0, in which case
        it waits that long for the writer.

        Returns
        -------
        bool
            True if there was anything to finish or clean, and it was done.

        Raises
        ------
        ScanLockedError
            ``wait_s`` > 0 and the writer kept the lock that long.
        """
        if self._lock_depth:
            return False
        try:
            index = self._read_index()
        except FileNotFoundError:
            return False
        if index.get(_COMMIT_KEY) is None and not self._leftovers():
            return False
        try:
            with self.lock(timeout_s=wait_s):
                pass
        except ScanLockedError:
            if wait_s > 0:
                raise
            return False
        return True

    def _finish_interrupted(self) -> None:
        """With the write lock held: redo a recorded commit, then delete leftovers of dead writers."""
        if not self.path.is_dir():
            return
        index = self._read_index()
        record = index.pop(_COMMIT_KEY, None)
        if record is not None:
            logger.warning("scan '%s': finishing a commit interrupted by a crash", self.id)
            self._apply(record)
            self._store_structure(index)
        leftovers = self._leftovers()
        for p in leftovers:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        if leftovers:
            logger.info("scan '%s': removed %d leftovers of an interrupted write", self.id, len(leftovers))
            _fsync_dir(self.path)

    # ---------------------------------------------------------------------------- commits
    def _apply(self, record: dict) -> None:
        """Do a commit record's renames (idempotent: a crash in here is finished by the next open)."""
        rec = CommitRecord.model_validate(record)
        trash = self.path / f"{_TRASH}{rec.id}"
        touched = {self.path}
        for n, (src, dst) in enumerate(rec.install):
            s, d = self.path / src, self.member_path(*dst.split("/"))
            if not os.path.lexists(s):
                continue  # installed before the crash
            if os.path.lexists(d):
                _mkdirs(trash)
                os.replace(d, trash / f"i{n}")
            _mkdirs(d.parent)
            os.replace(s, d)
            touched.add(d.parent)
        for n, dst in enumerate(rec.delete):
            d = self.member_path(*dst.split("/"))
            if os.path.lexists(d):
                _mkdirs(trash)
                os.replace(d, trash / f"d{n}")
                touched.add(d.parent)
        for folder in sorted(touched, key=lambda p: len(p.parts), reverse=True):
            _fsync_dir(folder)

    def _commit(self, txn: "_Transaction", structure: dict) -> None:
        """Make ``structure`` (the new listing) and the staged data current, old-or-new."""
        _sync_tree(txn.staging)  # every staged byte is durable before the commit point
        record = {"id": txn.id, "install": txn.installs, "delete": txn.deletes}
        pending = dict(structure)
        pending[_COMMIT_KEY] = record
        self._store_structure(pending)  # the commit point: one rename of files.json
        self._apply(record)  # its renames, folders fsynced
        # dropping the record needs no fsync: if a crash loses it, the next open replays the
        # (idempotent, already durable) renames and drops it again
        self._store_structure(structure, durable=False)
        shutil.rmtree(self.path / f"{_TRASH}{txn.id}", ignore_errors=True)
        shutil.rmtree(txn.staging, ignore_errors=True)

    # ------------------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def write_filesets(self, filesets: Mapping[str, dict | None] | Sequence[str], *,
                       replace: bool = True) -> Iterator[dict[str, "FilesetWriter"]]:
        """Write several whole filesets as one commit: all change together, or none does.

        Files and metadata go to a staging folder; when the block ends without an exception, one
        commit (see the module docstring) replaces every fileset named (data, per-file metadata,
        fileset metadata and its entry in ``files.json``). On an exception nothing changes.

        Parameters
        ----------
        filesets : mapping of str to dict, or sequence of str
            The fileset ids to (re)write, each with its fileset metadata (``metadata/<fileset>.json``).
        replace : bool
            If false and one of the filesets exists, raise :class:`StoreError` instead of replacing it.

        Yields
        ------
        dict of str to FilesetWriter
            One writer per fileset id.
        """
        mds = dict(filesets) if isinstance(filesets, Mapping) else {fid: None for fid in filesets}
        for fid in mds:
            _check_id("fileset", fid)
        with self.lock():
            if not replace:
                existing = [fid for fid in mds if self.has_fileset(fid)]
                if existing:
                    raise StoreError(f"scan '{self.id}' already has fileset '{existing[0]}'")
            txn = _Transaction(self)
            try:
                writers = {fid: FilesetWriter(fid, txn.staging / fid, md) for fid, md in mds.items()}
                yield writers
                structure = self._structure()
                for fid, w in writers.items():
                    txn.install_fileset(w)
                    entry = {"id": fid, "files": w.entries}
                    for i, fs in enumerate(structure["filesets"]):
                        if fs["id"] == fid:
                            structure["filesets"][i] = entry
                            break
                    else:
                        structure["filesets"].append(entry)
                self._commit(txn, structure)
            finally:
                shutil.rmtree(txn.staging, ignore_errors=True)

    @contextlib.contextmanager
    def write_fileset(self, fileset_id: str, *, metadata: dict | None = None,
                      replace: bool = True) -> Iterator["FilesetWriter"]:
        """Write a whole fileset atomically (one-fileset :meth:`write_filesets`).

        Parameters
        ----------
        fileset_id : str
            The fileset to (re)write.
        metadata : dict, optional
            Fileset metadata (``metadata/<fileset>.json``).
        replace : bool
            If false and the fileset exists, raise :class:`StoreError` instead of replacing it.
        """
        with self.write_filesets({fileset_id: metadata}, replace=replace) as writers:
            yield writers[fileset_id]

    def append_file(self, fileset_id: str, file_id: str, data: bytes, ext: str,
                    metadata: dict | None = None) -> "File":
        """Add (or replace) one file in a fileset as one commit, creating the fileset if needed.

        The data file and its metadata are staged, then listed by one commit: a crash at any
        point leaves either the old file with its old metadata or the new one with the new.
        """
        _check_id("fileset", fileset_id)
        _check_id("file", file_id)
        filename = check_name(f"{file_id}.{ext.lstrip('.')}" if ext else file_id)
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"file data must be bytes, got {type(data).__name__}")
        with self.lock():
            structure = self._structure()
            txn = _Transaction(self)
            try:
                for fs in structure["filesets"]:
                    if fs["id"] == fileset_id:
                        break
                else:
                    fs = {"id": fileset_id, "files": []}
                    structure["filesets"].append(fs)
                    if not self.member_path(_METADATA_DIR, f"{fileset_id}.json").exists():
                        txn.install_bytes(b"{}", f"{_METADATA_DIR}/{fileset_id}.json")
                txn.install_bytes(bytes(data), f"{fileset_id}/{filename}")
                md_target = f"{_METADATA_DIR}/{fileset_id}/{file_id}.json"
                if metadata is not None:
                    txn.install_bytes(_json_bytes(metadata), md_target)
                elif self.member_path(_METADATA_DIR, fileset_id, f"{file_id}.json").exists():
                    txn.deletes.append(md_target)
                files = fs.setdefault("files", [])
                for entry in files:
                    old = entry.get("file") or entry["id"]
                    if entry["id"] == file_id and old != filename:
                        txn.deletes.append(f"{fileset_id}/{old}")
                    elif entry["id"] != file_id and old == filename:
                        raise StoreError(f"fileset '{fileset_id}' of scan '{self.id}' already lists file name "
                                         f"'{filename}' under id '{entry['id']}'")
                fs["files"] = [f for f in files if f["id"] != file_id] + [{"id": file_id, "file": filename}]
                self._commit(txn, structure)
            finally:
                shutil.rmtree(txn.staging, ignore_errors=True)
        return File(self, fileset_id, file_id, filename)

    def delete_fileset(self, fileset_id: str) -> None:
        """Remove a fileset, its data and its metadata, as one commit."""
        _check_id("fileset", fileset_id)
        with self.lock():
            structure = self._structure()
            structure["filesets"] = [fs for fs in structure["filesets"] if fs["id"] != fileset_id]
            txn = _Transaction(self)
            for rel in (fileset_id, f"{_METADATA_DIR}/{fileset_id}", f"{_METADATA_DIR}/{fileset_id}.json"):
                if os.path.lexists(self.path / rel):
                    txn.deletes.append(rel)
            self._commit(txn, structure)


class _Transaction:
    """The staged side of one commit: files under ``SCAN/.staging-<id>/`` and their targets."""

    def __init__(self, scan: Scan) -> None:
        self.scan = scan
        self.id = uuid.uuid4().hex[:16]
        self.staging = scan.path / f"{_STAGING}{self.id}"
        self.installs: list[list[str]] = []
        self.deletes: list[str] = []
        self._n = 0

    def install_bytes(self, data: bytes, target: str) -> None:
        """Stage ``data`` (fsynced) to be renamed onto ``target`` (relative to the scan)."""
        _mkdirs(self.staging)
        self._n += 1
        name = f"f{self._n}"
        _write_new_file(self.staging / name, data)
        self.installs.append([f"{self.staging.name}/{name}", target])

    def install_fileset(self, writer: "FilesetWriter") -> None:
        fid = writer.fileset_id
        base = f"{self.staging.name}/{fid}"
        _write_new_file(writer.root / "fileset.json", _json_bytes(writer.metadata))
        self.installs.append([f"{base}/data", fid])
        self.installs.append([f"{base}/fileset.json", f"{_METADATA_DIR}/{fid}.json"])
        if writer.metadata_dir.exists():
            self.installs.append([f"{base}/metadata", f"{_METADATA_DIR}/{fid}"])
        elif os.path.lexists(self.scan.path / _METADATA_DIR / fid):
            self.deletes.append(f"{_METADATA_DIR}/{fid}")


class Fileset:
    """A named group of files in a scan (read side).

    Parameters
    ----------
    scan : Scan
        The scan.
    fileset_id : str
        The fileset's id.
    entries : list of dict
        Its files' entries from ``files.json``.
    """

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

    def _metadata_path(self) -> Path:
        return self.scan.member_path(_METADATA_DIR, f"{self.id}.json")

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        md = _read_metadata(self._metadata_path(), f"metadata of fileset '{self.id}' of scan '{self.scan.id}'")
        return _get_key(md, key, default)

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        with self.scan.lock():
            _write_json_atomic(self._metadata_path(), _merge_metadata(self.get_metadata(), data, value))


class File:
    """One file of a fileset (read side): bytes and metadata.

    Parameters
    ----------
    scan : Scan
        The scan.
    fileset_id : str
        The fileset's id.
    file_id : str
        The file's id in the fileset.
    filename : str
        Its name on disk.
    """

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
        """The file's bytes (the path is checked to stay inside the scan, links refused)."""
        path = self.scan.member_path(self.fileset_id, self.filename)
        try:
            if not stat.S_ISREG(os.stat(path).st_mode):
                raise StoreError(f"file '{self.filename}' of fileset '{self.fileset_id}' in scan '{self.scan.id}' "
                                 "is not a regular file; restore it or re-run the stage that wrote it")
            return path.read_bytes()
        except FileNotFoundError:
            raise StoreError(
                f"file '{self.filename}' of fileset '{self.fileset_id}' in scan '{self.scan.id}' is listed "
                f"but missing on disk; re-run the stage that wrote it"
            ) from None
        except OSError as err:
            raise StoreError(f"cannot read file '{self.filename}' of fileset '{self.fileset_id}' in scan "
                             f"'{self.scan.id}': {err.strerror}") from None

    def read_text(self) -> str:
        try:
            return self.read_raw().decode("utf-8")
        except UnicodeDecodeError:
            raise InputDataError(f"file '{self.filename}' of fileset '{self.fileset_id}' in scan '{self.scan.id}' "
                                 "is not UTF-8 text; re-run the stage that wrote it") from None

    def get_metadata(self, key: str | None = None, default: Any = None) -> Any:
        path = self.scan.member_path(_METADATA_DIR, self.fileset_id, f"{self.id}.json")
        md = _read_metadata(path, f"metadata of file '{self.id}' of scan '{self.scan.id}'")
        return _get_key(md, key, default)


class FilesetWriter:
    """Collects a fileset's files and metadata in a staging folder (see :meth:`Scan.write_filesets`).

    Parameters
    ----------
    fileset_id : str
        The fileset's id.
    staging : Path
        The staging folder written to.
    metadata : dict, optional
        The fileset's metadata.
    """

    def __init__(self, fileset_id: str, staging: Path, metadata: dict | None) -> None:
        self.fileset_id = fileset_id
        self.root = staging
        self.data_dir = staging / "data"
        self.metadata_dir = staging / "metadata"
        _mkdirs(self.data_dir)
        self.metadata: dict = dict(metadata or {})
        self.entries: list[dict] = []

    def write_raw(self, file_id: str, data: bytes, ext: str, metadata: dict | None = None) -> Path:
        """Add a file (fsynced at the commit); returns its staging path (valid until the block ends)."""
        _check_id("file", file_id)
        if any(e["id"] == file_id for e in self.entries):
            raise StoreError(f"file '{file_id}' written twice to fileset '{self.fileset_id}'")
        filename = check_name(f"{file_id}.{ext.lstrip('.')}" if ext else file_id)
        path = self.data_dir / filename
        _write_new_file(path, data)
        if metadata is not None:
            self.set_file_metadata(file_id, metadata)
        self.entries.append({"id": file_id, "file": filename})
        return path

    def set_file_metadata(self, file_id: str, metadata: dict) -> None:
        _check_id("file", file_id)
        _mkdirs(self.metadata_dir)
        path = self.metadata_dir / f"{file_id}.json"
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        _write_new_file(path, _json_bytes(metadata))

    def set_metadata(self, data: dict | str, value: Any = None) -> None:
        """Fileset metadata, merged."""
        self.metadata = _merge_metadata(self.metadata, data, value)


def stage(name: str) -> Callable[[F], F]:
    """Decorate a stage runner ``fn(scan, ...)`` so that it holds :meth:`Scan.stage_lock` ``name`` throughout.

    A second run of the same stage on the same scan fails at once with
    :class:`~leafprobe.errors.ScanLockedError` naming the running one (pid, host, since).

    Parameters
    ----------
    name : str
        The stage's name (the lock's name).
    """

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def run(scan: Scan, *args: Any, **kwargs: Any) -> Any:
            with scan.stage_lock(name):
                return fn(scan, *args, **kwargs)

        return run  # type: ignore[return-value]

    return decorate


def open_scan(scan_path: str | Path, *, create: bool = False) -> Scan:
    """Open ``DB/SCAN_ID`` (the parent folder is the database).

    With ``create=True`` the database is created if needed and the scan must not exist yet.
    Opening finishes a commit a crash interrupted and cleans its leftovers (:meth:`Scan.recover`).

    Parameters
    ----------
    scan_path : str or Path
        ``DB/SCAN_ID``.
    create : bool
        Create the scan (and the database) if missing.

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


def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def _copy_scan_tree(src: Path, dst: Path) -> None:
    """Copy a scan folder without following links out of it; only regular files and folders are copied.

    Raises
    ------
    StoreError
        A symbolic link points outside ``src`` (e.g. to ``/etc/shadow``).
    """
    root = os.path.realpath(src)
    _mkdirs(dst)
    for dirpath, dirnames, filenames in os.walk(src, followlinks=False):
        rel = Path(dirpath).relative_to(src)
        for name in list(dirnames) + filenames:
            p = Path(dirpath) / name
            if p.is_symlink():
                target = os.path.realpath(p)
                if not _inside(target, root):
                    raise StoreError(f"source scan '{src}': '{rel / name}' is a symbolic link to '{target}', outside "
                                     "the scan; refusing to import it (copy the real file into the scan instead)")
        for name in list(dirnames):
            p = Path(dirpath) / name
            if p.is_symlink() or (rel == Path(".") and name.startswith((_STAGING, _TRASH))):
                dirnames.remove(name)
                if p.is_symlink():
                    logger.warning("import: skipping linked folder '%s'", rel / name)
                continue
            _mkdirs(dst / rel / name)
        for name in filenames:
            p = Path(dirpath) / name
            if name.startswith(".") and name.endswith(".tmp"):
                continue
            real = Path(os.path.realpath(p))
            if not real.is_file():
                logger.warning("import: skipping '%s' (not a regular file)", rel / name)
                continue
            out = dst / rel / name
            shutil.copyfile(real, out, follow_symlinks=True)
            os.chmod(out, _FILE_MODE)


def import_scan(source: str | Path, db_path: str | Path, scan_id: str) -> Scan:
    """Copy a plantdb-layout scan folder into a database, atomically.

    The source must hold a valid ``files.json``; every file it lists must exist as a regular
    file inside the source. The copy is made in a hidden staging folder of the database and
    renamed into place, so an interrupted import leaves no partial scan behind. Symbolic links
    pointing outside the source are refused; other links are copied as the files they name.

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
        ``files.json`` is corrupt or invalid, lists files that are missing or outside the scan,
        or a link leaves the scan.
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
    src = Path(os.path.realpath(src))
    if (src / _FILES_JSON).is_symlink():
        raise StoreError(f"source scan '{src}': files.json is a symbolic link; refusing to import it")
    structure = _validate_index(_read_json(src / _FILES_JSON, "scan index"), f"source scan '{src}'")
    if structure.get(_COMMIT_KEY) is not None:
        raise StoreError(f"source scan '{src}' has an unfinished leafprobe commit; open it with leafprobe "
                         "(e.g. `leafprobe ls` of its database) before importing it")
    root = str(src)
    missing = []
    for fs in structure["filesets"]:
        for f in fs.get("files", []):
            p = src / fs["id"] / (f.get("file") or f["id"])
            if not p.is_file() or not _inside(os.path.realpath(p), root):
                missing.append(f"{fs['id']}/{f.get('file') or f['id']}")
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise StoreError(
            f"source scan '{src}' lists files that do not exist: {', '.join(missing[:3])}{more}; "
            "repair its files.json or copy the missing files"
        )
    _check_id("scan", scan_id)
    db = Database(db_path, create=True)
    final = db.path / scan_id
    if os.path.lexists(final):
        raise ScanExistsError(
            f"scan '{scan_id}' already exists in database '{db.path}'; choose another id or delete '{final}'"
        )
    db.clean_leftovers()
    staging = db.path / db_temp_name("import", scan_id)
    try:
        _copy_scan_tree(src, staging)
        _mkdirs(staging / _METADATA_DIR)
        os.rename(staging, final)
        _fsync_dir(db.path)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return Scan(db, scan_id)


def scan_summary(scan: Scan) -> dict:
    """What ``leafprobe ls`` shows of a scan: its filesets, file counts and completed stages.

    Parameters
    ----------
    scan : Scan
        The scan.
    """
    filesets = {fs.id: len(fs.list_files()) for fs in scan.get_filesets()}
    return {
        "id": scan.id,
        "images": filesets.get(IMAGES, 0),
        "stages": [PRODUCED_BY[f] for f in STAGE_FILESETS if f in filesets and f != CAMERAS and f != MASKS],
        "filesets": filesets,
        "simulated": GROUND_TRUTH in filesets,
    }


def list_scan_summaries(db: Database) -> list[dict]:
    """:func:`scan_summary` of every scan; a scan that cannot be read is listed with ``broken``: the reason.

    One corrupt scan never hides the others.

    Parameters
    ----------
    db : Database
        The database.
    """
    db.clean_leftovers()
    rows = []
    for scan_id in db.list_scans():
        try:
            rows.append(scan_summary(db.get_scan(scan_id)))
        except LeafprobeError as err:
            rows.append({"id": scan_id, "images": 0, "stages": [], "filesets": {}, "simulated": False,
                         "broken": str(err)})
    return rows

"""The real test data sets: where they are, how to fetch them, and their checksums.

The tests and benchmarks read real scans and a real fluorescence trace that nobody on the team
made (``../shared/data`` beside a developer's checkout). A user who clones the repository has no
such folder, so every file is listed with its SHA-256 in ``registry.txt`` beside this module (as
scikit-image does with pooch), and :func:`fetch` downloads what is missing:

- from a mirror that serves ``<base_url>/<data set>/<file>`` (``--url`` or ``LEAFPROBE_DATA_URL``),
  e.g. a lab server or ``python -m http.server`` in a copy of the folder;
- else from the data set's public archive where one exists (the ROMI sets, Zenodo record
  10379172). The Plant3DImager scans and the MultispeQ trace have no public archive of this
  layout: they come from a mirror or a local folder only.

:func:`locate` finds the data without downloading, in this order: ``LEAFPROBE_DATA_DIR``; the
``shared/data`` folder beside the checkout; the download cache (``LEAFPROBE_DATA_CACHE``, else
the user cache folder); ``LEAFPROBE_DATA_DIR``, when set, replaces the checkout's folder. A folder holds a data set when every file of its registry is there.
Every fetched file is checked against its SHA-256.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable, Iterable

from leafprobe.errors import InputDataError

logger = logging.getLogger(__name__)

__all__ = ["DATASETS", "Dataset", "FETCH_HINT", "cache_dir", "fetch", "locate", "locate_root", "missing_message", "registry"]

#: The command that brings the data, named in every message about missing data.
FETCH_HINT = "leafprobe data fetch"


@dataclass(frozen=True)
class Dataset:
    """One data set of the registry.

    Parameters
    ----------
    name : str
        Folder name, e.g. ``"romi-real_plant"``.
    description : str
        What it holds.
    licence : str
        Its licence and source.
    archive_url : str or None
        A public zip archive holding the folder (its top folder may have another name).
    archive_hash : str or None
        ``"md5:..."`` or ``"sha256:..."`` of that archive, when published.
    """

    name: str
    description: str
    licence: str
    archive_url: str | None = None
    archive_hash: str | None = None


_ZENODO = "https://zenodo.org/records/10379172/files/{}?download=1"

#: The data sets the tests and benchmarks use, by folder name.
DATASETS: dict[str, Dataset] = {
    d.name: d
    for d in (
        Dataset("chenopodium-20250728", "79 real views of a Chenopodium album, Plant3DImager rig",
                "Plant3DImager (Sony CSL Paris), MIT"),
        Dataset("chenopodium-20250729", "79 real views of a Chenopodium album, Plant3DImager rig",
                "Plant3DImager (Sony CSL Paris), MIT"),
        Dataset("multispeq-example-trace", "a real 90-point MultispeQ PAM trace and its published analysis",
                "Jan IngenHousz Institute, JII-MultispeQ-Protocols, MIT"),
        Dataset("romi-real_plant", "60 real views of an Arabidopsis thaliana, ROMI scanner",
                "ROMI plant-3d-vision test data, LGPL-3.0", _ZENODO.format("real_plant.zip"),
                "md5:982e75804aa9ef4078a97aac54bd892e"),
        Dataset("romi-virtual_plant", "18 rendered views of a virtual Arabidopsis with exact cameras and mesh",
                "ROMI plant-3d-vision test data, LGPL-3.0", _ZENODO.format("virtual_plant.zip")),
    )
}


def registry() -> dict[str, str]:
    """Every registered file (``"<data set>/<path>"``) with its ``"sha256:<hex>"``."""
    text = resources.files(__name__).joinpath("registry.txt").read_text(encoding="utf-8")
    out = {}
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            path, digest = line.rsplit(" ", 1)
            out[path] = digest
    return out


def _files(name: str, reg: dict[str, str]) -> dict[str, str]:
    prefix = name + "/"
    return {k: v for k, v in reg.items() if k.startswith(prefix)}


def cache_dir() -> Path:
    """The download folder: ``LEAFPROBE_DATA_CACHE``, else the user cache (``~/.cache/leafprobe/data``)."""
    env = os.environ.get("LEAFPROBE_DATA_CACHE")
    if env:
        return Path(env)
    import pooch

    return Path(pooch.os_cache("leafprobe")) / "data"


def _candidates() -> list[Path]:
    """Where to look: ``LEAFPROBE_DATA_DIR`` alone when set, else ``shared/data`` beside the checkout;
    then the download cache."""
    env = os.environ.get("LEAFPROBE_DATA_DIR")
    first = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"
    return [first, cache_dir()]


def missing_message(names: Iterable[str] | None = None) -> str:
    """The one-line explanation given when data sets are missing (the tests' skip reason).

    Parameters
    ----------
    names : iterable of str, optional
        The data sets that are needed (default: all).
    """
    names = list(DATASETS if names is None else names)
    places = ", ".join(str(p) for p in _candidates())
    return (f"real test data {', '.join(names)} not found (looked in {places}): run `{FETCH_HINT}` "
            f"(`{FETCH_HINT} --url MIRROR` for the sets without a public archive) or set LEAFPROBE_DATA_DIR")


def _complete(folder: Path, name: str, reg: dict[str, str]) -> bool:
    return folder.is_dir() and all((folder / rel).is_file() for rel in _files(name, reg))


def locate(name: str) -> Path | None:
    """The folder of data set ``name``, or None when no searched place holds all its files.

    Parameters
    ----------
    name : str
        Data set name, a key of :data:`DATASETS`.
    """
    if name not in DATASETS:
        raise InputDataError(f"unknown data set {name!r}; known: {', '.join(DATASETS)}")
    reg = registry()
    for root in _candidates():
        if _complete(root, name, reg):
            return root / name
    return None


def locate_root(names: Iterable[str] | None = None) -> Path | None:
    """The first searched folder that holds every data set of ``names`` (default: all), or None.

    Parameters
    ----------
    names : iterable of str, optional
        Data set names (default: all).
    """
    names = list(DATASETS if names is None else names)
    reg = registry()
    for root in _candidates():
        if all(_complete(root, n, reg) for n in names):
            return root
    return None


def fetch(names: Iterable[str] | None = None, *, base_url: str | None = None, dest: Path | None = None,
          progress: Callable[[int, int], None] | None = None) -> dict[str, Path]:
    """Download the data sets that are missing from ``dest``, checking every file's SHA-256.

    Parameters
    ----------
    names : iterable of str, optional
        Data set folder names (default: all of :data:`DATASETS`).
    base_url : str, optional
        A mirror serving ``<base_url>/<data set>/<file>``; default ``LEAFPROBE_DATA_URL``. Without
        one, a data set comes from its public archive, and one without an archive is refused.
    dest : Path, optional
        Where the data sets go (default :func:`cache_dir`).
    progress : callable, optional
        ``progress(done, total)`` over files.

    Returns
    -------
    dict
        Data set name -> its folder.

    Raises
    ------
    InputDataError
        Unknown data set, no source for it, a download that fails or a file whose checksum differs.
    """
    import pooch

    names = list(DATASETS if names is None else names)
    for n in names:
        if n not in DATASETS:
            raise InputDataError(f"unknown data set {n!r}; known: {', '.join(DATASETS)}")
    base_url = base_url or os.environ.get("LEAFPROBE_DATA_URL") or None
    dest = Path(dest) if dest is not None else cache_dir()
    reg = registry()
    todo = {n: _files(n, reg) for n in names}
    total = sum(len(f) for f in todo.values())
    done = 0
    out: dict[str, Path] = {}
    for name, files in todo.items():
        if _complete(dest, name, reg) and _verified(dest, files):
            out[name] = dest / name
            done += len(files)
            if progress:
                progress(done, total)
            continue
        if base_url:
            store = pooch.create(path=dest, base_url=base_url.rstrip("/") + "/", registry=files, retry_if_failed=1)
            for rel in files:
                try:
                    store.fetch(rel)
                except Exception as err:  # pooch raises requests' and its own errors
                    raise InputDataError(f"could not fetch {rel} from {base_url}: {err}; check the mirror "
                                         "(it must serve <url>/<data set>/<file>)") from None
                done += 1
                if progress:
                    progress(done, total)
        else:
            info = DATASETS[name]
            if info.archive_url is None:
                raise InputDataError(
                    f"data set {name!r} has no public archive; fetch it from a mirror with "
                    f"`{FETCH_HINT} --url BASE_URL` (LEAFPROBE_DATA_URL) or point LEAFPROBE_DATA_DIR at a copy")
            _fetch_archive(info, files, dest)
            done += len(files)
            if progress:
                progress(done, total)
        out[name] = dest / name
    return out


def _verified(root: Path, files: dict[str, str]) -> bool:
    import pooch

    return all(pooch.file_hash(str(root / rel)) == digest.split(":", 1)[1] for rel, digest in files.items())


def _fetch_archive(info: Dataset, files: dict[str, str], dest: Path) -> None:
    """Download ``info``'s zip, find the folder holding ``files.json``, copy the registered files."""
    import pooch

    with tempfile.TemporaryDirectory(prefix="leafprobe-fetch-") as tmp:
        try:
            members = pooch.retrieve(info.archive_url, known_hash=info.archive_hash, path=tmp,
                                     processor=pooch.Unzip(extract_dir="x"))
        except Exception as err:
            raise InputDataError(f"could not fetch {info.name} from {info.archive_url}: {err}") from None
        tops = sorted({Path(m).parent for m in members if Path(m).name == "files.json"}, key=lambda p: len(p.parts))
        if not tops:
            raise InputDataError(f"the archive of {info.name} holds no files.json; it is not a scan")
        src = tops[0]
        staging = dest / f".{info.name}.partial"
        shutil.rmtree(staging, ignore_errors=True)
        for rel, digest in files.items():
            inner = Path(rel).relative_to(info.name)
            source = src / inner
            if not source.is_file():
                raise InputDataError(f"the archive of {info.name} lacks {inner}")
            if pooch.file_hash(str(source)) != digest.split(":", 1)[1]:
                raise InputDataError(f"{inner} in the archive of {info.name} differs from the registry")
            target = staging / inner
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
        final = dest / info.name
        shutil.rmtree(final, ignore_errors=True)
        staging.rename(final)

"""The probe journal: an append-only record of what the robot did, kept in the scan.

Each event is one JSON object on its own line of ``journal.jsonl`` in fileset ``measurements``:
``{"time": ISO-8601 UTC, "session": str, "leaf_id": int | null, "step": str, "attempt": int, ...}``.
An event is appended only *after* the data it speaks of is durable in the store, so that the
journal never claims a measurement that is not on disk.

The file is **append-only**: recording an event appends one line (``O_APPEND``) and fsyncs it;
earlier lines are never rewritten. A crash in the middle of an append can leave a torn last line
(no newline, or not JSON): readers skip it with a warning, and the next writer cuts it off before
appending (nothing it says was ever acknowledged). A damaged line *before* the last one is real
corruption and is reported. The probe holds its stage lock while it writes the journal, so there
is one writer at a time.

Steps of one leaf, in order: ``start`` (the leaf's visit begins), ``photo`` (photo saved),
``trace`` (one location measured; repeated), ``done`` (the leaf is complete). Under the adaptive
policy a ``decision`` (``leaf_id``/``location`` chosen, or ``stop``; ``reason``, ``uncertainty``,
``cost_s``, ``elapsed_s``, ``measured``, ``overhead_s``) precedes every move, a leaf may be visited
again (a new ``attempt``), and a location the stereo check rejects is ``location-skipped``. Session events
(``leaf_id`` null): ``session-start``, ``session-end``, ``interrupted`` (with the error).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from leafprobe.artifacts import JOURNAL_SCHEMA, JournalEvent, journal_line, read_journal
from leafprobe.io import JOURNAL_EXT, JOURNAL_FILE_ID, parse_journal
from leafprobe.store import MEASUREMENTS, Scan


def read_events(scan: Scan) -> list[dict[str, Any]]:
    """The journal's complete events as dicts (validated by :func:`leafprobe.artifacts.read_journal`)."""
    return [e.model_dump(mode="json", by_alias=True, exclude_unset=True) for e in read_journal(scan)]

logger = logging.getLogger(__name__)

__all__ = ["Journal", "JOURNAL_FILE_ID", "read_events"]

@dataclass
class Journal:
    """The probe journal of a scan (see the module docstring for the format).

    Parameters
    ----------
    scan : Scan
        The scan whose ``measurements`` fileset holds the journal.
    session : str
        Id of the current acquisition run; every event carries it.
    """

    scan: Scan
    session: str
    events: list[dict[str, Any]] = field(default_factory=list)
    _checked: bool = field(default=False, repr=False)

    @classmethod
    def open(cls, scan: Scan, session: str) -> "Journal":
        """Load the existing journal of ``scan`` (if any) and continue it as ``session``."""
        return cls(scan, session, read_events(scan))

    def _path(self):
        """The journal file, listed (created empty) first if needed; a torn last line is cut off."""
        fs = self.scan.get_fileset(MEASUREMENTS) if self.scan.has_fileset(MEASUREMENTS) else None
        if fs is None or not fs.has_file(JOURNAL_FILE_ID):
            self.scan.append_file(MEASUREMENTS, JOURNAL_FILE_ID, b"", JOURNAL_EXT)
            fs = self.scan.get_fileset(MEASUREMENTS)
        f = fs.get_file(JOURNAL_FILE_ID)
        path = self.scan.member_path(MEASUREMENTS, f.filename)
        if not self._checked:
            data = f.read_raw()
            _, intact = parse_journal(self.scan, data)
            if intact < len(data):
                os.truncate(path, intact)
            self._checked = True
        return path

    def record(self, step: str, *, leaf_id: int | None = None, attempt: int = 1, **data: Any) -> dict:
        """Append an event as one line and fsync it (earlier lines are never rewritten).

        The event is validated by :class:`leafprobe.artifacts.JournalEvent` first (a field it does
        not know is refused); ``session-start`` events carry the journal's ``schema``.
        """
        fields = {"schema": JOURNAL_SCHEMA} if step == "session-start" else {}
        model = JournalEvent(**fields, time=datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                             session=self.session, leaf_id=leaf_id, step=step, attempt=attempt, **data)
        line = journal_line(model)
        event = json.loads(line)
        with self.scan.lock():
            fd = os.open(self._path(), os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)
        self.events.append(event)
        return event

    def done_leaves(self) -> set[int]:
        """Leaves whose visit completed (in any session)."""
        return {e["leaf_id"] for e in self.events if e.get("step") == "done" and e.get("leaf_id") is not None}

    def attempts(self, leaf_id: int) -> int:
        """How many visits of ``leaf_id`` were started so far."""
        return sum(1 for e in self.events if e.get("step") == "start" and e.get("leaf_id") == leaf_id)

    def sessions(self) -> list[str]:
        """Session ids in the order they started."""
        seen: list[str] = []
        for e in self.events:
            if e.get("session") not in seen:
                seen.append(e.get("session"))
        return seen

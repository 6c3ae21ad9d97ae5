"""The probe journal: an append-only record of what the robot did, kept in the scan.

Each event is one JSON object on its own line of ``journal.jsonl`` in fileset ``measurements``:
``{"time": ISO-8601 UTC, "session": str, "leaf_id": int | null, "step": str, "attempt": int, ...}``.
An event is appended only *after* the data it speaks of is durable in the store, so that the
journal never claims a measurement that is not on disk. The journal file itself is rewritten
atomically on every append (it is small: a few events per leaf).

Steps of one leaf, in order: ``start`` (the leaf's visit begins), ``photo`` (photo saved),
``trace`` (one location measured; repeated), ``done`` (the leaf is complete). Session events
(``leaf_id`` null): ``session-start``, ``session-end``, ``interrupted`` (with the error).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from leafprobe.errors import StoreError
from leafprobe.store import MEASUREMENTS, Scan

logger = logging.getLogger(__name__)

__all__ = ["Journal", "JOURNAL_FILE_ID"]

#: File id of the journal inside fileset ``measurements``.
JOURNAL_FILE_ID = "journal"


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

    @classmethod
    def open(cls, scan: Scan, session: str) -> "Journal":
        """Load the existing journal of ``scan`` (if any) and continue it as ``session``."""
        events: list[dict[str, Any]] = []
        if scan.has_fileset(MEASUREMENTS):
            fs = scan.get_fileset(MEASUREMENTS)
            if fs.has_file(JOURNAL_FILE_ID):
                for n, line in enumerate(fs.get_file(JOURNAL_FILE_ID).read_text().splitlines(), 1):
                    if not line.strip():
                        continue
                    try:
                        events.append(json.loads(line))
                    except json.JSONDecodeError:
                        raise StoreError(
                            f"line {n} of the probe journal of scan '{scan.id}' is corrupt; "
                            "restore it or delete fileset 'measurements' to start over"
                        ) from None
        return cls(scan, session, events)

    def record(self, step: str, *, leaf_id: int | None = None, attempt: int = 1, **data: Any) -> dict:
        """Append an event and write the journal atomically."""
        event = {
            "time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            "session": self.session,
            "leaf_id": leaf_id,
            "step": step,
            "attempt": attempt,
            **data,
        }
        self.events.append(event)
        text = "".join(json.dumps(e, separators=(",", ":")) + "\n" for e in self.events)
        self.scan.append_file(MEASUREMENTS, JOURNAL_FILE_ID, text.encode("utf-8"), "jsonl")
        return event

    def done_leaves(self) -> set[int]:
        """Leaves whose visit completed (in any session)."""
        return {e["leaf_id"] for e in self.events if e["step"] == "done" and e["leaf_id"] is not None}

    def attempts(self, leaf_id: int) -> int:
        """How many visits of ``leaf_id`` were started so far."""
        return sum(1 for e in self.events if e["step"] == "start" and e["leaf_id"] == leaf_id)

    def sessions(self) -> list[str]:
        """Session ids in the order they started."""
        seen: list[str] = []
        for e in self.events:
            if e["session"] not in seen:
                seen.append(e["session"])
        return seen

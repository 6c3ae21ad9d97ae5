"""``leafprobe export``: analysed measurements as a CSV table (one row per trace)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from leafprobe.cli._app import JsonOption, app, emit_json
from leafprobe.errors import ConfigError, FilesetMissingError
from leafprobe.store import Database, MARKER_FILE_NAME, open_scan


@app.command("export")
def export_cmd(  # numpydoc ignore=PR01
    path: Annotated[Path, typer.Argument(help="A scan (DB/SCAN_ID) or a whole database (DB).")],
    fmt: Annotated[str, typer.Option("--format", help="Output format (csv).")] = "csv",
    out: Annotated[Optional[Path], typer.Option("--out", help="Output file (default: standard output).")] = None,
    json_: JsonOption = False,
) -> None:
    """Export every analysed measurement: leaf, location, position, time, protocol, Fo, Fm, Fv/Fm,
    Fs, Fm', PhiPSII, NPQ, qP, qL, ETR, flags (units in the header). A database exports all its
    analysed scans and skips the others."""
    from leafprobe.fluorescence import export_rows, write_csv

    if fmt != "csv":
        raise ConfigError(f"--format {fmt!r} is not supported; use csv")
    if (path / MARKER_FILE_NAME).is_file():
        db = Database(path)
        rows, skipped = [], []
        for scan_id in db.list_scans():
            try:
                rows += export_rows(db.get_scan(scan_id))
            except FilesetMissingError:
                skipped.append(scan_id)
        if not rows:
            raise FilesetMissingError(f"no scan of database '{path}' has an analysis; run `leafprobe analyze DB/SCAN_ID`")
    else:
        rows, skipped = export_rows(open_scan(path)), []
    if out is None:
        if json_:
            raise ConfigError("--json needs --out FILE (standard output holds the CSV otherwise)")
        write_csv(rows, sys.stdout)
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", encoding="utf-8", newline="") as fh:
        write_csv(rows, fh)
    summary = {"out": str(out), "format": fmt, "rows": len(rows), "skipped_scans": skipped}
    if json_:
        emit_json(summary)
    else:
        typer.echo(f"wrote {len(rows)} rows to {out}" + (f" (skipped, not analysed: {', '.join(skipped)})" if skipped else ""))

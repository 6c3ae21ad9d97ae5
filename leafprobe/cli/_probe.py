"""``leafprobe probe``: execute the plan on the rig, leaf by leaf (journaled, resumable)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config, progress_bar
from leafprobe.errors import ConfigError


@app.command("probe")
def probe(
    scan: ScanArg,
    leaves: Annotated[Optional[str], typer.Option("--leaves", help="Comma-separated leaf ids (default: all planned).")] = None,
    fresh: Annotated[bool, typer.Option("--fresh", help="Delete earlier measurements and start over.")] = False,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Photograph and measure every planned leaf; an interrupted run resumes where it stopped."""
    from leafprobe.acquisition import run_probe

    cfg = get_config(config)
    wanted = None
    if leaves:
        try:
            wanted = [int(v) for v in leaves.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"--leaves takes comma-separated leaf ids, got {leaves!r}") from None
    with progress_bar("probing leaves", enabled=not json_) as bar:
        result = run_probe(scan, cfg, leaves=wanted, fresh=fresh, progress=bar)
    if json_:
        emit_json(result)
    else:
        typer.echo(f"measured leaves {result['measured']} ({result['traces']} traces, {result['photos']} photos)"
                   + (f"; already done: {result['skipped_done']}" if result["skipped_done"] else "")
                   + (f"; unreachable: {result['unreachable']}" if result["unreachable"] else ""))

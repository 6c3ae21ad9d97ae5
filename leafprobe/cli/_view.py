"""``leafprobe view``: serve the web viewer on this machine."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer

from leafprobe.cli._app import app
from leafprobe.store import Database


@app.command("view")
def view(
    db: Annotated[Path, typer.Argument(help="The database folder (holds the romidb marker).")],
    scan: Annotated[Optional[str], typer.Option("--scan", help="Scan id shown first.")] = None,
    host: Annotated[str, typer.Option("--host", help="Address to bind (default: this machine only).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port.")] = 8050,
    allow_host: Annotated[Optional[List[str]], typer.Option(
        "--allow-host", help="Another host name the browser may use for this machine (the Host header is "
        "checked: other names are refused, against DNS rebinding); repeatable.")] = None,
) -> None:  # numpydoc ignore=PR01
    """Serve the viewer: the cloud coloured by leaf stress, leaf photos and traces."""
    from leafprobe.rcom import is_loopback
    from leafprobe.viewer import create_app

    if not is_loopback(host):
        typer.echo(f"WARNING: the viewer is bound to {host}: anyone who can reach this machine sees the scans "
                   "(it has no login)", err=True)
    dash_app = create_app(Database(db), scan_id=scan, host=host, extra_hosts=allow_host or ())
    typer.echo(f"leafprobe viewer on http://{host}:{port}/  (Ctrl-C to stop)", err=True)
    dash_app.run(host=host, port=port, debug=False)

"""``leafprobe view``: serve the web viewer on this machine."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from leafprobe.cli._app import app
from leafprobe.store import Database


@app.command("view")
def view(
    db: Annotated[Path, typer.Argument(help="The database folder (holds the romidb marker).")],
    scan: Annotated[Optional[str], typer.Option("--scan", help="Scan id shown first.")] = None,
    host: Annotated[str, typer.Option("--host", help="Address to bind (default: this machine only).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port.")] = 8050,
) -> None:  # numpydoc ignore=PR01
    """Serve the viewer: the cloud coloured by leaf stress, leaf photos and traces."""
    from leafprobe.viewer import create_app

    dash_app = create_app(Database(db), scan_id=scan)
    typer.echo(f"leafprobe viewer on http://{host}:{port}/  (Ctrl-C to stop)", err=True)
    dash_app.run(host=host, port=port, debug=False)

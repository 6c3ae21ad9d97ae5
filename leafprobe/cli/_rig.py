"""``leafprobe rig check``: connect every configured device and try it (the rig self-test)."""

from __future__ import annotations

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, app, emit_json, get_config, new_typer

rig_app = new_typer("The robot itself: `rig check` connects every configured device and tries it.")
app.add_typer(rig_app, name="rig")


@rig_app.command("check")
def check(
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Check every device of the rig: firmware, homing, travel, gimbal flip, a test photo, the Ambit's
    self-test, a dark reading and a flash, the RCOM nodes. Exit code 1 when a step fails."""
    from leafprobe.acquisition import run_rig_check

    cfg = get_config(config)
    report = run_rig_check(cfg)
    if json_:
        emit_json(report.to_dict())
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="leafprobe rig check", show_lines=False)
        for col in ("device", "step", "result", "detail", "fix"):
            table.add_column(col, overflow="fold")
        colours = {"pass": "green", "fail": "bold red", "skip": "yellow"}
        for r in report.results:
            table.add_row(r.device, r.step, f"[{colours[r.status]}]{r.status.upper()}[/]", r.detail, r.fix)
        console = Console()
        console.print(table)
        n_fail = len(report.failures)
        console.print("all steps passed" if report.ok else f"{n_fail} step(s) failed: "
                      + ", ".join(f"{r.device}/{r.step}" for r in report.failures))
    if not report.ok:
        raise typer.Exit(1)

"""``leafprobe plan``: leaf poses, collision-free paths and the leaf order of a scan."""

from __future__ import annotations

from enum import Enum
from typing import Annotated

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config
from leafprobe.store import LEAVES, open_scan


class _Order(str, Enum):
    optimal = "optimal"
    baseline = "baseline"
    azimuth = "azimuth"


@app.command("plan")
def plan_cmd(
    scan: ScanArg,
    order: Annotated[_Order, typer.Option("--order", help="Leaf order: optimal (least travel), baseline "
                                          "(leaf ids) or azimuth (around the plant).")] = _Order.optimal,
    plot: Annotated[bool, typer.Option("--plot", help="Also write plan.png (top and side views).")] = False,
    leaves_from: Annotated[str, typer.Option("--leaves-from", help="Fileset holding leaves.json "
                                             "(ground_truth: plan from a simulated scan's truth).")] = LEAVES,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Plan photo and sensor poses for every leaf and the collision-free moves between them."""
    from leafprobe.planning import plan

    cfg = get_config(config)
    s = open_scan(scan)
    summary = plan(s, cfg, order=order.value, plot=plot, leaves_from=leaves_from)
    if json_:
        emit_json({"scan": str(s.path), **summary.model_dump()})
        return
    typer.echo(f"planned {len(summary.targets)} leaves ({summary.segments} moves, "
               f"{summary.path_length_m:.2f} m, about {summary.estimated_seconds / 60:.1f} min) "
               f"into {s.path / 'plan' / 'plan.json'}")
    for u in summary.unreachable:
        typer.echo(f"  unreachable: {u.message}", err=True)

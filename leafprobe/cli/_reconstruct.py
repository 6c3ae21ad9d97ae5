"""``leafprobe reconstruct``: masks, cameras, space carving and the surface point cloud of a scan."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, ScanArg, app, emit_json, get_config, progress_bar
from leafprobe.config import DEFAULT_CONFIG_NAME
from leafprobe.errors import ConfigError
from leafprobe.store import open_scan

_POSES = ("robot", "colmap", "cameras")


@app.command("reconstruct")
def reconstruct_cmd(
    scan: ScanArg,
    poses: Annotated[str, typer.Option("--poses", help="Camera source: robot (kinematics, default; "
                                       "self-calibrated from the silhouettes when they fit badly, COLMAP when "
                                       "that does not help), colmap (structure from motion aligned to the "
                                       "robot), or cameras (reuse the scan's cameras fileset, else the cameras "
                                       "ROMI stores in each image's metadata).")] = "robot",
    voxel_mm: Annotated[Optional[float], typer.Option("--voxel-mm", help="Voxel edge in mm (default: "
                                                      "reconstruct.voxel_mm of the configuration, 1.0).")] = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Reconstruct a scan: writes filesets 'masks', 'cameras' and 'pointcloud' (PointCloud.ply, voxels.npz).

    The rig (camera intrinsics and head kinematics) comes from --config (or ./leafprobe.toml) when
    given, else from the scan's own metadata (simulated and leafprobe scans record it).
    """
    if poses not in _POSES:
        raise ConfigError(f"--poses must be one of {', '.join(_POSES)}; got {poses!r}")
    from leafprobe.perception import reconstruct

    cfg = get_config(config)
    params = cfg.reconstruct
    if voxel_mm is not None:
        if not voxel_mm > 0:
            raise ConfigError(f"--voxel-mm must be positive, got {voxel_mm}")
        params = params.model_copy(update={"voxel_mm": float(voxel_mm)})
    explicit = config is not None or Path(DEFAULT_CONFIG_NAME).is_file()
    s = open_scan(scan)
    with progress_bar(f"reconstruct {s.id}", enabled=not json_) as tick:
        summary = reconstruct(s, cfg.model_copy(update={"reconstruct": params}), poses=poses,
                              rig_from="config" if explicit else "scan", progress=tick).to_dict()
    if json_:
        emit_json(summary)
        return
    sec = summary["seconds"]
    typer.echo(f"{summary['points']} points ({summary['voxels']} voxels of {summary['voxel_mm']:g} mm) "
               f"from {summary['views_used']}/{summary['views']} views, poses {summary['poses']}, "
               f"{sec['total']:.1f} s")
    typer.echo("  " + ", ".join(f"{k} {v:.2f} s" for k, v in sec.items() if k != "total"))
    if summary["excluded"]:
        typer.echo(f"  excluded views: {', '.join(summary['excluded'])}")
    fit = summary["fit"]
    verdict = "fits" if fit["fits"] else f"FITS BADLY (below {fit['threshold_scan']:g})"
    typer.echo(f"  fit score {fit['score']:.3f} ({verdict}): mask covered by the hull {fit['coverage_median']:.3f}, "
               f"hull inside the mask {fit['precision_median']:.3f} (medians over views)")
    if fit["bad_views"]:
        typer.echo(f"  views that fit badly (< {fit['threshold_view']:g}): {', '.join(fit['bad_views'])}")
    sc = summary.get("self_calibration")
    if sc:
        typer.echo(f"  self-calibrated: pan zero {sc['pan_zero_deg']:.2f} deg, fixed tilt {sc['tilt_zero_deg']:.2f} deg, "
                   f"roll {sc['camera_roll_deg']:.2f} deg, pan axis tilt {sc['pan_axis_tilt_deg']} deg; per-view "
                   f"corrections median {sc['view_correction_deg']['median']:.2f} deg (max "
                   f"{sc['view_correction_deg']['max']:.2f})")
    if summary.get("fallback"):
        typer.echo(f"  COLMAP ran because the robot poses did not fit: {summary['fallback']['reason']}")
    typer.echo(f"  {s.path / summary['ply']}")

"""``ddnd-deploy evaluate``: the seven depth metrics of a checkpoint on a dataset."""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.command("evaluate")
@click.argument("checkpoint", type=click.Path(exists=True))
@click.option("--data", default="synthetic", show_default=True,
              help="synthetic (held-out procedural scenes) | kitti:ROOT (Eigen test) | folder:PATH (with depth/)")
@click.option("--preset", default=None, help="Lite-Mono variant, when CHECKPOINT is an official weights folder.")
@click.option("--height", type=int, default=None, help="Input height (default: the checkpoint's).")
@click.option("--width", type=int, default=None, help="Input width (default: the checkpoint's).")
@click.option("--eval-scenes", default=16, show_default=True, type=click.IntRange(1), help="Held-out scenes (synthetic).")
@click.option("--untrained", is_flag=True, help="Add a row for the same network freshly initialised (seed 0).")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
def evaluate(checkpoint, data, preset, height, width, eval_scenes, untrained, as_json):
    """Depth metrics (abs_rel, sq_rel, rmse, rmse_log, a1..a3) with per-image median scaling.

    Depth is capped to the dataset's range: 1e-3..80 m with the Garg/Eigen crop for KITTI,
    0.1..20 m for procedural indoor scenes and folders.
    """
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.depth_metrics import format_table
    from ddnd_deploy.train.evaluation import evaluate_checkpoint

    result = evaluate_checkpoint(checkpoint, data, preset, height, width, eval_scenes, untrained)
    if as_json:
        payload = dict(result["model"])
        payload.update({"data": result["data"], "depth_range": result["depth_range"]})
        if untrained:
            payload["untrained"] = result["untrained"]
        click.echo(json.dumps(payload, indent=2, sort_keys=True))
        return
    rows = {}
    if untrained:
        rows["untrained"] = result["untrained"]
    rows[Path(checkpoint).name[-28:]] = result["model"]
    lo, hi = result["depth_range"]
    click.echo(f"data: {result['data']}, depth capped to {lo:g}..{hi:g} m, per-image median scaling")
    click.echo(format_table(rows))

"""ddnd-deploy simulate: closed-loop obstacle avoidance, float versus int8, in procedural scenes."""

from __future__ import annotations

import tempfile
from pathlib import Path

import click

from ddnd_deploy.cli.options import emit_json, json_option, log, resolve_source

REPO = Path(__file__).resolve().parents[2]


@click.command()
@click.argument("checkpoint", required=False, type=click.Path(path_type=Path))
@click.option("--preset", default=None, help="A preset instead of a checkpoint (untrained weights).")
@click.option("--qdq", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None,
              help="The int8 QDQ model (default: export + quantize the checkpoint on calib/).")
@click.option("--calib", type=click.Path(path_type=Path, exists=True), default=REPO / "calib", show_default="calib")
@click.option("--scenes", type=int, default=10, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Picks the block of held-out scenes.")
@click.option("--steps", type=int, default=60, show_default=True)
@click.option("--speed", type=float, default=0.3, show_default=True, help="m/s")
@click.option("--dt", type=float, default=0.5, show_default=True, help="Control period, s.")
@click.option("--blockers", type=int, default=2, show_default=True, help="Pillars put in the way of each start.")
@click.option("--lambda-avoid", type=float, default=3.0, show_default=True)
@click.option("--c-avoid", type=float, default=1.0, show_default=True,
              help="The paper flies with 0.1; in these scenes 0.1 collides 4 times in 10 even with exact depth.")
@click.option("--hfov", type=float, default=80.0, show_default=True, help="Camera horizontal FOV (deg), also sigma.")
@click.option("--executors", default="float,int8", show_default=True, help="Comma list of float, int8, truth (the renderer's exact depth).")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("reports"), show_default=True)
@click.option("--no-figures", is_flag=True)
@json_option
def simulate(checkpoint, preset, qdq, calib, scenes, seed, steps, speed, dt, blockers, lambda_avoid, c_avoid, hfov,
             executors, output, no_figures, as_json):
    """Fly float and int8 depth through seeded scenes; report collisions, clearance and distance."""
    from ddnd_deploy.control.arbitration import ControlConfig
    from ddnd_deploy.errors import DDNDError
    from ddnd_deploy.nn.checkpoint import load_model
    from ddnd_deploy.sim.estimators import FloatEstimator, OracleEstimator, TruthEstimator
    from ddnd_deploy.sim.run import simulate as run_simulation
    from ddnd_deploy.sim.world import FlightConfig

    if scenes < 1:
        raise DDNDError("--scenes must be at least 1")
    names = [n.strip() for n in executors.split(",") if n.strip()]
    unknown = set(names) - {"float", "int8", "truth"}
    if unknown or not names:
        raise DDNDError(f"--executors takes a comma list of float, int8, truth (got {executors!r})")
    source, preset = resolve_source(checkpoint, preset)
    model, cfg = load_model(source, preset=preset)
    estimators = []
    for name in names:
        if name == "float":
            estimators.append(FloatEstimator(model))
        elif name == "int8":
            estimators.append(OracleEstimator(_int8_graph(model, cfg, qdq, calib)))
        else:
            estimators.append(TruthEstimator())
    from ddnd_deploy.fileio import output_set

    with output_set(output):  # simulate.{md,json} and the figures appear together or not at all
        summary = run_simulation(
            estimators, scenes, seed, cfg.height, cfg.width,
            FlightConfig(speed=speed, dt=dt, steps=steps, blockers=blockers),
            ControlConfig(hfov_deg=hfov, c_avoid=c_avoid, lambda_avoid=lambda_avoid),
            output, figures=not no_figures, progress=log,
        )
    if as_json:
        emit_json({k: v for k, v in summary.items() if k != "per_scene"})
        return
    click.echo(f"{'executor':10s} {'collisions':>11s} {'min clear (m)':>14s} {'distance (m)':>13s}")
    for name, t in summary["totals"].items():
        click.echo(f"{name:10s} {t['collisions']:>5d} / {summary['scenes']:<3d} {t['min_clearance_m']:14.3f} "
                   f"{t['distance_m']:13.1f}")
    click.echo(f"wrote {output / 'simulate.md'}")


def _int8_graph(model, cfg, qdq, calib):
    from ddnd_deploy.quant.lower import lower_qdq

    if qdq is not None:
        return lower_qdq(qdq)
    from ddnd_deploy.export.onnx_export import export_onnx
    from ddnd_deploy.quant.api import quantize_model

    with tempfile.TemporaryDirectory() as tmp:
        log("exporting and quantizing the model for the int8 flights")
        export_onnx(model, cfg, Path(tmp) / "m.onnx")
        quantize_model(Path(tmp) / "m.onnx", calib, Path(tmp) / "m.int8.onnx", progress=False)
        return lower_qdq(Path(tmp) / "m.int8.onnx")

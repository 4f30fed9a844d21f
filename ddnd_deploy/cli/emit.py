"""ddnd-deploy emit: the C of a QDQ model (network, control, GAP8 application, host harness)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ddnd_deploy.cli.options import POSITIVE, SIZE, FiniteFloat, resolve_source, rounding_option
from ddnd_deploy.emit.link import sdk_missing
from ddnd_deploy.errors import CheckFailed, DDNDError
from ddnd_deploy.fileio import check_output, check_replaceable, resolve_output_dir


@click.command()
@click.argument("model", type=click.Path(path_type=Path, exists=True, dir_okay=False))
@click.option("--target", default="gap8", show_default=True, help="Application target (gap8).")
@click.option("-o", "--output-dir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("build/gap8"), show_default=True, help="Folder for the C sources.")
@click.option("--planner", type=click.Choice(["greedy", "naive"]), default="greedy", show_default=True,
              help="Activation arena planner (ddnd_deploy.plan.memory.plan_memory).")
@click.option("--height", type=SIZE, default=None, help="Emit the same model at this input height.")
@click.option("--width", type=SIZE, default=None, help="Emit the same model at this input width.")
@click.option("--checkpoint", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None,
              help="The checkpoint MODEL was exported from, re-exported for another --height/--width and "
                   "quantized with MODEL's scales, zero points and weight rounding [default: models/ddnd.pt].")
@click.option("--output", "output_name", default=None, help="Graph output the entry point returns (default: the first, disp_0).")
@click.option("--hfov", type=FiniteFloat(0.0, 180.0, open_low=True), default=87.0, show_default=True, help="Camera horizontal field of view, degrees (also sigma).")
@click.option("--c-avoid", type=POSITIVE, default=None,
              help="Depth gain c_avoid (1/m) [default: 0.1; with --flying-law the flying law's].")
@click.option("--lambda-avoid", type=POSITIVE, default=None,
              help="Yaw-rate gain lambda_avoid (1/s) [default: 1.0; with --flying-law the flying law's].")
@click.option("--flying-law", is_flag=True,
              help="simulate's flying law (speed law, tie-break, low-pass, commit, their gains) instead of the "
                   "paper's arbitration alone.")
@click.option("--cruise-speed", type=POSITIVE, default=0.3, show_default=True,
              help="Forward speed (m/s) at speed factor 1: the application sends factor * this.")
@click.option("--window", type=click.IntRange(1, 1024), default=10, show_default=True, help="Obstacle-map pooling window.")
@click.option("--camera", type=click.Choice(["grey", "bayer"]), default=None,
              help="The HM01B0 the GAP8 application reads: grey (the monochrome sensor), or bayer (the colour "
                   "sensor's raw RGGB frame: for a grey model each input pixel the mean of a 2x2 quad, "
                   "docs/flying.md; for an RGB model each quad one R, G, B pixel, docs/inputs.md) "
                   "[default: grey for a one-channel model, bayer for an RGB one].")
@click.option("--check", type=click.Choice(["none", "host", "asan", "rv32"]), multiple=True,
              help="Build and compare with the oracle on --frames (repeatable).")
@click.option("--frames", type=click.Path(path_type=Path, exists=True), default=None,
              help="Image folder for --check (frames resized to the model input).")
@rounding_option
@click.option("--link/--no-link", default=None, envvar="DDND_EMIT_LINK",
              help="Link the GAP8 image with the GAP SDK and check its real L2 and L1 use (exit 3 when it "
                   "does not fit) [default: when the SDK is set up; without it the plan's estimate].")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def emit(model, target, output_dir, planner, height, width, checkpoint, output_name, hfov, c_avoid, lambda_avoid,
         flying_law, cruise_speed, window, camera, check, frames, rounding, link, as_json):
    """Write integer-only C for MODEL (a QDQ ONNX) into OUTPUT_DIR: weights, ddnd_network.{c,h},
    ddnd_control, the GAP8 PMSIS application and the host harness (host/)."""
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.control.arbitration import ControlConfig
    from ddnd_deploy.control.law import FLYING_LAW
    from ddnd_deploy.emit.writer import MARKER, emit as emit_c
    from ddnd_deploy.quant.lower import lower_qdq

    checks = [c for c in check if c != "none"]
    if checks and frames is None:  # every option is checked before the folder is touched
        raise DDNDError("--check needs --frames DIR with images to run the C on")
    check_output(output_dir, [model, frames, checkpoint], replaces_folder=True)
    check_replaceable(resolve_output_dir(output_dir), MARKER)
    if height or width:         # the checkpoint re-exported at that size with MODEL's quantization
        from ddnd_deploy.graph_source import is_qdq, load_intgraph, read_onnx

        if not is_qdq(read_onnx(model)):
            raise DDNDError(f"emit --height/--width takes a QDQ model; {model.name} is a float ONNX: "
                            "quantize it first")
        if checkpoint is None:
            checkpoint, _ = resolve_source(None, None)
        graph = load_intgraph(model, height, width, checkpoint, rounding=rounding)
    else:
        graph = lower_qdq(model, rounding=rounding)
    if camera is None:
        camera = "bayer" if graph.tensors[graph.inputs[0]].shape[1] == 3 else "grey"
    law = dict(FLYING_LAW) if flying_law else dict(c_avoid=0.1, lambda_avoid=1.0)
    law.update({k: v for k, v in (("c_avoid", c_avoid), ("lambda_avoid", lambda_avoid)) if v is not None})
    cfg = ControlConfig(hfov_deg=hfov, window=window, cruise_speed=cruise_speed, **law)
    if link and sdk_missing():
        raise DDNDError(f"emit --link: {sdk_missing()}")
    memory = {}
    files = emit_c(graph, output_dir, target, cfg, planner, output=output_name,
                   model_name=model.name, link=memory if link is not False else None, camera=camera)
    summary = {"output_dir": str(output_dir), "files": [str(f) for f in files],
               "nodes": len(graph.nodes), "macs": graph.macs, "param_bytes": graph.param_bytes,
               "rounding": graph.rounding}
    if memory:
        summary["memory"] = memory
        if memory["kind"] == "linked":
            click.echo(f"linked GAP8 image: L2 {memory['l2_used_bytes']:,} B used ({memory['l2_static_bytes']:,} B static + "
                       f"{memory['l2_runtime_heap_bytes']:,} B runtime heap), {memory['l2_free_bytes']:,} B free; L1 {memory['l1_static_bytes']:,} B static + "
                       f"{memory['l1_block_bytes']:,} B block + {memory['l1_stacks_bytes']:,} B stacks/runtime, "
                       f"{memory['l1_free_bytes']:,} B free"
                       + (f" (planned for {memory['planned_l2_bytes']:,} B of L2: the estimate undercounted the "
                          "image)" if "planned_l2_bytes" in memory else ""), err=True)
        else:
            click.echo(f"L2 check: the plan's estimate ({memory['l2_used_bytes']:,} B used, "
                       f"{memory['l2_free_bytes']:,} B free), not a linked image: {memory['why']}", err=True)
    if checks:
        import numpy as np

        from ddnd_deploy.data.frames import load_frames
        from ddnd_deploy.emit.check import compare_with_oracle

        _, channels, h, w = graph.tensors[graph.inputs[0]].shape
        imgs, _ = load_frames(frames, h, w, limit=2, channels=channels)
        for c in checks:
            entry = compare_with_oracle(output_dir, graph, list(imgs), c,
                                        count_instructions=c == "rv32")
            entry.pop("outputs")
            summary[f"c_{c}"] = entry
            click.echo(f"{c}: bit_exact={entry['bit_exact']}", err=True)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
    else:
        click.echo(f"wrote {len(files)} files to {output_dir} ({len(graph.nodes)} nodes, "
                   f"{graph.macs} MACs, {graph.param_bytes} parameter bytes, {graph.rounding} rounding)")
        for k, v in summary.items():
            if k.startswith("c_"):
                click.echo(f"{k}: {json.dumps(v, sort_keys=True)}")
    failed = [c for c in checks if summary[f"c_{c}"]["bit_exact"] is not True]
    if failed:
        bad = ", ".join(f"{c} ({summary[f'c_{c}']['mismatched_elements']} elements)" for c in failed)
        raise CheckFailed(f"emit --check: the C in {output_dir} differs from the oracle on {bad}; "
                          "the sources are kept for debugging")

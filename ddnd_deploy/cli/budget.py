"""ddnd-deploy budget: does the network fit the target, and how fast will it run."""

from __future__ import annotations

from pathlib import Path

import click

from ddnd_deploy.cli.options import SIZE, rounding_option


@click.command()
@click.argument("model", required=False, type=click.Path(path_type=Path))
@click.option("--target", default="gap8", show_default=True, help="Shipped profile name (gap8, gap9) or a .toml path.")
@click.option("--height", type=SIZE, default=None, help="Re-plan the same model family at this input height.")
@click.option("--width", type=SIZE, default=None, help="Re-plan the same model family at this input width.")
@click.option("--preset", default=None, help="Model family when MODEL is absent or lacks ddnd.config metadata (default ddnd).")
@click.option("--planner", type=click.Choice(["greedy", "naive"]), default="greedy", show_default=True,
              help="Activation offset planner.")
@click.option("--elf", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None,
              help="rv32 build of the emitted C: its .text replaces the code-size estimate.")
@click.option("--measured", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None,
              help="JSON {layer: measured cycles}: write a recalibrated target TOML beside the reports.")
@click.option("-o", "--output-dir", type=click.Path(path_type=Path, file_okay=False), default=Path("reports"),
              show_default=True, help="Folder for the Markdown and JSON reports.")
@rounding_option
@click.option("--json", "as_json", is_flag=True, help="Print the budget as JSON to stdout.")
def budget(model, target, height, width, preset, planner, elf, measured, output_dir, rounding, as_json):
    """Memory plan, parameter bytes, L1 tiles, placement and latency of MODEL on a target.

    MODEL is a QDQ ONNX (planned from its integer graph) or a float ONNX (from its shapes);
    without it the preset is exported and planned. Exits 3 when the model does not fit.
    """
    from ddnd_deploy.budget.budget import compute_budget
    from ddnd_deploy.budget.report import render_table, to_json, write_reports
    from ddnd_deploy.budget.source import load_layers
    from ddnd_deploy.fileio import check_output, output_set, write_text
    from ddnd_deploy.targets import load_target

    check_output(output_dir, [model, elf, measured])
    profile = load_target(target)
    graph = load_layers(model, height, width, preset, rounding)
    result = compute_budget(graph, profile, elf=str(elf) if elf else None, strategy=planner)
    with output_set(output_dir):  # the reports (and the recalibrated TOML) appear together or not at all
        paths = write_reports(result, output_dir)
        if measured is not None:
            from ddnd_deploy.budget.calibrate import calibration_factors, load_measured, recalibrated_toml

            factors = calibration_factors(result, load_measured(measured))
            toml_path = output_dir / f"{profile.name}-recalibrated.toml"
            write_text(toml_path, recalibrated_toml(profile, factors, measured.name))
            result["calibration"] = {"factors": factors, "toml": str(toml_path)}
            paths.append(toml_path)
    if as_json:
        click.echo(to_json(result), nl=False)
    else:
        click.echo(render_table(result), nl=False)
    for p in paths:
        click.echo(f"wrote {p}", err=True)

"""ddnd-deploy info: parameters, MACs and activation sizes."""

from __future__ import annotations

import click

from ddnd_deploy.cli.options import emit_json, json_option, model_source, resolve_source


@click.command()
@model_source
@json_option
def info(checkpoint, preset, height, width, as_json):
    """Parameters (encoder, decoder, total), float32 bytes, MACs per layer and activation sizes."""
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.nn.checkpoint import load_model
    from ddnd_deploy.nn.profile import model_summary

    source, preset = resolve_source(checkpoint, preset)
    model, cfg = load_model(source, preset=preset, height=height, width=width)
    summary = model_summary(model, cfg)
    if as_json:
        emit_json(summary)
        return
    p = summary["params"]
    click.echo(f"model    {cfg.preset}  input 1x{cfg.in_chans}x{cfg.height}x{cfg.width}")
    click.echo(f"params   encoder {p['encoder']:,}  decoder {p['decoder']:,}  total {p['total']:,}")
    click.echo(f"float32  {summary['float32_bytes']:,} bytes")
    click.echo(f"MACs     {summary['macs']:,}")
    click.echo("")
    click.echo(f"{'layer':58s} {'type':18s} {'output':>18s} {'params':>9s} {'MACs':>13s}")
    for row in summary["layers"]:
        if row["params"] == 0 and row["macs"] == 0 and row["type"] not in ("AvgPool2d",):
            continue
        shape = "x".join(str(d) for d in row["output_shape"][1:])
        click.echo(f"{row['name']:58s} {row['type']:18s} {shape:>18s} {row['params']:>9,} {row['macs']:>13,}")
    for note in summary["notes"]:
        click.echo(f"note: {note}")

"""ddnd-deploy frames: calibration and held-out frames from an image folder or a video."""

from __future__ import annotations

from pathlib import Path

import click

from ddnd_deploy.cli.options import SIZE, emit_json, json_option


@click.command()
@click.argument("src", type=click.Path(path_type=Path, exists=True))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output folder.")
@click.option("--height", type=SIZE, default=128, show_default=True)
@click.option("--width", type=SIZE, default=160, show_default=True)
@click.option("--holdout-every", type=click.IntRange(0), default=3, show_default=True, help="Hold out every K-th scene (0: none).")
@click.option("--limit", type=click.IntRange(1), default=None, help="Read at most N frames.")
@click.option("--channels", type=click.Choice(["1", "3"]), default="1", show_default=True,
              help="1: grey frames; 3: RGB colour frames (for an RGB model: docs/inputs.md).")
@json_option
def frames(src, output, height, width, holdout_every, limit, channels, as_json):
    """Grayscale (or RGB) frames resized to the model input, split into calibration and held-out scenes.

    OUTPUT is replaced whole, so it must be new, empty, or a folder this verb made (it holds a
    .ddnd-frames file); it may not be SRC or hold SRC."""
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.data.prepare import prepare_frames

    summary = prepare_frames(src, output, height, width, holdout_every, limit, channels=int(channels))
    if as_json:
        emit_json(summary)
        return
    click.echo(
        f"wrote {len(summary['calibration'])} calibration frames to {output} and "
        f"{len(summary['holdout'])} held-out frames to {output / 'holdout'}"
        + (f" (with {', '.join(summary['licence'])})" if summary["licence"] else "")
    )

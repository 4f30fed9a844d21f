"""``ddnd-deploy quantize``: calibrate int8 on frames and write a QDQ ONNX."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from ddnd_deploy.cli.options import ROUNDING_HELP, log
from ddnd_deploy.fileio import check_output
from ddnd_deploy.pricing import plan_cost
from ddnd_deploy.quant.settings import BOUNDS, CHOICES, DEFAULT, QuantizeSettings


def _span(name: str) -> str:
    lo, hi = BOUNDS[name]
    return f"{lo:g}..{hi:g}" if hi is not None else f">= {lo:g}"


def _choice(name: str) -> click.Choice:
    return click.Choice(list(CHOICES[name]))


# the options' values are checked once, by QuantizeSettings (quant/settings.py): one line, exit 2
@click.command()
@click.argument("model", type=click.Path(dir_okay=False))
@click.option("--calib", "calib", required=True, type=click.Path(),
              help="Calibration frames: an image folder, a video, or a text list of image paths.")
@click.option("--method", type=_choice("method"), default=DEFAULT.method, show_default=True,
              help="How each activation's range is chosen; mixed: minmax on the outputs and Sigmoid inputs, "
                   "percentile elsewhere.")
@click.option("--percentile", type=float, default=DEFAULT.percentile, show_default=True,
              help=f"Percentile for --method percentile or mixed ({_span('percentile')}).")
@click.option("--symmetric", is_flag=True, help="Symmetric int8 activations (zero point 0).")
@click.option("--snap/--no-snap", default=DEFAULT.snap, show_default=True,
              help="Widen int8 scales to 1/n so that integers such as ELU's -1 are exact.")
@click.option("--exact-input/--no-exact-input", "exact_input", default=DEFAULT.exact_input, show_default=True,
              help="Give the input's normalisation (a per-channel affine map of the uint8 pixel) the input's exact "
                   "grid: the whole input range, scale not snapped, lossless.")
@click.option("--int16-head/--int8-head", "int16_head", default=DEFAULT.int16_head, show_default=True,
              help="Keep the input of the Sigmoid that makes the first output (disp_0) in int16.")
@click.option("--act-window", "act_window", type=int, default=DEFAULT.act_window, show_default=True,
              metavar="N", help="Keep each GELU/ELU input that a conv or matmul makes at int16, on a grid that spreads the "
                                "activation's non-constant span over N codes; the lowering fuses the N-entry window of its "
                                f"table into the layer, so nothing int16 is stored (N bytes of table each). 0: int8 "
                                f"({_span('act_window')}).")
@click.option("--int16", "int16", multiple=True, metavar="NAME", help="Keep this tensor in int16 (repeatable), e.g. disp_0.")
@click.option("--rounding", type=_choice("rounding"), default=DEFAULT.rounding, show_default=True,
              help="The rounding the model is lowered with (stored as metadata ddnd.rounding, which emit, "
                   "verify, budget, simulate and pipeline follow). " + ROUNDING_HELP)
@click.option("--auto-int16", "auto_int16", type=int, default=None, metavar="BYTES",
              help="Also keep at int16 the activations that remove the most depth error per byte added, within "
                   "BYTES of parameters + activations (the GAP8 plan must still fit); 0 keeps the default.")
@click.option("--auto-int16-frames", "auto_frames", type=int, default=DEFAULT.auto_frames, show_default=True,
              help="Calibration frames (spread evenly) on which --auto-int16 measures each tensor.")
@click.option("--auto-int16-measure", "auto_measure", type=_choice("auto_measure"), default=DEFAULT.auto_measure,
              show_default=True, help="What runs each trial: the QDQ file's Q/DQ in float (ONNX Runtime), or the "
                                      "integer oracle (what the C computes; about ten times slower).")
@click.option("--auto-int16-price", "auto_pricing", type=_choice("auto_pricing"), default=DEFAULT.auto_pricing,
              show_default=True, help="Bytes --auto-int16 spends: parameters + the GAP8 plan's activation arena, or "
                                      "parameters + every activation tensor's bytes.")
@click.option("--input-scale", "input_scale", default=None, metavar="S",
              help="For a model exported without its input normalisation: its float input is "
                   "(pixel * S - mean) / std; S a number or a fraction [default: 1/255 when --input-mean or "
                   "--input-std is given]. The normalisation goes into the QDQ file as its first nodes and its "
                   "metadata (docs/inputs.md).")
@click.option("--input-mean", "input_mean", default=None, metavar="M[,M,M]",
              help="The mean subtracted from pixel * S: one value, or one per input channel [default: 0].")
@click.option("--input-std", "input_std", default=None, metavar="S[,S,S]",
              help="The standard deviation dividing it, > 0: one value, or one per input channel [default: 1].")
@click.option("--limit", type=int, default=None, help="Use at most N calibration frames.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="Output QDQ ONNX [default: MODEL.int8.onnx beside MODEL].")
@click.option("--no-cache", is_flag=True, help="Ignore and do not write the calibration cache.")
@click.option("--cache-dir", type=click.Path(file_okay=False), default=None,
              help="Calibration cache folder [default: $DDND_DEPLOY_CACHE or ~/.cache/ddnd-deploy].")
@click.option("--adaround/--no-adaround", default=DEFAULT.adaround, show_default=True,
              help="Learn each weight's up/down rounding, layer by layer, on the calibration frames (AdaRound; "
                   "--no-adaround: nearest rounding, seconds instead of a minute or two).")
@click.option("--adaround-iters", type=int, default=DEFAULT.adaround_iters, show_default=True,
              help=f"AdaRound steps per layer ({_span('adaround_iters')}).")
@click.option("--seed", type=int, default=DEFAULT.seed, show_default=True, help="Seed of AdaRound's batches.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def quantize(model, calib, output, no_cache, cache_dir, as_json, **options):
    """Calibrate MODEL (float ONNX) on frames and write its int8 QDQ ONNX."""
    settings = QuantizeSettings(**options)      # every option checked, before any work
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.quant.api import default_output, quantize_model

    check_output(output or default_output(model), [model, calib], file=True)
    if not no_cache and not usable_cache(cache_dir):
        no_cache = True
    summary = quantize_model(model, calib, output, settings, cache_dir=cache_dir, use_cache=not no_cache,
                             progress=True, plan_cost=plan_cost("gap8") if settings.auto_int16 is not None else None)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
        return
    q = summary["qdq_ops"]
    click.echo(f"wrote {summary['output']} ({summary['bytes']:,} bytes) in {summary['seconds']:.2f} s")
    how = settings.method + (f" {settings.percentile:g}" if summary["percentile"] is not None else "") \
        + (", symmetric" if settings.symmetric else "")
    how += ", scales snapped to 1/n" if settings.snap else ""
    how += f"; lowers with the {settings.rounding} rounding"
    cached = " (calibration cache)" if summary["cached"] else ""
    click.echo(f"calibration: {how} on {summary['frames']} frames{cached}")
    if summary.get("input_normalisation"):
        click.echo(f"input normalisation: {summary['input_normalisation']} (the QDQ file's first nodes)")
    dts = ", ".join(f"{n} {k}" for k, n in summary["activation_dtypes"].items())
    click.echo(f"tensors quantized: {summary['tensors_quantized']} ({dts})")
    click.echo(f"QuantizeLinear {q.get('QuantizeLinear', 0)}, DequantizeLinear {q.get('DequantizeLinear', 0)}")
    click.echo("float ops: " + ", ".join(f"{k} {v}" for k, v in summary["float_ops"].items()))
    if "auto_int16" in summary:
        echo_auto_int16(summary["auto_int16"])


def echo_auto_int16(rep: dict) -> None:
    """The --auto-int16 choice: each tensor with its measured gain and price, and the total."""
    p = rep["price"]
    click.echo(f"auto-int16: budget {rep['budget_bytes']:,} B of {rep['pricing_means']}; {len(rep['chosen'])} tensor(s) kept at int16 of "
               f"{len(rep['candidates'])} helpful candidates ({len(rep['rejected'])} do not lower or plan at int16, "
               f"{len(rep['not_helping'])} do not help)")
    if "frames" in rep:
        click.echo(f"  {rep['error']} by {rep['measure_means']} on {rep['frames']} calibration frames: "
                   f"{rep['default_error']:.5f} -> {rep['chosen_error']:.5f}")
    for c in rep["chosen"]:
        click.echo(f"  {c['tensor']} ({c['op']}): gain {c['gain']:.4g}, {c['bytes']:+,} B "
                   f"(params {c['param_bytes']:+,}, activations {c['activation_bytes']:+,}), cycles {c['cycles']:+,}")
    click.echo(f"  price: {p['bytes']:+,} B (params {p['param_bytes']:+,}, activations {p['activation_bytes']:+,}, "
               f"arena {p['arena_bytes']:+,}), estimated cycles {p['cycles']:+,} ({p.get('cycles_pct', 0.0):+.2f}%) "
               f"on {rep['target']}")


def usable_cache(cache_dir) -> bool:
    """Whether the calibration cache folder can be created and written; if not, say so in one
    line and calibrate without it (the cache only saves time)."""
    # imported when the verb runs, not at the top: torch / onnx take seconds and --help needs neither
    from ddnd_deploy.quant.calibrate import default_cache_dir

    folder = Path(cache_dir) if cache_dir else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError(f"{folder} is not writable")
    except OSError as exc:
        log(f"note: calibration cache {folder} is unusable ({exc.strerror or exc}); calibrating without it")
        return False
    return True

"""``verify``: float depth against every quantized executor on held-out frames, with reports and figures."""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from ddnd_deploy.pricing import layer_cycles
from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.data.frames import load_frames
from ddnd_deploy.emit.sdk import BOARDS
from ddnd_deploy.errors import CheckFailed, DDNDError
from ddnd_deploy.fileio import write_text
from ddnd_deploy.ortsession import check_ort_arithmetic
from ddnd_deploy.quant.input_norm import norm_from_meta, normalised_model
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.intops.oracle import dequantize
from ddnd_deploy.verify import compare
from ddnd_deploy.verify.c_exec import GvsocRun, check_c_rounding, run_c_executors
from ddnd_deploy.verify.executors import (ORT_STATIC_VARIANTS, OUTPUT, FloatProbe, ort_quantize_static, run_oracle_all,
                                          run_ort)
from ddnd_deploy.verify.figures import frame_figure, histogram_figure
from ddnd_deploy.verify.gvsoc import CAM_H, CAM_W, bayer_mosaic
from ddnd_deploy.verify.outputs import verify_outputs
from ddnd_deploy.verify.report import markdown
from ddnd_deploy.verify.variants import run_variant, variant_row


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits for the default executor (the oracle, which the C must equal)."""

    max_abs_rel: float = 0.01
    min_a1: float = 0.995
    min_sqnr_db: float = 35.0
    min_within_1lsb: float = 0.995

    def __post_init__(self):
        """Every limit a finite number in its range: a NaN would turn its check off."""
        limits = {"max_abs_rel": (0.0, math.inf), "min_a1": (0.0, 1.0),
                  "min_sqnr_db": (-math.inf, math.inf), "min_within_1lsb": (0.0, 1.0)}
        for name, (lo, hi) in limits.items():
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                opt = "--" + name.replace("_", "-").replace("-db", "")
                raise DDNDError(f"verify threshold {opt} = {v!r}: needs a finite number"
                                + (f" in [{lo:g}, {hi:g}]" if math.isfinite(hi) else
                                   f" >= {lo:g}" if math.isfinite(lo) else ""))


def verify_models(float_onnx, qdq_onnx, *args, **kwargs) -> dict:
    """``_verify_models`` of ``float_onnx`` and ``qdq_onnx``; where the QDQ file records an input
    normalisation (``quantize --input-mean/--input-std/--input-scale``, quant/input_norm.py), the
    float reference (float ONNX, the per-layer probe, ORT's quantize_static peer and variants) is
    ``float_onnx`` behind the same normalisation nodes, fed pixel / 255 as the QDQ file is."""
    norm = qdq_input_norm(qdq_onnx)
    if norm is None:
        return _verify_models(float_onnx, qdq_onnx, *args, **kwargs)
    try:
        proto = onnx.load(str(float_onnx))
    except Exception as exc:  # onnx raises several types for unreadable files
        raise DDNDError(f"cannot read ONNX model {float_onnx}: {exc}") from None
    with tempfile.TemporaryDirectory(prefix="ddnd-verify-") as tmp:
        ref = Path(tmp) / Path(str(float_onnx)).name
        ref.write_bytes(normalised_model(proto, norm).SerializeToString(deterministic=True))
        return _verify_models(ref, qdq_onnx, *args, float_label=(str(float_onnx), norm.describe()), **kwargs)


def qdq_input_norm(qdq_onnx):
    """The input normalisation a QDQ file records in its metadata (None: none)."""
    try:
        model = onnx.load(str(qdq_onnx), load_external_data=False)
    except Exception:  # lower_qdq says what is wrong with it
        return None
    return norm_from_meta({p.key: p.value for p in model.metadata_props}, str(qdq_onnx))


def _verify_models(
    float_onnx,
    qdq_onnx,
    frames_src,
    out_dir="reports",
    calib_src=None,
    c_build=None,
    gvsoc_frames=0,
    rv32_frames: int | None = None,
    limit: int | None = None,
    thresholds: Thresholds = Thresholds(),
    control: ControlConfig = ControlConfig(),
    figures: bool = True,
    peer: bool = True,
    progress=None,
    cpu_dependent: bool = False,
    rounding: str | None = None,
    variants: dict | None = None,
    board: str | None = None,
    float_label: tuple[str, str] | None = None,
) -> dict:
    """Run every executor, compare each with float, write verify.{md,json} and figures; return the summary.

    ``ort_qdq_default`` (ORT's default options, which keep some int8 units in float32 with
    CPU-specific kernels) depends on the CPU: it is always run and returned under
    ``summary["cpu_dependent"]`` (the CLI prints it), but enters the report files only with
    ``cpu_dependent=True``, labelled as such, so that the shipped reports are the same on
    every machine. ``rounding`` (gap8 / ort; None: the QDQ model's ddnd.rounding metadata, else
    gap8) is the oracle's; an emitted C folder must have been emitted with the same.
    every machine.

    ``variants`` ({name: QDQ path}) are further QDQ files of the same float model (other options
    of ``quantize``); with ``peer`` the ORT ``quantize_static`` variants join them. All of them,
    and ``ours`` (``qdq_onnx``), run through the oracle side by side (``summary["variants"]``, see
    verify/variants.py) with their bytes and estimated cycles.

    ``board`` (gapuino_v3 / ai_deck; needs ``c_build`` and ``gvsoc_frames``): c_gvsoc also runs
    the board flow on the first ``gvsoc_frames`` frames resized to the camera's 324 x 244 (camera
    model, crop/resize on the GAP8, readfs weights, UART); its result is c_gvsoc's ``board`` and
    its loop gives c_gvsoc's loop figures (``loop_flow`` says which flow timed them).
    """
    say = progress or (lambda msg: None)
    graph = lower_qdq(qdq_onnx, rounding=rounding)
    if graph.rounding == "ort":
        check_ort_arithmetic("verify in the ort rounding")
    inp = graph.tensors[graph.inputs[0]]
    channels = inp.shape[1]
    frames, names = load_frames(frames_src, inp.shape[2], inp.shape[3], limit=limit, channels=channels)
    board_run = None
    if board is not None:
        if board not in BOARDS:
            raise DDNDError(f"unknown GAP8 board {board!r}; the boards are {', '.join(BOARDS)}")
        if c_build is None or not gvsoc_frames:
            raise DDNDError("--board runs the board flow beside c_gvsoc: it needs --c DIR and --gvsoc-frames N")
        cams, _ = load_frames(frames_src, CAM_H, CAM_W, limit=min(gvsoc_frames, len(frames)), channels=channels)
        if channels == 3:       # the colour sensor's RGGB frames of the colour frames
            cams = np.stack([bayer_mosaic(c) for c in cams])
        board_run = (board, cams)
    if OUTPUT not in graph.outputs:     # not a depth network: every output, C bit-exact (verify/outputs.py)
        return verify_outputs(float_onnx, qdq_onnx, graph, frames, names, out_dir, c_build, rv32_frames,
                              gvsoc_frames, thresholds.min_within_1lsb, say, board_run, float_label)
    if peer and calib_src is None:
        raise DDNDError("the ort_quantize_static peer needs calibration frames: pass --calib DIR (or --no-peer)")
    out_info = graph.tensors[OUTPUT]
    grid = (out_info.scale, out_info.zero_point)

    say(f"float ONNX on {len(frames)} frames")
    ref = run_ort("float", float_onnx, frames).disp
    gvsoc = start_gvsoc(c_build, graph, frames, gvsoc_frames, say, board_run)
    out_dir = Path(out_dir)
    try:
        results, envs = run_executors(float_onnx, qdq_onnx, graph, frames, grid, calib_src if peer else None,
                                      c_build, rv32_frames, say)
        ort_qdq, ort_default, oracle = results[0], results[1], results[2]
        diffs = (oracle.q - ort_qdq.q).ravel()
        within = float(np.mean(np.abs(diffs) <= 1))
        variant_rows = variant_table(graph, qdq_onnx, float_onnx, oracle, frames, ref, control,
                                     variants, calib_src if peer else None, say)
        fig_paths = write_figures(out_dir / "figures" / "verify", names, frames, ref, oracle.disp, diffs,
                                  within) if figures else []
    except BaseException:
        if gvsoc is not None:
            gvsoc.abandon()
        raise
    if gvsoc is not None:
        say("GVSoC's results")
        results.append(gvsoc.result())
    executors = executor_rows(results, ref, oracle, grid, control)
    summary = {
        "frames": len(frames),
        "frame_names": names,
        "float_model": float_label[0] if float_label else str(float_onnx),
        **({"input_normalisation": float_label[1]} if float_label else {}),
        "quantized_model": str(qdq_onnx),
        "output": {"name": OUTPUT, "dtype": out_info.dtype, "scale": out_info.scale, "zero_point": out_info.zero_point},
        "rounding": graph.rounding,
        "executors": executors,
        "oracle_vs_ort_within_1lsb": within,
        "oracle_vs_ort_exact": float(np.mean(diffs == 0)),
        "cpu_dependent": {"executors": {"ort_qdq_default": executors.pop("ort_qdq_default")},
                          "oracle_vs_ort_default_within_1lsb": float(np.mean(np.abs(oracle.q - ort_default.q) <= 1))},
        "oracle_vs_ort_lsb_histogram": {str(int(v)): int(c) for v, c in zip(*np.unique(diffs, return_counts=True))},
        "per_layer_sqnr_db": per_layer_sqnr(float_onnx, graph, frames, envs),
        "steering_oracle": compare.steering(ref, oracle.disp, control),
        "variants": variant_rows,
        "thresholds": thresholds.__dict__,
        "figures": [str(p) for p in fig_paths],
    }
    failures = check(summary, thresholds)
    summary["passed"] = not failures
    summary["failures"] = failures
    shipped = dict(summary) if cpu_dependent else {k: v for k, v in summary.items() if k != "cpu_dependent"}
    write_text(out_dir / "verify.json", json.dumps(shipped, indent=2, sort_keys=False) + "\n")
    write_text(out_dir / "verify.md", markdown(shipped, out_dir))
    return summary


def variant_table(graph, qdq_onnx, float_onnx, oracle, frames, ref, control, variants, calib_src, say) -> dict:
    """``ours`` (the QDQ model's oracle run), every ``variants`` QDQ file and, with calibration
    frames, ORT's ``quantize_static`` variants, each through the oracle (verify/variants.py)."""
    rows = {"ours": variant_row(f"ddnd-deploy quantize ({Path(str(qdq_onnx)).name})", graph, oracle.disp, ref, control)}
    for vname, vpath in (variants or {}).items():
        say(f"variant {vname}: {vpath} through the oracle")
        rows[vname] = run_variant(f"ddnd-deploy quantize ({Path(str(vpath)).name})", vpath, frames, ref, control)
    if calib_src is not None:
        say("ONNX Runtime quantize_static variants (per tensor, per channel, per channel + reduce_range)")
        inp = graph.tensors[graph.inputs[0]]
        calib, _ = load_frames(calib_src, inp.shape[2], inp.shape[3], channels=inp.shape[1])
        for vname, opts in ORT_STATIC_VARIANTS.items():
            label = ", ".join(f"{k}={v}" for k, v in opts.items())
            rows[vname] = run_variant(f"onnxruntime quantize_static ({label})",
                                      ort_quantize_static(float_onnx, calib, **opts), frames, ref, control)
    return rows


def start_gvsoc(c_build, graph, frames, gvsoc_frames: int, say, board_run=None) -> GvsocRun | None:
    """The emitted C's rounding checked against the graph's; then, with ``gvsoc_frames``, the GAP8
    application's GVSoC build and run started in a thread of its own (a build and a
    single-threaded simulation), so that it runs while the host computes the other executors:
    the caller collects it with ``result()``, or ``abandon()``s it when it gives up."""
    if c_build is None:
        return None
    check_c_rounding(c_build, graph.rounding)
    if not gvsoc_frames:
        return None
    say(f"the GAP8 application on GVSoC on {gvsoc_frames} frame(s), beside the host's work"
        + (f"; then the board flow on GVSoC's {board_run[0]} on {len(board_run[1])} camera frame(s)"
           if board_run is not None else ""))
    # the budget's estimate of each layer of the program emitted for the GAP8, beside GVSoC's cycles
    return GvsocRun(c_build, graph, frames[:gvsoc_frames], layer_cycles(graph), board_run)


def run_executors(float_onnx, qdq_onnx, graph, frames, grid, calib_src, c_build, rv32_frames,
                  say) -> tuple[list, list]:
    """(results of ort_qdq, ort_qdq_default, the oracle, the ort_quantize_static peer when
    ``calib_src`` is given, and the compiled C on the host and rv32 when ``c_build`` is; every
    frame's oracle tensors)."""
    channels, height, width = graph.tensors[graph.inputs[0]].shape[1:]
    say("ONNX Runtime on the QDQ model (int8 kernels, and default options)")
    results = [run_ort("ort_qdq", qdq_onnx, frames, grid, int8_kernels=True),
               run_ort("ort_qdq_default", qdq_onnx, frames, grid)]
    say("numpy integer oracle")
    oracle, envs = run_oracle_all(graph, frames)
    results.append(oracle)
    if calib_src is not None:
        say("ONNX Runtime quantize_static peer (QDQ, per-channel, MinMax)")
        calib, _ = load_frames(calib_src, height, width, channels=channels)
        peer_bytes = ort_quantize_static(float_onnx, calib)
        results.append(run_ort("ort_quantize_static", peer_bytes, frames, int8_kernels=True))
    if c_build is not None:
        say(f"compiled C in {c_build} (host, and rv32 under qemu on {rv32_frames or 'all'} frame(s))")
        results.extend(run_c_executors(c_build, graph, frames, oracle.q, rv32_frames))
    return results, envs


def compare_row(ref: np.ndarray, disp: np.ndarray, q: np.ndarray, grid, control: ControlConfig) -> dict:
    """Depth metrics, SQNR, the largest LSB error and the steering of one executor against float."""
    row = {"frames": len(disp), **compare.depth_metrics(ref, disp)}
    row["sqnr_db"] = _finite(compare.sqnr_db(ref, disp))
    row["max_lsb"] = float(np.max(np.abs(compare.lsb_errors(ref, q, *grid))))
    row["steering"] = {k: v for k, v in compare.steering(ref, disp, control).items() if k != "frames"}
    return row


def executor_rows(results, ref, oracle, grid, control: ControlConfig) -> dict:
    """{executor: its comparison with float}; an executor run on the first n frames only (c_rv32,
    c_gvsoc) gets the oracle on the same frames beside it, as ``oracle_first{n}``."""
    executors = {}
    for r in results:
        n = len(r.disp)
        q = r.q if r.q is not None else np.rint(r.disp / grid[0]) + grid[1]
        executors[r.name] = {**compare_row(ref[:n], r.disp, q, grid, control), **r.extra}
        if n < len(ref):  # like with like: the oracle (which the C equals) on the same frames
            executors[f"oracle_first{n}"] = compare_row(ref[:n], oracle.disp[:n], oracle.q[:n], grid, control)
    return executors


def write_figures(fig_dir: Path, names, frames, ref, oracle_disp, diffs, within: float) -> list[Path]:
    """One figure per frame (input, float and int8 depth, error) and the LSB histogram; their paths."""
    paths = []
    for i, n in enumerate(names):
        p = fig_dir / f"{Path(n).stem}.png"
        frame_figure(p, frames[i], ref[i], oracle_disp[i], f"{n}: float vs int8 (oracle)")
        paths.append(p)
    hp = fig_dir / "lsb_histogram.png"
    histogram_figure(hp, diffs, f"disp_0, {len(frames)} frames: {100 * within:.2f}% within 1 LSB")
    return paths + [hp]


def per_layer_sqnr(float_onnx, graph, frames, envs) -> list[dict]:
    """SQNR (dB) of every oracle tensor that has a float twin, worst first."""
    names = [t for t in graph.tensors if t not in graph.inputs]
    probe = FloatProbe(float_onnx, names, as_ir=graph.meta.get("producer") == "ddnd-deploy")
    compared = set()
    sig = dict.fromkeys(probe.names, 0.0)
    noise = dict.fromkeys(probe.names, 0.0)
    for frame, env in zip(frames, envs):
        floats = probe.run(frame)
        for n, ref in floats.items():
            if n not in env or tuple(env[n].shape) != tuple(ref.shape):
                continue
            test = dequantize(graph, n, env[n]).astype(np.float64)
            compared.add(n)
            ref = ref.astype(np.float64)
            sig[n] += float(np.sum(ref * ref))
            noise[n] += float(np.sum((test - ref) ** 2))
    producers = {o: node for node in graph.nodes for o in node.outputs}
    rows = []
    for n in probe.names:
        if n not in producers or n not in compared:
            continue
        db = math.inf if noise[n] == 0 else 10 * math.log10(sig[n] / noise[n]) if sig[n] > 0 else -math.inf
        rows.append({"tensor": n, "op": producers[n].op, "dtype": graph.tensors[n].dtype, "sqnr_db": _finite(db)})
    rows.sort(key=lambda r: (r["sqnr_db"] if r["sqnr_db"] is not None else 1e9, r["tensor"]))
    return rows


def check(summary: dict, t: Thresholds) -> list[str]:
    """Threshold failures of the oracle (the executor the C must equal).

    Fail-closed: each test is written as ``not (metric passes)``, so a NaN or missing metric
    fails its check instead of passing it (an SQNR of None means identical: infinite dB).
    """
    o = summary["executors"]["oracle"]
    fails = []
    abs_rel, a1 = _num(o.get("abs_rel")), _num(o.get("a1"))
    sqnr = math.inf if o.get("sqnr_db") is None else _num(o["sqnr_db"])
    within = _num(summary.get("oracle_vs_ort_within_1lsb"))
    if not abs_rel <= t.max_abs_rel:
        fails.append(f"oracle abs_rel {abs_rel:.4f} > {t.max_abs_rel}")
    if not a1 >= t.min_a1:
        fails.append(f"oracle delta<1.25 {a1:.4f} < {t.min_a1}")
    if not sqnr >= t.min_sqnr_db:
        fails.append(f"oracle disparity SQNR {sqnr:.2f} dB < {t.min_sqnr_db} dB")
    if not within >= t.min_within_1lsb:
        fails.append(f"oracle vs ORT within 1 LSB {within:.4f} < {t.min_within_1lsb}")
    for name, row in summary["executors"].items():
        if "bit_exact" in row and row["bit_exact"] is not True:
            fails.append(f"{name} is not bit-exact against the oracle")
        if isinstance(row.get("board"), dict) and row["board"].get("bit_exact") is not True:
            fails.append(f"{name}'s board flow on {row['board'].get('board')} is not bit-exact against the oracle")
    return fails


def _num(x) -> float:
    """A metric as a float; anything that is not a number becomes NaN (and fails its check)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _finite(x: float):
    """JSON has no inf: identical tensors get None (reported as 'exact')."""
    return None if not math.isfinite(x) else round(float(x), 4)


def raise_on_failure(summary: dict) -> None:
    if summary["failures"]:
        raise CheckFailed("verification failed: " + "; ".join(summary["failures"]))

"""Sensitivity-driven mixed precision: which activations to keep at int16 within a byte budget.

``auto_int16`` measures, for every candidate activation tensor, the depth error that keeping only
that tensor at int16 removes, and greedily keeps the tensors that remove the most error per byte
until the budget is spent:

- **candidates**: every quantized activation that owns its scale (a Transpose/Reshape/Resize/Pad
  output shares its input's, so it goes with it), except the graph input and the tensors already
  int16. A tensor is kept only if the model with it at int16 lowers to the integer graph *and*
  the GAP8 program of that graph plans (``budget``: every layer's smallest tile fits L1, the
  arena fits L2). An int16 input of a non-monotone 256-entry LUT (GELU) becomes a 65536-entry
  table that no L1 tile holds, so such tensors drop out, with the reason in the report;
- **price**: bytes the choice adds to the default model on the target, parameters plus
  activations. ``pricing="plan"`` (the default): ``param_bytes`` of the plan (weights, biases,
  multipliers, tables) plus its activation arena (the L2 the activations really take: an int16
  tensor that is not live at the peak costs no arena). ``pricing="tensors"``: parameters plus the
  sum of every activation tensor's bytes (an int16 one counts twice; what the tiles move).
  Both are reported. Estimated cycles come from the same plan (``budget``) and are reported,
  not budgeted;
- **error**: abs_rel of the depth (1 / disp_0) against the float model (ONNX Runtime, float) on a
  few calibration frames picked evenly (deterministic), measured by one of two executors:
  ``fakequant`` (the default): ONNX Runtime runs the QDQ file with its graph optimisations off,
  so every QuantizeLinear/DequantizeLinear is evaluated in float32 (the QDQ model's own
  semantics: a float simulation of the integer graph, which the oracle follows to within its
  integer LayerNorm/L2-norm/softmax kernels); ``oracle``: the numpy integer interpreter on the
  lowered graph (exactly what the C computes, about ten times slower). The gain of a tensor is
  the default model's error minus the error with that tensor alone at int16;
- **greedy**: candidates in order of gain per byte (one that costs nothing first, by gain; ties
  by name), each kept if its gain is positive, the price of the whole choice so far, measured
  again on the lowered graph (prices are not additive: a Concat's requantizing tables may go),
  stays within ``budget_bytes``, the program still plans, and the measured error of the whole
  choice goes down (gains are not additive either).

Budget 0 keeps the default model (nothing is measured).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from tqdm import tqdm

from ddnd_deploy.control.obstacle_map import disp_to_depth
from ddnd_deploy.data.frames import frame_to_input
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import to_onnx
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.quant.calibrate import quantized_tensors
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.intops.oracle import dequantize, run_oracle
from ddnd_deploy.quant.qdq import KEEP_SCALE, choose_qparams, window_tensors, write_qdq
from ddnd_deploy.quant.settings import MEASURES, PRICINGS

# the plan of an integer graph on the target: {"param_bytes", "arena_bytes", "cycles"}; raises
# DDNDError (DoesNotFit) when it does not plan. The caller supplies it (pricing.plan_price),
# so that quant imports no budget (budget reads quant).
PlanCost = Callable[[object], dict]

OUTPUT = "disp_0"


@dataclass(frozen=True)
class Cost:
    """What one int16 set costs on the target: bytes of the integer graph and estimated cycles."""

    param_bytes: int
    activation_bytes: int
    cycles: int
    arena_bytes: int
    pricing: str = "plan"

    @property
    def bytes(self) -> int:
        """The priced bytes: parameters plus the arena (``plan``) or plus every activation (``tensors``)."""
        return self.param_bytes + (self.arena_bytes if self.pricing == "plan" else self.activation_bytes)

    def minus(self, base: "Cost") -> dict:
        return {"bytes": self.bytes - base.bytes, "param_bytes": self.param_bytes - base.param_bytes,
                "activation_bytes": self.activation_bytes - base.activation_bytes,
                "cycles": self.cycles - base.cycles, "arena_bytes": self.arena_bytes - base.arena_bytes}


class Trial:
    """Builds, lowers, plans and runs the model for one set of int16 tensors."""

    def __init__(self, graph, ranges, symmetric: bool, snap: bool, plan_cost: PlanCost, measure: str = "fakequant",
                 pricing: str = "plan", exact=(), act_window: int = 0):
        if measure not in MEASURES:
            raise DDNDError(f"unknown sensitivity measure {measure!r}; choose one of {', '.join(MEASURES)}")
        self.graph, self.ranges, self.symmetric, self.snap = graph, ranges, symmetric, snap
        self.plan_cost = plan_cost
        if pricing not in PRICINGS:
            raise DDNDError(f"unknown pricing {pricing!r}; choose one of {', '.join(PRICINGS)}")
        self.measure, self.pricing = measure, pricing
        self.exact = tuple(exact)  # tensors whose int8 scale is not snapped (the exact input's)
        self.act_window = act_window  # GELU/ELU inputs on int16 table windows (qdq.choose_qparams)

    def qdq(self, int16):
        qparams = choose_qparams(self.graph, self.ranges, self.symmetric, tuple(int16), self.snap, exact=self.exact,
                                 act_window=self.act_window)
        return write_qdq(self.graph, qparams, {})

    def lower(self, int16):
        return lower_qdq(self.qdq(int16))

    def cost(self, intgraph) -> Cost:
        """The plan of ``intgraph``; raises DDNDError (DoesNotFit included) when it does not plan."""
        b = self.plan_cost(intgraph)
        acts = sum(t.nbytes for n, t in intgraph.tensors.items() if n not in intgraph.inputs)
        return Cost(int(b["param_bytes"]), int(acts), int(b["cycles"]), int(b["arena_bytes"]), self.pricing)

    def error(self, int16, frames, ref) -> float:
        """abs_rel of the depth of the model with ``int16`` tensors, against float ``ref``."""
        if self.measure == "oracle":
            g = self.lower(int16)
            disp = [dequantize(g, OUTPUT, run_oracle(g, f)[OUTPUT]) for f in frames]
        else:
            sess = ort_session(self.qdq(int16).SerializeToString(), 1, optimize=False)
            name = self.graph.inputs[0]
            disp = [sess.run([OUTPUT], {name: frame_to_input(f)})[0] for f in frames]
        disp = np.stack([d.reshape(r.shape) for d, r in zip(disp, ref)]).astype(np.float64)
        return abs_rel(ref, disp)


def candidate_roots(graph, exclude=()) -> list[str]:
    """Activations that own their scale, in graph order, less the input and ``exclude``."""
    out = []
    for n in quantized_tensors(graph):
        prod = graph.producer(n)
        if n in graph.inputs or n in exclude or (prod is not None and prod.op in KEEP_SCALE):
            continue
        out.append(n)
    return out


def pick_frames(frames: np.ndarray, n: int) -> np.ndarray:
    """``n`` frames spread evenly over the calibration set (all when it has fewer)."""
    if n >= len(frames):
        return frames
    idx = np.unique(np.linspace(0, len(frames) - 1, n).round().astype(int))
    return frames[idx]


def abs_rel(ref_disp: np.ndarray, test_disp: np.ndarray) -> float:
    """abs_rel of the depth (0.1 to 100 m, as verify computes it) of ``test_disp`` against ``ref_disp``."""
    ref = disp_to_depth(ref_disp)
    test = disp_to_depth(np.clip(test_disp, 0.0, 1.0))
    return float(np.mean(np.abs(ref - test) / ref))


def float_disp(graph, frames: np.ndarray) -> np.ndarray:
    """disp_0 of the float IR graph (ONNX Runtime) on ``frames``."""
    sess = ort_session(to_onnx(graph).SerializeToString(), 1)
    name = graph.inputs[0]
    return np.stack([sess.run([OUTPUT], {name: frame_to_input(f)})[0].reshape(f.shape[:2]).astype(np.float64)
                     for f in frames])


def auto_int16(graph, ranges, frames: np.ndarray, budget_bytes: int, plan_cost: PlanCost, base_int16=(),
               symmetric: bool = False, snap: bool = True, n_frames: int = 8, target: str = "gap8",
               progress: bool = False, candidates=None, measure: str = "fakequant",
               pricing: str = "plan", exact=(), act_window: int = 0) -> tuple[list, dict]:
    """The int16 tensors to add to ``base_int16`` within ``budget_bytes``, and the report of the choice.

    ``plan_cost``: see ``PlanCost``; ``target`` names its target in the report.
    ``candidates``: measure only these tensors (default: every ``candidate_roots`` tensor).
    ``exact``: tensors whose int8 scale is not snapped (the exact input's).
    ``act_window``: see ``qdq.choose_qparams``; the windowed GELU/ELU inputs are not candidates.
    """
    if budget_bytes < 0:
        raise DDNDError(f"--auto-int16 {budget_bytes}: the byte budget must be >= 0")
    if OUTPUT not in graph.outputs:
        raise DDNDError(f"--auto-int16 measures the output {OUTPUT!r}, which the model does not have "
                        f"(outputs: {', '.join(graph.outputs)})")
    base_int16 = list(base_int16)
    trial = Trial(graph, ranges, symmetric, snap, plan_cost, measure, pricing, exact, act_window)
    base = trial.cost(trial.lower(base_int16))
    report = {"budget_bytes": int(budget_bytes), "measure": measure, "measure_means": MEASURES[measure],
              "error": "abs_rel of depth against float", "target": target,
              "pricing": pricing, "pricing_means": PRICINGS[pricing],
              "default": {**base.__dict__, "bytes": base.bytes}, "chosen": [], "candidates": [], "rejected": {},
              "not_helping": []}
    if budget_bytes == 0:
        report["price"] = {**base.minus(base), "cycles_pct": 0.0, "param_bytes_pct": 0.0}
        return [], report
    sample = pick_frames(frames, n_frames)
    ref = float_disp(graph, sample)
    base_err = trial.error(base_int16, sample, ref)
    report.update({"frames": int(len(sample)), "default_error": base_err})
    windowed = set(window_tensors(graph, choose_qparams(graph, ranges, symmetric, tuple(base_int16), snap,
                                                        act_window=act_window), base_int16))
    roots = candidate_roots(graph, exclude=set(base_int16) | windowed)
    if candidates is not None:
        roots = [r for r in roots if r in set(candidates)]
    cands = []
    for name in tqdm(roots, desc=f"int16 sensitivity ({measure})", unit="tensor", disable=not progress, leave=False):
        try:
            gain = base_err - trial.error([*base_int16, name], sample, ref)
            if gain <= 0:  # never chosen: not lowered or planned
                report["not_helping"].append(name)
                continue
            cost = trial.cost(trial.lower([*base_int16, name]))
        except DDNDError as exc:
            report["rejected"][name] = str(exc).splitlines()[0][:160]
            continue
        cands.append({"tensor": name, "op": graph.producer(name).op, "gain": gain, **cost.minus(base)})
    report["candidates"] = sorted(cands, key=lambda c: c["tensor"])

    def order(c):
        return (0, -c["gain"], c["tensor"]) if c["bytes"] <= 0 else (1, -c["gain"] / c["bytes"], c["tensor"])

    chosen: list[str] = []
    price, err = base.minus(base), base_err
    for c in sorted(cands, key=order):
        if c["bytes"] > budget_bytes:
            continue
        trial_set = [*base_int16, *chosen, c["tensor"]]
        try:
            d = trial.cost(trial.lower(trial_set)).minus(base)
        except DDNDError:
            continue
        if d["bytes"] > budget_bytes:
            continue
        e = trial.error(trial_set, sample, ref)
        if e >= err:
            continue
        chosen.append(c["tensor"])
        price, err = d, e
        report["chosen"].append({**c, "error_after": e})
    report["chosen_error"] = err
    report["price"] = {**price,
                       "cycles_pct": round(100.0 * price["cycles"] / base.cycles, 3) if base.cycles else 0.0,
                       "param_bytes_pct": round(100.0 * price["param_bytes"] / base.param_bytes, 3)
                       if base.param_bytes else 0.0}
    return chosen, report

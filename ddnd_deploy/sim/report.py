"""Markdown of the simulate and tuning summaries (deterministic: no times, no paths outside out_dir)."""

from __future__ import annotations

import os
from pathlib import Path


def law_line(c: dict) -> str:
    """One sentence naming the control law and its gains."""
    parts = [f"c_avoid {c['c_avoid']}, lambda_avoid {c['lambda_avoid']}, sigma = HFOV {c['hfov_deg']} deg"]
    if c["speed_law"]:
        parts.append(f"speed law (stop at {c['stop_depth']} m, full speed from {c['slow_depth']} m, "
                     f"central bins within {c['center_deg']} deg)")
    if c["tie_break"]:
        parts.append(f"tie-break (towards {c['tie_rate']} rad/s below {c['tie_depth']} m, "
                     f"sharpness {c['tie_sharpness']})")
    if c.get("commit"):
        parts.append(f"committed stop-and-turn (at {c['tie_rate']} rad/s from {c['stop_depth']} m until "
                     f"{c['release_depth']} m)")
    if c["lowpass"]:
        parts.append(f"yaw low-pass (alpha {c['alpha']})")
    if not (c["speed_law"] or c["tie_break"] or c["lowpass"] or c.get("commit")):
        parts.append("the paper's arbitration alone")
    return "; ".join(parts)


def markdown(s: dict, out_dir: Path) -> str:
    names = list(s["totals"])
    f = s["flight"]
    backends = ", ".join(f"{n}: {b}" for n, b in s["backends"].items())
    lines = [
        "# Closed-loop avoidance: float versus int8",
        "",
        f"{s['scenes']} held-out procedural scenes (seeds {s['seeds'][0]}..{s['seeds'][-1]}: corridors and rooms, "
        f"each with pillars in the way, a wall with a narrow gap, low-texture walls and pillars, or its own "
        f"obstacles only), camera {s['size'][1]}x{s['size'][0]}, cruise speed {f['speed']} m/s, control every "
        f"{f['dt']} s, {f['steps']} steps at most, yaw rate at most {f['max_yaw_rate']} rad/s, drone radius "
        f"{f['radius']} m. Control: {law_line(s['control'])}. Depth scale {s['metric_scale']:.4g} m per network "
        f"unit (from the float model on a training scene). Executors: {backends}.",
        "",
    ]
    for n, why in s.get("fallbacks", {}).items():
        lines += [f"**{n} ran on the numpy oracle, not the compiled C: {why}.**", ""]
    lines += [
        "| executor | collisions | min clearance (m) | mean min clearance (m) | distance flown (m) | time stalled (s) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for n in names:
        t = s["totals"][n]
        lines.append(f"| {n} | {t['collisions']} / {s['scenes']} | {t['min_clearance_m']:.3f} | "
                     f"{t['mean_min_clearance_m']:.3f} | {t['distance_m']:.1f} | {t['stalled_s']:.1f} |")
    lines += ["", "Per scene: collided, minimum clearance, distance flown, time stalled.", "",
              "| scene | kind | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for sc in s["per_scene"]:
        cells = []
        for n in names:
            r = sc["flights"][n]
            cells.append(f"{'**yes**' if r['collided'] else 'no'}, {r['min_clearance_m']:.2f} m, "
                         f"{r['distance_m']:.1f} m, {r['stalled_s']:.1f} s")
        lines.append(f"| {sc['seed']} | {sc['kind']} | " + " | ".join(cells) + " |")
    if s["figures"]:
        lines += ["", "## Trajectories (top-down)", ""]
        lines += [f"![{Path(p).stem}]({os.path.relpath(p, out_dir)})" for p in s["figures"]]
    return "\n".join(lines) + "\n"


def tune_markdown(t: dict) -> str:
    lines = [
        "# Gain search on training scenes",
        "",
        f"{t['scenes']} training flight scenes (seeds {t['seeds'][0]}..{t['seeds'][-1]}, TRAIN_SEEDS: disjoint from "
        f"the held-out simulate scenes), executors {', '.join(t['executors'])}. Score: collisions summed over the "
        "executors, then the smallest minimum clearance (larger is better), then distance flown (more is better). "
        "Every candidate turns the speed law, tie-break and low-pass on except where the table says; commit is "
        "the latched stop-and-turn.",
        "",
        "| # | " + " | ".join(t["keys"]) + " | collisions | min clearance (m) | distance (m) | stalled (s) |",
        "|---:|" + "---:|" * len(t["keys"]) + "---:|---:|---:|---:|",
    ]
    for i, r in enumerate(t["results"]):
        mark = " **best**" if i == t["best"] else ""
        vals = " | ".join(str(r["settings"][k]) for k in t["keys"])
        lines.append(f"| {i}{mark} | {vals} | {r['collisions']} | {r['min_clearance_m']:.3f} | "
                     f"{r['distance_m']:.1f} | {r['stalled_s']:.1f} |")
    lines += ["", f"Best: {law_line(t['best_control'])}.", ""]
    return "\n".join(lines)

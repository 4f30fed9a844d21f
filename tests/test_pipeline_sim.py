"""pipeline and simulate end to end on a tiny model: artifacts, figures, byte-identical reports."""

import hashlib
import json

import pytest
import torch

from ddnd_deploy.nn.checkpoint import save_checkpoint
from ddnd_deploy.nn.depthnet import build_model
from ddnd_deploy.nn.presets import get_preset
from tests.conftest import REPO


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny ddnd-cdc checkpoint (32x48) and frames at that size."""
    from ddnd_deploy.data.prepare import prepare_frames

    tmp = tmp_path_factory.mktemp("tiny")
    torch.manual_seed(3)
    cfg = get_preset("ddnd-cdc", height=32, width=48)
    save_checkpoint(tmp / "tiny.pt", cfg, build_model(cfg).state_dict(), {"note": "untrained, for tests"})
    prepare_frames(REPO / "calib", tmp / "frames", 32, 48, holdout_every=4, limit=8)
    return tmp


def _digests(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_pipeline_runs_every_stage_and_regenerates_reports_byte_for_byte(cli_run, tiny, monkeypatch):
    monkeypatch.chdir(tiny)
    args = ["pipeline", "tiny.pt", "--calib", "frames", "--frames", "frames/holdout", "--build", "build",
            "-o", "reports"]
    r = cli_run(*args)
    assert r.exit_code == 0, r.output
    for stage in ("export", "quantize", "emit", "budget", "verify", "index"):
        assert stage in r.stdout
    index = (tiny / "reports" / "index.md").read_text()
    assert "verify.md" in index and "budget-gap8-32x48.md" in index
    v = json.loads((tiny / "reports" / "verify.json").read_text())
    assert v["executors"]["c_host"]["bit_exact"] is True
    assert (tiny / "build" / "gap8" / "ddnd_network.c").is_file()
    first = _digests(tiny / "reports")
    r = cli_run(*args)
    assert r.exit_code == 0, r.output
    assert _digests(tiny / "reports") == first


def test_simulate_float_int8_truth_side_by_side(cli_run, tiny, monkeypatch):
    monkeypatch.chdir(tiny)
    args = ["simulate", "tiny.pt", "--calib", "frames", "--scenes", 2, "--steps", 3, "--executors",
            "float,int8,truth", "-o", "sim", "--json"]
    r = cli_run(*args)
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert set(d["totals"]) == {"float", "int8", "truth"} and d["scenes"] == 2
    saved = json.loads((tiny / "sim" / "simulate.json").read_text())
    for name, t in d["totals"].items():
        per_scene = [sc["flights"][name] for sc in saved["per_scene"]]
        assert t["distance_m"] > 0
        assert t["collisions"] == sum(bool(f["collided"]) for f in per_scene)
        assert t["distance_m"] == pytest.approx(sum(f["distance_m"] for f in per_scene), abs=1e-2)
    # the int8 oracle steers like the float network it quantizes (the exact-depth 'truth' pilot,
    # another estimator, turns 0.2 rad/s more here): per scene, yaw rates within 0.05 rad/s and
    # closest approaches within 2 cm
    for sc in saved["per_scene"]:
        fl, i8 = sc["flights"]["float"], sc["flights"]["int8"]
        assert i8["steps"] == fl["steps"] and i8["collided"] == fl["collided"], sc
        assert abs(i8["mean_abs_yaw_rate"] - fl["mean_abs_yaw_rate"]) <= 0.05, sc
        assert abs(i8["min_clearance_m"] - fl["min_clearance_m"]) <= 0.02, sc
    figs = sorted((tiny / "sim" / "figures" / "simulate").glob("*.png"))
    assert len(figs) == 2
    first = (tiny / "sim" / "simulate.json").read_bytes()
    assert cli_run(*args).exit_code == 0
    assert (tiny / "sim" / "simulate.json").read_bytes() == first


def test_simulate_rejects_unknown_executor(cli_run, tiny):
    r = cli_run("simulate", tiny / "tiny.pt", "--executors", "float,gpu")
    assert r.exit_code != 0 and "--executors" in r.stderr

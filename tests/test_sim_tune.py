"""The gain search flies training scenes only and picks the candidate with the best score."""

import json

from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.data.scenes import TRAIN_SEEDS
from ddnd_deploy.sim.estimators import TruthEstimator
from ddnd_deploy.sim.tune import candidates, tune
from ddnd_deploy.sim.world import FlightConfig


def test_candidates_start_with_the_papers_law():
    cands = candidates(ControlConfig(hfov_deg=80.0))
    assert not (cands[0].speed_law or cands[0].tie_break or cands[0].lowpass)
    assert all(c.speed_law and c.tie_break and c.lowpass for c in cands[1:])
    assert len({tuple(sorted(c.__dict__.items())) for c in cands}) == len(cands)


def test_tune_scores_every_candidate_on_training_scenes(tmp_path):
    t = tune([TruthEstimator()], 2, 24, 32, FlightConfig(steps=6, speed=1.5), ControlConfig(hfov_deg=80.0), tmp_path)
    assert all(s in TRAIN_SEEDS for s in t["seeds"]) and len(t["results"]) == len(candidates(ControlConfig()))
    key = [(r["collisions"], -r["min_clearance_m"], -r["distance_m"]) for r in t["results"]]
    assert key[t["best"]] == min(key)
    assert len({r["distance_m"] for r in t["results"]}) > 1          # the candidates fly differently
    assert json.loads((tmp_path / "simulate-tune.json").read_text())["best"] == t["best"]
    assert "**best**" in (tmp_path / "simulate-tune.md").read_text()

"""Byzantine members (fed.byzantine, agents.attack): the poisoned updates they send, what they do
to an unscreened global model, and that the update screen holds them to its bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fedmarl.agents.attack import poison
from fedmarl.coordinator.experiments import evaluate
from fedmarl.coordinator.plan import plan_from_config, plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.config import ConfigError, load_config
from fedmarl.rundir import RunDir
from tests.coordinator.conftest import rows

G = {"q.w": np.array([1.0, -2.0, 3.0], dtype=np.float32), "q.b": np.array([0.5], dtype=np.float32)}
W = {"q.w": np.array([1.5, -2.0, 2.0], dtype=np.float32), "q.b": np.array([0.0], dtype=np.float32)}


def test_the_attacks_are_the_honest_step_scaled_reversed_or_noise():
    s = poison("scale", W, G, 100.0, 0, 1, 3)
    np.testing.assert_allclose(s["q.w"], [51.0, -2.0, -97.0])
    np.testing.assert_allclose(poison("sign_flip", W, G, 100.0, 0, 1, 3)["q.w"], [0.5, -2.0, 4.0])
    assert poison("scale", W, None, 100.0, 0, 1, 1)["q.w"].tolist() == W["q.w"].tolist()  # no global yet: no step
    r1, r2 = poison("random", W, G, 1.0, 0, 1, 3), poison("random", W, G, 1.0, 0, 1, 3)
    assert all(np.array_equal(r1[k], r2[k]) for k in W)  # deterministic in (seed, UAV, round)
    assert not np.array_equal(r1["q.w"], poison("random", W, G, 1.0, 0, 1, 4)["q.w"])
    assert not np.array_equal(r1["q.w"], W["q.w"]) and all(r1[k].dtype == np.float32 for k in W)
    with pytest.raises(ValueError, match="unknown attack"):
        poison("nonsense", W, G, 1.0, 0, 1, 1)


SMALL = [
    "scenario.n_uavs=3",
    "scenario.n_obstacles=1",
    "scenario.worlds=2",
    "scenario.max_steps=40",
    "run.episodes=6",
    "learner.batch_size=16",
    "learner.learning_starts=32",
    "learner.buffer_size=2048",
    "learner.eps_decay_episodes=4",
    "learner.gradient_steps=1",
    "learner.shared=false",
    "fed.deadline_ms=100",
    "run.snapshot_every=0",
]


def _run(tmp_path, name, sets):
    plan = plan_new("avoid_mad3qn_n3", [*SMALL, *sets], tmp_path / name, "debug")
    assert run_debug(plan, show_progress=False) == 0
    return plan.run_dir


def _global_norm(run_dir) -> float:
    rd = RunDir(run_dir)
    import json

    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    params = rd.load_tensors(latest["uav"]["file"])
    return math.sqrt(sum(float(np.sum(np.asarray(v, dtype=np.float64) ** 2)) for v in params.values()))


def test_an_unscreened_federation_is_taken_over_and_the_screen_holds_the_attacker(tmp_path):
    honest = _run(tmp_path, "honest", ["fed.max_update_norm=0"])
    open_ = _run(tmp_path, "open", ["fed.max_update_norm=0", 'fed.byzantine=["uav_2"]'])
    relative = _run(tmp_path, "relative", ['fed.byzantine=["uav_2"]'])  # the default: 3x the global's norm
    screened = _run(tmp_path, "screened", ['fed.byzantine=["uav_2"]', "fed.update_norm=median_step"])
    n_honest, n_open, n_rel, n_screened = (_global_norm(d) for d in (honest, open_, relative, screened))
    assert n_open > 20 * n_honest  # 100x steps each round: the global is the attacker's
    # A bound relative to the model's size holds each round, yet compounds over the rounds;
    # one relative to the honest members' median step does not.
    assert n_rel > 2 * n_honest
    assert n_screened < 1.5 * n_honest
    clipped = [r for r in rows(screened / "rounds.csv") if r["clipped"] not in ("", "0")]
    assert clipped and all("uav_2" in r["screened"] for r in clipped)
    assert not [r for r in rows(honest / "rounds.csv") if r["clipped"] not in ("", "0")]


def test_byzantine_members_must_be_federated_and_an_attacked_run_evaluates(tmp_path):
    with pytest.raises(ConfigError, match="fed.byzantine"):
        plan_from_config(load_config("avoid_mad3qn_n3", [*SMALL, 'fed.byzantine=["uav_7"]']), None, "debug")
    with pytest.raises(ConfigError, match="federation is off"):  # debug's shared learner has no federation
        plan_from_config(load_config("avoid_mad3qn_n3", ['fed.byzantine=["uav_0"]']), None, "debug")
    run = _run(tmp_path, "attacked", ['fed.byzantine=["uav_1"]', "fed.byzantine_attack=sign_flip"])
    res = evaluate.evaluate(run, episodes=2, out=tmp_path / "ev")
    assert "fed.byzantine=[]" in res["overrides"]

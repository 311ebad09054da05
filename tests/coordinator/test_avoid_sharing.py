"""avoid_v0's paper configs: one shared network in debug, federation standing in for it in run,
per-UAV episode ends, rounds on the tick clock, and the table configs kept on one footing."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from fedmarl.agents.learners.dqn import DQNLearner
from fedmarl.coordinator.experiments import evaluate
from fedmarl.coordinator.plan import plan_from_config, plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.config import load_config
from tests.coordinator.conftest import rows

CONFIGS = Path(__file__).resolve().parents[2] / "fedmarl" / "configs"
# Two UAVs in two worlds, episodes short enough that both endings (arrival, time limit) occur.
SMALL = [
    "scenario.n_uavs=2",
    "scenario.n_obstacles=1",
    "scenario.worlds=2",
    "scenario.max_steps=70",
    "run.episodes=6",
    "learner.batch_size=16",
    "learner.learning_starts=32",
    "learner.buffer_size=2048",
    "learner.eps_decay_episodes=4",
    "fed.deadline_ms=100",
]


_OBSERVE = DQNLearner.observe


def _fly_home(obs: np.ndarray) -> np.ndarray:
    """A fixed policy of the observation: turn toward the goal bearing (obs column 3 = φ_g/π)."""
    turn = np.where(obs[:, 3] > 0.04, 2, np.where(obs[:, 3] < -0.04, 0, 1))
    return (3 * turn + 1).astype(np.float32)[:, None]


def _recorded_run(tmp_path: Path, name: str, sets: list[str], monkeypatch) -> tuple[dict, Path]:
    """A debug run in which every DQN learner acts by ``_fly_home`` and records what it observes,
    per stream: ``{stream: [Transition, ...]}``."""
    seen: dict[int, list] = {}

    def observe(self, batch):
        seen.setdefault(batch.stream, []).append(batch)
        _OBSERVE(self, batch)

    monkeypatch.setattr(DQNLearner, "act", lambda self, obs, explore, stream=0: _fly_home(np.asarray(obs)))
    monkeypatch.setattr(DQNLearner, "observe", observe)
    cfg = load_config("avoid_mad3qn_n2", sets)
    plan = plan_from_config(cfg, tmp_path / name, "debug")
    assert run_debug(plan, show_progress=False) == 0
    return seen, plan


def test_shared_learner_and_its_federated_stand_in_take_the_same_transitions(tmp_path, monkeypatch):
    shared, p_shared = _recorded_run(tmp_path, "shared", SMALL, monkeypatch)
    fed, p_fed = _recorded_run(tmp_path, "fed", [*SMALL, "learner.shared=false"], monkeypatch)
    assert p_shared.shared and not p_shared.groups
    assert not p_fed.shared and p_fed.groups == {"uav": ["uav_0", "uav_1"]}
    assert rows(p_fed.run_dir / "rounds.csv") and not (p_shared.run_dir / "rounds.csv").exists()
    # One learner fed by both UAVs vs one learner each: the same batches, stream by stream.
    assert sorted(shared) == sorted(fed) == [0, 1]
    for stream in (0, 1):
        a, b = shared[stream], fed[stream]
        assert len(a) == len(b) > 50
        for x, y in zip(a, b):
            for field in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "valid"):
                np.testing.assert_array_equal(getattr(x, field), getattr(y, field), err_msg=field)
    assert (p_shared.run_dir / "episodes.csv").read_bytes() == (p_fed.run_dir / "episodes.csv").read_bytes()
    # An arrived UAV's episode ends at its arrival: the row that arrives is terminal and the
    # rows it then sits out (reward 0) are marked not valid, so the replay never stores them.
    every = [t for s in (0, 1) for t in shared[s]]
    valid = np.concatenate([t.valid for t in every])
    term = np.concatenate([t.terminated for t in every])
    reward = np.concatenate([t.reward for t in every])
    arrived_rows = valid & term
    assert arrived_rows.any() and (~valid).any()
    assert np.all(reward[~valid] == 0.0)
    assert np.all(reward[arrived_rows] > 5.0), "an arrival earns the goal reward C_g = 10"


def test_epsilon_counts_each_uav_episodes_once_shared_or_federated(tmp_path, monkeypatch):
    learners = {}

    def observe(self, batch):
        learners[id(self)] = self
        _OBSERVE(self, batch)

    monkeypatch.setattr(DQNLearner, "observe", observe)
    for name, extra in (("shared", []), ("fed", ["learner.shared=false"])):
        learners.clear()
        plan = plan_from_config(load_config("avoid_mad3qn_n2", [*SMALL, *extra]), tmp_path / name, "debug")
        assert run_debug(plan, show_progress=False) == 0
        done = len([r for r in rows(plan.run_dir / "episodes.csv") if r["status"] == "done"])
        # Each UAV's episode ends once per world-episode (at its arrival or at the world's end).
        # At the stop, the learner has not yet seen the last tick's transitions (a tick's
        # transition is complete two ticks later) and episodes in flight may hold arrivals.
        for lr in learners.values():
            assert done - 2 <= lr.episodes <= done + 2, name
            assert lr.episode_ends == lr.episodes * len(lr.streams)
            assert lr.epsilon == pytest.approx(max(0.05, 1.0 - 0.95 * lr.episodes / 4))


def test_rounds_on_the_tick_clock(tmp_path):
    cfg = load_config("avoid_mad3qn_n2", [*SMALL, "learner.shared=false", "fed.round_every_ticks=7", "run.episodes=2"])
    plan = plan_from_config(cfg, tmp_path / "r", "debug")
    assert run_debug(plan, show_progress=False) == 0
    ticks = [int(r["tick"]) for r in rows(plan.run_dir / "rounds.csv")]
    assert len(ticks) >= 5 and ticks == [7 * k - 1 for k in range(1, len(ticks) + 1)]


def test_eval_of_a_shared_learner_flies_it_for_every_uav_the_same_twice(tmp_path):
    plan = plan_new("avoid_mad3qn_n2", [*SMALL, "run.episodes=4"], tmp_path / "t", "debug")
    assert run_debug(plan, show_progress=False) == 0
    a = evaluate.evaluate(plan.run_dir, episodes=6, out=tmp_path / "a")
    b = evaluate.evaluate(plan.run_dir, episodes=6, out=tmp_path / "b")
    assert a["metrics"] == b["metrics"]
    assert {"success_rate", "path_length", "flight_time"} <= set(a["metrics"])
    assert a["policies"]["uav_0"] == a["policies"]["uav_1"] and a["policies"]["uav_0"].endswith("agents/uav_0")


def test_eval_stops_once_every_world_has_played_its_episodes(tmp_path, monkeypatch):
    # The committed 2-UAV policy (Table 2's selected snapshot) flies home in ~40 of the 500 ticks.
    trained = CONFIGS.parents[1] / "docs" / "results" / "avoid" / "avoid_mad3qn_n2_s0" / "checkpoints" / "best"
    short = evaluate.evaluate(trained, ["scenario.worlds=4"], episodes=8, out=tmp_path / "a")
    assert short["timing"]["world_steps"] < 4 * 200, "2 episodes per world, not 2 x 500 ticks"
    monkeypatch.setattr(evaluate, "STOP_WHEN_PLAYED", False)
    full = evaluate.evaluate(trained, ["scenario.worlds=4"], episodes=8, out=tmp_path / "b")
    assert full["timing"]["world_steps"] >= 4 * 2 * 500  # on to the budget of 2 x 500 (+1) ticks
    assert full["metrics"] == short["metrics"] and full["rows"] == short["rows"]


# Keys a table config may set differently from avoid_mad3qn_n6 (docs/results/avoid.md says why).
TABLE_KEYS = {
    "scenario.n_uavs",
    "learner.algo",
    "learner.shared",
    "run.name",
    "run.episodes",
    "fed.enabled",
    "fed.grouping",
    "fed.round_every_ticks",
    "fed.params",
    "learner.eps_decay_steps",
    "learner.eps_decay_episodes",
    "learner.gradient_steps",
    "learner.buffer_size",
    "run.snapshot_every",
}  # the last five: random has no learner


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


@pytest.mark.parametrize(
    "name",
    [*(f"avoid_mad3qn_n{n}" for n in range(2, 6)), *(f"avoid_{a}_n6" for a in ("d3qn", "madqn", "idqn", "random"))],
)
def test_the_table_configs_differ_only_in_the_listed_keys(name):
    base = _flat(tomllib.loads((CONFIGS / "avoid_mad3qn_n6.toml").read_text()))
    other = _flat(tomllib.loads((CONFIGS / f"{name}.toml").read_text()))
    differ = {k for k in base.keys() | other.keys() if base.get(k) != other.get(k)}
    assert differ <= TABLE_KEYS, sorted(differ - TABLE_KEYS)
    load_config(name)  # and each one validates
    shares = other.get("learner.shared", False)
    assert shares == (other["learner.algo"] in ("mad3qn", "madqn"))
    assert other.get("fed.enabled") == shares, "federation only stands in for a shared network"
    # One network per UAV keeps the shared network's replay ratio: a sixth of the batches per tick,
    # rounded to one gradient step (the config says why).
    assert other.get("learner.gradient_steps", 4) == (4 if shares or other["learner.algo"] == "random" else 1)

"""Learner snapshots during training (run.snapshot_every) and `fedmarl select`, which keeps
the best of them on validation episodes as checkpoints/best."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fedmarl.agents.checkpoint import read_meta
from fedmarl.coordinator.experiments import evaluate, selection
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.cli import main
from fedmarl.config import ConfigError, load_config

# Two UAVs in two worlds, short episodes: a few snapshots in a few seconds.
SMALL = [
    "scenario.n_uavs=2",
    "scenario.n_obstacles=1",
    "scenario.worlds=2",
    "scenario.max_steps=40",
    "run.episodes=8",
    "learner.batch_size=16",
    "learner.learning_starts=32",
    "learner.buffer_size=2048",
    "learner.eps_decay_episodes=4",
]


def _train(tmp_path: Path, name: str, sets: list[str], cfg_name: str = "avoid_mad3qn_n2"):
    plan = plan_new(cfg_name, [*SMALL, *sets], tmp_path / name, "debug")
    assert run_debug(plan, show_progress=False) == 0
    return plan.run_dir


def test_snapshots_are_kept_at_each_mark_without_changing_what_is_learned(tmp_path):
    snap = _train(tmp_path, "snap", ["run.snapshot_every=3"])
    plain = _train(tmp_path, "plain", [])
    marks = sorted(d.name for d in (snap / "checkpoints" / "snapshots").iterdir())
    # 2 worlds end 2 episodes at a time at most: marks 3 and 6 are passed on the way to 8.
    assert marks == ["e_0000003", "e_0000006"]
    for m in marks:
        d = snap / "checkpoints" / "snapshots" / m / "uav_0"  # the shared learner, kept by its first member
        assert read_meta(d)["algo"] == "mad3qn"
        assert not list(d.glob("*buffer*")) and not (snap / "checkpoints" / "snapshots" / m / "uav_1").exists()
    assert not (plain / "checkpoints" / "snapshots").exists()
    for f in ("episodes.csv",):
        assert (snap / f).read_bytes() == (plain / f).read_bytes()
    a = (snap / "checkpoints" / "agents" / "uav_0" / "state.safetensors").read_bytes()
    b = (plain / "checkpoints" / "agents" / "uav_0" / "state.safetensors").read_bytes()
    assert a == b


def test_snapshots_of_a_federated_team_keep_every_member(tmp_path):
    run = _train(tmp_path, "fed", ["run.snapshot_every=4", "learner.shared=false", "fed.deadline_ms=100"])
    snaps = run / "checkpoints" / "snapshots"
    assert sorted(d.name for d in snaps.iterdir()) == ["e_0000004", "e_0000008"]
    assert sorted(d.name for d in (snaps / "e_0000004").iterdir()) == ["uav_0", "uav_1"]
    # A directory of learner checkpoints is an eval source: each UAV flies its own.
    res = evaluate.evaluate(snaps / "e_0000004", episodes=2, out=tmp_path / "ev")
    assert res["policies"] == {u: str(snaps / "e_0000004" / u) for u in ("uav_0", "uav_1")}


def test_select_keeps_the_best_candidate_on_validation_episodes(tmp_path):
    run = _train(tmp_path, "sel", ["run.snapshot_every=2"])
    res = selection.select(run, episodes=4, say=lambda *_: None)
    labels = [c["label"] for c in res["candidates"]]
    assert labels == ["e_0000002", "e_0000004", "e_0000006", "e_0000008", "final"]
    values = [c["value"] for c in res["candidates"]]
    assert res["metric"] == "success_rate" and res["value"] == max(values)
    assert res["validation_seed"] == load_config(run / "config.toml").run.seed + selection.VALIDATION_SEED_OFFSET
    chosen = next(c for c in res["candidates"] if c["label"] == res["chosen"])
    ties = [c for c in res["candidates"] if c["value"] == res["value"]]
    assert chosen["mean_return"] == max(c["mean_return"] for c in ties)
    best = run / "checkpoints" / "best"
    src = Path(chosen["path"])
    for f in sorted(src.rglob("*")):
        if f.is_file():
            assert (best / f.relative_to(src)).read_bytes() == f.read_bytes()
    # checkpoints/best evaluates as the chosen candidate did, on the same validation seed.
    again = evaluate.evaluate(best, episodes=4, seed=res["validation_seed"], out=tmp_path / "again")
    assert again["metrics"]["success_rate"] == res["value"]
    assert json.loads((run / "select" / "selection.json").read_text())["chosen"] == res["chosen"]
    assert (run / "select" / "selection.png").stat().st_size > 0


def test_select_says_what_is_missing(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["select", str(empty)]) == 2
    assert "config.toml" in capsys.readouterr().err
    run = _train(tmp_path, "sel", ["run.snapshot_every=4"])
    with pytest.raises(ConfigError, match="no_such_metric"):
        selection.select(run, episodes=2, metric="no_such_metric", say=lambda *_: None)

"""The ``[log]`` sinks: TensorBoard event files read back with TensorBoard's own reader, the
learner summaries in learner.csv, W&B and MLflow through their APIs, and the checks that fail
before anything runs when a sink's package is missing."""

from __future__ import annotations

import importlib.util
import sys
import types
from importlib.machinery import ModuleSpec

import numpy as np
import pytest
from fedmarl.coordinator import loggers
from fedmarl.coordinator.build import build_coordinator
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl import cli, keys, wire
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError
from tests.coordinator.conftest import TINY, fedmarl, rows, sets

pytest.importorskip("tensorboard")  # the `tb` extra, which `make setup` installs
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

BASE = [*TINY, "learner.learning_starts=16"]  # (gradient steps from the first episodes on)
LOGGED = [*BASE, "log.tensorboard=true", "log.learner_every=2"]


def _scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag of the run's event files: (step, value) in the order written."""
    ea = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}


def _f32(x) -> float:
    return float(np.float32(float(x)))  # what an event file holds


@pytest.fixture(scope="module")
def logged_debug(tmp_path_factory):
    out = tmp_path_factory.mktemp("logged") / "run"
    plan = plan_new(None, LOGGED, out, "debug")
    assert run_debug(plan, show_progress=False) == 0
    return out


def test_debug_writes_event_files_whose_scalars_are_the_csv_rows(logged_debug):
    out = logged_debug
    tb = _scalars(out)
    done = [r for r in rows(out / "episodes.csv") if r["status"] == "done"]
    assert len(done) >= 8
    # per episode: step k is the k-th done row of episodes.csv
    for tag, col in (
        ("episode/return", "mean_return"),
        ("episode/success", "success"),
        ("episode/length", "length"),
        ("episode/return_defender_1", "return_defender_1"),
    ):
        assert tb[tag] == [(k + 1, _f32(r[col])) for k, r in enumerate(done)], tag
    succ = [float(r["success"]) for r in done]
    assert tb["episode/success_ma100"][-1] == (len(done), _f32(np.mean(succ[-100:])))
    # per round: step is the round, values are rounds.csv's
    rounds = rows(out / "rounds.csv")
    assert len(rounds) >= 4
    for col in ("accepted", "dropped", "late", "rejected", "quorum_met"):
        assert tb[f"round/defender/{col}"] == [(int(r["round"]), _f32(r[col])) for r in rounds], col
    # rounds after the first: how far the updates and the global moved from the global before
    assert [s for s, _ in tb["round/defender/update_norm_max"]] == [int(r["round"]) for r in rounds[1:]]
    steps = [v for _, v in tb["round/defender/global_step_norm"]]
    assert min(steps) >= 0 and steps[-1] > 0  # (the actors move once their updates start)
    # per learner summary: learner.csv's values, at the world-episodes they were sent
    learned = rows(out / "learner.csv")
    assert {r["uav"] for r in learned} == {"defender_0", "defender_1", "defender_2"}
    assert {r["stat"] for r in learned} >= {"critic_loss", "q1", "actor_loss"}
    for u in ("defender_0", "defender_2"):
        mine = [r for r in learned if r["uav"] == u and r["stat"] == "critic_loss"]
        assert len(mine) >= 3 and all(int(r["episodes"]) % 2 == 0 for r in mine)
        assert tb[f"learner/{u}/critic_loss"] == [(int(r["episodes"]), _f32(r["value"])) for r in mine]
        assert [v for _, v in tb[f"learner/{u}/updates"]] == [float(r["updates"]) for r in mine]
    # at the end: every link of comm.csv
    for r in rows(out / "comm.csv"):
        tag = f"link/{r['class']}/{r['src']}_to_{r['dst']}/delivered"
        assert tb[tag] == [(len(done), _f32(r["delivered"]))], tag


def test_logging_changes_no_byte_of_episodes_and_rounds(logged_debug, tmp_path):
    """The loggers and the learner summaries leave the simulation facts as they were."""
    plan = plan_new(None, [*BASE, "log.learner_every=0"], tmp_path / "plain", "debug")
    assert run_debug(plan, show_progress=False) == 0
    for f in ("episodes.csv", "rounds.csv"):
        assert (tmp_path / "plain" / f).read_bytes() == (logged_debug / f).read_bytes(), f
    assert not (tmp_path / "plain" / "learner.csv").exists()
    assert not (tmp_path / "plain" / "tb").exists()


@pytest.mark.slow
def test_run_sends_the_learner_summaries_over_zenoh(logged_debug, tmp_path):
    """One `fedmarl run` (a process per UAV): the learners' summaries reach the coordinator and
    are the debug run's, and the event files hold them."""
    out = tmp_path / "run"
    fedmarl("run", "--quiet", "--out", str(out), *sets(LOGGED), timeout=400)
    for f in ("episodes.csv", "rounds.csv"):
        assert (out / f).read_bytes() == (logged_debug / f).read_bytes(), f
    # the same summaries; the UAVs' messages reach the coordinator in any order
    lines = [sorted((d / "learner.csv").read_text().splitlines()) for d in (out, logged_debug)]
    assert lines[0] == lines[1] and len(lines[0]) > 9 * 3
    tb = _scalars(out)
    mine = [r for r in rows(out / "learner.csv") if r["uav"] == "defender_1" and r["stat"] == "q1"]
    assert tb["learner/defender_1/q1"] == [(int(r["episodes"]), _f32(r["value"])) for r in mine]


def test_a_missing_tensorboard_fails_before_anything_runs(tmp_path, monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    out = tmp_path / "r"
    rc = cli.main(["debug", "--quiet", "--out", str(out), *sets(TINY), "--set", "log.tensorboard=true"])
    err = capsys.readouterr().err
    assert rc == 2 and "log.tensorboard" in err and "pip install fedmarl[tb]" in err
    assert not out.exists()
    grid = ["--grid", "fed.round_every=1,2", "--seeds", "0", "--out", str(tmp_path / "sw")]
    rc = cli.main(["sweep", *grid, *sets(TINY), "--set", "log.tensorboard=true"])
    assert rc == 2 and "pip install fedmarl[tb]" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()
    for key, install in (("wandb", "pip install wandb"), ("mlflow", "pip install mlflow")):
        if real(key) is None:
            with pytest.raises(ConfigError, match=install.replace("[", r"\[")):
                plan_new(None, [f"log.{key}=true"], tmp_path / key, "debug")


def test_the_coordinator_takes_learner_summaries_from_learners_only(tmp_path):
    plan = plan_new(None, TINY, tmp_path / "r", "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    outsider = MemoryBus(hub)

    def send(uav, episodes, values=None):
        summary = {"episodes": episodes, "tick": 5, "updates": 3, "values": values or {"q1": 1.5}}
        msg = wire.EpisodeReport(run=plan.run_id, sender=uav, rows=[], learner=summary)
        outsider.publish(keys.episodes(plan.run_id, uav), wire.encode(msg))
        coord.step()

    send("defender_0", 2)
    send("intruder_0", 2)  # a scripted UAV has no learner
    send("defender_0", 2)  # not past its last
    send("defender_1", 10**6)  # beyond the rows held
    send("defender_1", 4, {"critic_loss": 0.5, "q1": -2.0})
    assert coord.screen.drops["learner"] == 3
    got = [(r["uav"], r["episodes"], r["stat"], r["value"]) for r in rows(tmp_path / "r" / "learner.csv")]
    assert got == [
        ("defender_0", "2", "q1", "1.5"),
        ("defender_1", "4", "critic_loss", "0.5"),
        ("defender_1", "4", "q1", "-2.0"),
    ]


class _Recorder(types.ModuleType):
    """A stand-in for a tracking package: records every call made to it."""

    def __init__(self, name: str, calls: list):
        super().__init__(name)
        self.__spec__ = ModuleSpec(name, None)
        self._calls = calls

    def __getattr__(self, attr):
        if attr.startswith("__"):
            raise AttributeError(attr)

        def call(*a, **kw):
            self._calls.append((f"{self.__name__}.{attr}", a, kw))
            return self if attr in ("init", "start_run") else None

        return call


def test_wandb_and_mlflow_get_every_scalar(tmp_path, monkeypatch):
    """The adapters call the W&B and MLflow APIs as their docs say (the packages are not
    installed here: stand-ins record the calls)."""
    calls: list = []
    monkeypatch.setitem(sys.modules, "wandb", _Recorder("wandb", calls))
    monkeypatch.setitem(sys.modules, "mlflow", _Recorder("mlflow", calls))
    sets_ = [
        *TINY,
        "log.wandb=true",
        "log.wandb_project=swarm",
        "log.mlflow=true",
        "log.mlflow_experiment=exp",
        "log.mlflow_uri=file:///tmp/x",
    ]
    plan = plan_new(None, sets_, tmp_path / "r", "debug")
    lg = loggers.open_loggers(plan)
    lg.log_scalars(3, {"return": -1.5, "capture_time": float("nan"), "terminated": True}, "episode")
    lg.log_scalars(2, {"accepted": 3}, "round/defender")
    lg.close()
    names = [c[0] for c in calls]
    init = next(c for c in calls if c[0] == "wandb.init")
    assert init[2]["project"] == "swarm" and init[2]["name"] == "r" and init[2]["config"]["run"]["episodes"] == 8
    logs = [c[1][0] for c in calls if c[0] == "wandb.log"]
    assert logs == [
        {"episode/step": 3, "episode/return": -1.5, "episode/terminated": 1.0},
        {"round/defender/step": 2, "round/defender/accepted": 3.0},
    ]
    assert ("wandb.define_metric", ("episode/*",), {"step_metric": "episode/step"}) in calls
    assert ("mlflow.set_tracking_uri", ("file:///tmp/x",), {}) in calls
    assert ("mlflow.set_experiment", ("exp",), {}) in calls
    assert ("mlflow.start_run", (), {"run_name": "r"}) in calls
    metrics = [(c[1][0], c[2]["step"]) for c in calls if c[0] == "mlflow.log_metrics"]
    assert metrics == [({"episode/return": -1.5, "episode/terminated": 1.0}, 3), ({"round/defender/accepted": 3.0}, 2)]
    assert names[-2:] == ["wandb.finish", "mlflow.end_run"]


def test_a_failing_logger_is_dropped_and_the_run_goes_on(capsys):
    seen, told = [], []

    class Broken:
        def log_scalars(self, step, scalars, group):
            raise OSError("disk full")

        def close(self):
            pass

    class Fine:
        def log_scalars(self, step, scalars, group):
            seen.append((step, dict(scalars), group))

        def close(self):
            pass

    lg = loggers.Loggers([Broken(), Fine()], on_drop=lambda who, why: told.append(who))
    lg.log_scalars(1, {"a": 1.0}, "g")
    lg.log_scalars(2, {"a": 2.0}, "g")
    assert seen == [(1, {"a": 1.0}, "g"), (2, {"a": 2.0}, "g")]
    assert told == ["Broken"] and "disk full" in capsys.readouterr().err

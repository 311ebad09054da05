"""`fedmarl sweep`, `fedmarl eval`, `fedmarl report` and their PNG plots, on tiny debug runs."""

import dataclasses
import json
import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from coordinator import assemble, evaluate, plots, report, sweep
from fedmarl.config import ConfigError
from tests.coordinator.conftest import TINY, fedmarl, rows

# A sweep cell: random defenders (no torch), 2 worlds, 4 short episodes — about a second each.
CELL = ["learner.algo=random", "scenario.worlds=2", "run.episodes=4"]
GRID = ["--grid", "scenario.max_steps=20,30", "--grid", "faults.team.latency_ms=0,100"]


def _sets(items):
    out = []
    for s in items:
        out += ["--set", s]
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny federated MATD3 run (debug mode) with learner checkpoints and global models."""
    out = tmp_path_factory.mktemp("trained") / "run"
    plan = assemble.plan_new(None, TINY, str(out), mode="debug")
    assert assemble.run_debug(plan, show_progress=False) == 0
    return out


def _moving(ep):
    """Make the tiny policies move (untrained actors brake at speed 0 and never leave the spawn),
    evaluating row by row so the result does not depend on the batch size."""
    for lp in {id(v): v for v in ep.policies.values()}.values():
        f = lp.policy.act
        lp.policy.act = lambda o, f=f: np.concatenate([np.clip(-20 * f(o[i:i + 1]), -1, 1)
                                                       for i in range(len(o))]).astype(np.float32)


# --------------------------------------------------------------------------- sweep


def test_sweep_grid_by_seeds_table_plots_and_rerun(tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", *GRID, "--seeds", "0,1", "--jobs", "2", *_sets(CELL), "--out", str(out)]
    p = fedmarl(*args, timeout=200)
    assert "8 to run" in p.stderr
    man = json.loads((out / sweep.MANIFEST).read_text())
    assert man["grid"] == {"scenario.max_steps": ["20", "30"], "faults.team.latency_ms": ["0", "100"]}
    assert len(man["cells"]) == 8 and all(c["status"] == "completed" for c in man["cells"])
    cells = rows(out / "cells.csv")
    assert len(cells) == 8
    names = {c["cell"] for c in cells}
    assert "scenario.max_steps=20__faults.team.latency_ms=100__seed=1" in names
    for c in man["cells"]:
        d = out / c["dir"]
        assert json.loads((d / "summary.json").read_text())["status"] == "completed"
        assert "run directory" in (d / sweep.CELL_LOG).read_text()
        assert (d / "config.toml").is_file()
    # The cell really ran with its values.
    eps = rows(out / "scenario.max_steps=30__faults.team.latency_ms=0__seed=0" / "episodes.csv")
    assert {r["length"] for r in eps if r["status"] == "done"} == {"30"}

    res = rows(out / "results.csv")
    assert len(res) == 4
    assert {"scenario.max_steps", "faults.team.latency_ms", "seeds", "success_rate_mean", "success_rate_ci95",
            "mean_return_mean", "mean_return_ci95", "timeout_rate_mean", "capture_time_mean"} <= set(res[0])
    # Aggregation by hand: mean and t-interval over the two seeds of each grid point.
    for r in res:
        mine = [float(c["mean_return"]) for c in cells if c["scenario.max_steps"] == r["scenario.max_steps"]
                and c["faults.team.latency_ms"] == r["faults.team.latency_ms"]]
        assert len(mine) == 2 and r["seeds"] == "2"
        assert float(r["mean_return_mean"]) == pytest.approx(np.mean(mine))
        assert float(r["mean_return_ci95"]) == pytest.approx(12.7062047 * np.std(mine, ddof=1) / math.sqrt(2))
    md = (out / "results.md").read_text()
    assert "| scenario.max_steps | faults.team.latency_ms | seeds | mean_return |" in md and "2/2" in md
    for metric in ("success_rate", "mean_return", "collision_rate"):
        for key in ("scenario.max_steps", "faults.team.latency_ms"):
            assert plots.png_size(out / "plots" / f"{metric}_vs_{key}.png") == plots.METRIC_SIZE
    curves = sorted((out / "plots" / "curves").glob("*.png"))
    assert len(curves) == 4 and all(plots.png_size(c) == plots.CURVE_SIZE for c in curves)

    # A rerun runs nothing: no cell's files change, no log gets a new attempt.
    before = {c["dir"]: ((out / c["dir"] / "episodes.csv").stat().st_mtime_ns,
                         (out / c["dir"] / sweep.CELL_LOG).read_text()) for c in man["cells"]}
    p = fedmarl(*args, timeout=120)
    assert "8 done before, 0 to run" in p.stderr and "start" not in p.stderr
    after = {c["dir"]: ((out / c["dir"] / "episodes.csv").stat().st_mtime_ns,
                        (out / c["dir"] / sweep.CELL_LOG).read_text()) for c in man["cells"]}
    assert after == before

    # A half-finished cell (no summary) is started again from scratch; the others are not.
    half = out / "scenario.max_steps=20__faults.team.latency_ms=0__seed=0"
    (half / "summary.json").unlink()
    (half / "stale.txt").write_text("left by a crash")
    p = fedmarl(*args, timeout=120)
    assert "7 done before, 1 to run" in p.stderr and f"restart {half.name}" in p.stderr
    assert not (half / "stale.txt").exists()
    assert json.loads((half / "summary.json").read_text())["status"] == "completed"
    assert (half / sweep.CELL_LOG).read_text().count("=== ") == 2  # the old attempt's log is kept
    assert [a["action"] for a in json.loads((half / sweep.CELL_JSON).read_text())["attempts"]] == ["start", "restart"]


def test_a_crashing_cell_does_not_stop_the_sweep(tmp_path, monkeypatch):
    sw = sweep.plan_sweep(None, ["scenario.max_steps=20"], seeds="0,1", out=str(tmp_path / "sw"), sets=CELL,
                          say=lambda *_: None)
    real = sweep.command

    def crash_seed_1(s, cell, resume):
        if cell.seed == 1:
            return [sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]
        return real(s, cell, resume)

    monkeypatch.setattr(sweep, "command", crash_seed_1)
    lines = []
    assert sweep.run_sweep(sw, say=lines.append) == 1
    bad, good = sw.cells[1], sw.cells[0]
    assert "boom" in (bad.dir / sweep.CELL_LOG).read_text()
    assert json.loads((bad.dir / sweep.CELL_JSON).read_text())["attempts"][-1]["exit"] == 3
    assert json.loads((good.dir / "summary.json").read_text())["status"] == "completed"
    assert any("did not complete" in ln and bad.name in ln for ln in lines)
    assert rows(sw.root / "results.csv")[0]["seeds"] == "1"  # the table holds what finished
    monkeypatch.setattr(sweep, "command", real)
    lines.clear()
    assert sweep.run_sweep(sw, say=lines.append) == 0
    assert any("1 done before, 1 to run" in ln for ln in lines)
    assert rows(sw.root / "results.csv")[0]["seeds"] == "2"


@pytest.mark.parametrize("key,value", [("scenario.max_stepz", "20,30"), ("foo.bar", "1"),
                                       ("learner.batch_sise", "8"), ("faults.team.latncy", "5"),
                                       ("run.episodes", "many")])
def test_an_unknown_grid_key_fails_before_anything_runs(tmp_path, key, value):
    out = tmp_path / "sw"
    with pytest.raises(ConfigError) as e:
        sweep.plan_sweep(None, [f"{key}={value}"], out=str(out), sets=["scenario.worlds=2"])
    assert key in str(e.value) and e.value.path == f"--grid {key}"
    assert not out.exists()


def test_an_unknown_grid_key_on_the_command_line(tmp_path):
    out = tmp_path / "sw"
    p = fedmarl("sweep", "--grid", "scenario.max_stepz=20,30", "--out", str(out), check=False, timeout=60)
    assert p.returncode == 2 and "--grid scenario.max_stepz" in p.stderr and "max_steps" in p.stderr
    assert not out.exists()


def test_grid_parsing():
    assert sweep.split_values('a,["x","y"],\'p,q\', b') == ["a", '["x","y"]', "'p,q'", "b"]
    assert sweep.parse_grid(["fed.params=[\"actor\"],[\"actor\",\"critic\"]", "run.episodes=1,2"]) == {
        "fed.params": ['["actor"]', '["actor","critic"]'], "run.episodes": ["1", "2"]}
    for bad, where in ((["x"], "--grid"), (["a=1", "a=2"], "--grid a"), (["run.seed=1,2"], "--grid run.seed"),
                       (["a=1,,2"], "--grid a"), (["a=1,1"], "--grid a")):
        with pytest.raises(ConfigError) as e:
            sweep.parse_grid(bad)
        assert e.value.path == where
    assert sweep.parse_seeds("0, 1,5") == [0, 1, 5]
    for bad in ("", "a", "1,1", "-1"):
        with pytest.raises(ConfigError):
            sweep.parse_seeds(bad)


@settings(max_examples=50, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=12), st.text(min_size=1, max_size=30), min_size=1, max_size=4))
def test_point_names_are_filesystem_safe(params):
    name = sweep.point_name(params)
    assert name and "/" not in name and "\x00" not in name and name not in (".", "..")
    assert len(name) <= sweep.MAX_NAME
    assert all(ch.isascii() and (ch.isalnum() or ch in "._=+-") for ch in name)


def test_jobs_are_capped_by_the_cores(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "cores", lambda: 2)
    said = []
    sw = sweep.plan_sweep(None, [], seeds="0", mode="run", jobs=4, out=str(tmp_path / "a"), sets=CELL, say=said.append)
    assert sw.jobs == 1 and sw.procs_per_cell == 4 and "oversubscribe 2 cores" in said[0]
    sw = sweep.plan_sweep(None, [], seeds="0", mode="debug", jobs=4, out=str(tmp_path / "b"), sets=CELL,
                          say=said.append)
    assert sw.jobs == 2
    assert sweep.command(sw, sw.cells[0], False)[3:5] == ["debug", "--set"]


# --------------------------------------------------------------------------- eval


def test_eval_of_a_checkpoint_gives_the_same_numbers_twice(trained, tmp_path):
    a = evaluate.evaluate(trained, episodes=5, out=tmp_path / "a")
    b = evaluate.evaluate(trained, episodes=5, out=tmp_path / "b")
    assert a["metrics"] == b["metrics"]
    assert (tmp_path / "a" / "episodes.csv").read_bytes() == (tmp_path / "b" / "episodes.csv").read_bytes()
    m = a["metrics"]
    assert m["episodes"] == 5
    assert {"success_rate", "collision_rate", "intrusion_rate", "timeout_rate", "mean_return", "std_return",
            "capture_time"} <= set(m)
    saved = json.loads((tmp_path / "a" / "eval.json").read_text())
    assert saved["metrics"]["mean_return"] == pytest.approx(m["mean_return"])
    assert saved["seed"] == 1000 and "fed.enabled=false" in saved["overrides"]
    assert saved["policies"]["defender_1"].endswith("checkpoints/agents/defender_1")
    assert "| success_rate |" in (tmp_path / "a" / "eval.md").read_text()
    # The evaluated episodes: 0..2 of both worlds, the first 5 in (episode, world) order.
    assert [(r["episode"], r["world"]) for r in a["rows"]] == [("0", "0"), ("0", "1"), ("1", "0"), ("1", "1"),
                                                              ("2", "0")]
    # The run's own files are untouched and a second eval into the same --out replaces the first.
    evaluate.evaluate(trained, episodes=2, out=tmp_path / "a")
    assert json.loads((tmp_path / "a" / "eval.json").read_text())["episodes"] == 2
    with pytest.raises(ConfigError, match="other than an earlier evaluation"):
        evaluate.evaluate(trained, episodes=2, out=trained)


def test_eval_applies_fault_settings_and_seeds(trained, tmp_path):
    def run(sets=(), seed=None, name="x"):
        ep = evaluate.prepare(trained, sets, episodes=2, seed=seed, out=tmp_path / name)
        _moving(ep)
        return evaluate.run(ep)["metrics"]["mean_return"]

    base = run(name="p")
    assert run(name="p2") == base
    assert run(["faults.team=contested"], name="c") != base
    assert run(seed=7, name="s") != base


def test_eval_sources_learner_and_global(trained, tmp_path):
    one = evaluate.evaluate(trained / "checkpoints" / "agents" / "defender_2", episodes=2, out=tmp_path / "l")
    assert set(one["policies"].values()) == {str(trained / "checkpoints" / "agents" / "defender_2")}
    latest = json.loads((trained / "checkpoints" / "latest.json").read_text())["defender"]["file"]
    g = evaluate.evaluate(trained / latest, episodes=2, out=tmp_path / "g")
    assert set(g["policies"]) == {"defender_0", "defender_1", "defender_2"}
    assert set(g["policies"].values()) == {str(trained / latest)}
    g2 = evaluate.evaluate(trained, episodes=2, out=tmp_path / "g2", policy="global")
    assert g2["metrics"] == g["metrics"]
    with pytest.raises(FileNotFoundError, match="no such run directory"):
        evaluate.evaluate(tmp_path / "nothing", episodes=1)


def test_eval_zero_shot_team_size(trained, tmp_path):
    fields = {f.name for f in dataclasses.fields(sim.registry()["encircle_v0"].config_cls)}
    if not set(evaluate.OBS_KEYS) <= fields:
        with pytest.raises(ConfigError, match="obs_teammates") as e:
            evaluate.evaluate(trained, ["scenario.n_defenders=2"], episodes=2, out=tmp_path / "z")
        assert "16" in str(e.value)  # the trained observation size is named
        return
    for n in (2, 4):
        res = evaluate.evaluate(trained, [f"scenario.n_defenders={n}"], episodes=2, out=tmp_path / f"z{n}")
        assert len(res["policies"]) == n and res["metrics"]["episodes"] == 2
        assert "scenario.obs_teammates=2" in res["overrides"] and "scenario.obs_intruders=1" in res["overrides"]
    assert res["policies"]["defender_3"] == res["policies"]["defender_0"]  # the trained teammate 3 mod 3
    same = evaluate.evaluate(trained, ["scenario.n_defenders=3"], episodes=2, out=tmp_path / "z3")
    assert not any("obs_" in s for s in same["overrides"])  # nothing to fix at the trained size
    # Given by the user, the keys are left alone: a size that does not fit fails, naming both sizes.
    with pytest.raises(ConfigError, match="observes 13 values here but its policy was trained on 16"):
        evaluate.evaluate(trained, ["scenario.n_defenders=2", "scenario.obs_teammates=1"], episodes=2,
                          out=tmp_path / "zbad")


def test_eval_on_the_command_line(trained, tmp_path):
    p = fedmarl("eval", str(trained), "--episodes", "2", "--set", "faults.team=degraded", "--out", str(tmp_path / "e"),
                timeout=120)
    assert "| success_rate |" in p.stdout and "eval.json" in p.stderr
    assert json.loads((tmp_path / "e" / "eval.json").read_text())["metrics"]["episodes"] == 2


def test_recorded_trajectories_replay_in_the_parallel_env(trained, tmp_path):
    """With perfect links the runtime's episodes are the ParallelEnv's, bit for bit (docs/internals.md)."""
    from sim.parallel import ScenarioParallelEnv

    ep = evaluate.prepare(trained, episodes=4, out=tmp_path / "r")
    _moving(ep)
    rec = evaluate.TrajectoryRecorder()
    res = evaluate.run(ep, rec)
    for row in res["rows"]:
        w, k = int(row["world"]), int(row["episode"])
        env = ScenarioParallelEnv(ep.plan.scenario, world_index=w)
        obs, _ = env.reset(seed=ep.seed)
        for _ in range(k):
            obs, _ = env.reset()
        pos = [env.snapshot()["pos"]]
        while env.agents:
            obs, *_ = env.step({u: ep.policies[u].policy.act(obs[u][None])[0] for u in env.agents})
            pos.append(env.snapshot()["pos"])
        recorded = np.stack([s["pos"] for s in rec.snapshots(w, k)])
        assert recorded.shape == (int(row["length"]) + 1, len(ep.plan.entities), 2)
        assert np.array_equal(recorded, np.stack(pos)), (w, k)


def test_recorded_first_episodes_match_the_parallel_env(trained, tmp_path):
    """Episode 0 of every world (before any in-run reset) already agrees bit for bit."""
    from sim.parallel import ScenarioParallelEnv

    ep = evaluate.prepare(trained, episodes=2, out=tmp_path / "r")
    _moving(ep)
    rec = evaluate.TrajectoryRecorder()
    res = evaluate.run(ep, rec)
    assert {int(r["episode"]) for r in res["rows"]} == {0}
    for row in res["rows"]:
        w = int(row["world"])
        env = ScenarioParallelEnv(ep.plan.scenario, world_index=w)
        obs, _ = env.reset(seed=ep.seed)
        pos = [env.snapshot()["pos"]]
        while env.agents:
            obs, *_ = env.step({u: ep.policies[u].policy.act(obs[u][None])[0] for u in env.agents})
            pos.append(env.snapshot()["pos"])
        assert np.array_equal(np.stack([s["pos"] for s in rec.snapshots(w, 0)]), np.stack(pos))


# --------------------------------------------------------------------------- report


def test_report_curves_table_and_trajectories(trained, tmp_path):
    other = tmp_path / "random"
    sets = [s for s in TINY if not s.startswith("learner.")] + ["learner.algo=random", "run.episodes=6"]
    plan = assemble.plan_new(None, sets, str(other), mode="debug")
    assert assemble.run_debug(plan, show_progress=False) == 0
    res = report.make_report([trained, other], out=tmp_path / "rep", eval_episodes=3, say=lambda *_: None)
    root = tmp_path / "rep"
    comp = rows(root / "comparison.csv")
    assert [r["run"] for r in comp] == ["run", "random"] and comp[1]["algo"] == "random"
    assert comp[1]["episodes_total"] == str(len([r for r in rows(other / "episodes.csv") if r["status"] == "done"]))
    assert {"success_rate", "mean_return", "std_return", "convergence_episode"} <= set(comp[0])
    assert "| run | scenario | algo |" in (root / "comparison.md").read_text()
    assert len(rows(root / "eval.csv")) == 2
    assert plots.png_size(root / "learning_curves.png") == plots.CURVE_SIZE
    assert plots.png_size(root / "curves" / "run.png") == plots.CURVE_SIZE
    for name in ("run", "random"):
        for tag in ("best", "worst"):
            assert plots.png_size(root / "trajectories" / f"{name}_{tag}.png") == (720, 720)
        t = res["trajectories"][name]
        assert t["best"]["mean_return"] >= t["worst"]["mean_return"]
    doc = (root / "report.md").read_text()
    assert "trajectories/run_best.png" in doc and "learning_curves.png" in doc


def test_report_metrics_of_a_run(trained):
    run = report.load_run(trained)
    assert run.outcome_keys == ["success", "collision", "intrusion", "timeout", "capture_time"]
    m = report.run_metrics(run, last=2)
    assert m["episodes"] == 2
    assert m["mean_return"] == pytest.approx(np.mean([float(r["mean_return"]) for r in run.rows[-2:]]))


# --------------------------------------------------------------------------- plots


def test_plots_are_png_images_of_the_asked_size(tmp_path):
    from matplotlib.image import imread

    y = np.sin(np.arange(50) / 5.0)
    p1 = plots.learning_curves(tmp_path / "c.png", [("return", [("a", y), ("b", y + 1)]), ("success", [("a", y > 0)])],
                               window=5, title="t", size_px=(640, 320))
    p2 = plots.metric_vs_param(tmp_path / "m.png", "faults.team.loss", "success_rate", ["0", "0.1", "0.3"],
                               {"round_every=1": [(0.9, 0.05), (0.7, math.nan), (0.4, 0.1)],
                                "round_every=5": [(math.nan, math.nan)] * 3}, size_px=(500, 400))
    p3 = plots.metric_vs_param(tmp_path / "preset.png", "faults.team", "mean_return", ["perfect", "degraded"],
                               {"": [(1.0, 0.5), (0.5, 0.2)]})
    p4 = plots.metric_vs_param(tmp_path / "empty.png", "k", "capture_time", ["1", "2"],
                               {"": [(math.nan, math.nan)] * 2})
    for p, size in ((p1, (640, 320)), (p2, (500, 400)), (p3, plots.METRIC_SIZE), (p4, plots.METRIC_SIZE)):
        assert plots.png_size(p) == size
        img = imread(p)
        assert img.shape[:2] == (size[1], size[0])
        assert img[..., :3].std() > 0.01  # something is drawn
    assert not list(tmp_path.glob(".*.tmp"))
    bad = tmp_path / "x.png"
    bad.write_bytes(b"GIF89a" + bytes(30))
    with pytest.raises(ValueError, match="not a PNG"):
        plots.png_size(bad)

"""`fedmarl sweep`, `fedmarl eval`, `fedmarl report` and their PNG plots, on tiny debug runs."""

import dataclasses
import json
import math
import sys

import numpy as np
import pytest
from fedmarl.coordinator.experiments import evaluate, grid, plots, report, stats, sweep, tables
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import config as fconfig
from fedmarl import sim
from fedmarl.config import ConfigError
from tests.coordinator.conftest import TINY, fedmarl, rows

# A sweep cell: random defenders (no torch), 2 worlds, 4 short episodes — about a second each.
CELL = ["learner.algo=random", "scenario.n_defenders=3", "scenario.worlds=2", "run.episodes=4"]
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
    plan = plan_new(None, TINY, str(out), mode="debug")
    assert run_debug(plan, show_progress=False) == 0
    return out


def _moving(ep):
    """Make the tiny policies move (untrained actors brake at speed 0 and never leave the spawn),
    evaluating row by row so the result does not depend on the batch size."""
    for lp in {id(v): v for v in ep.policies.values()}.values():
        f = lp.policy.act
        lp.policy.act = lambda o, f=f: np.concatenate(
            [np.clip(-20 * f(o[i : i + 1]), -1, 1) for i in range(len(o))]
        ).astype(np.float32)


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
    assert {
        "scenario.max_steps",
        "faults.team.latency_ms",
        "seeds",
        "success_rate_mean",
        "success_rate_ci95",
        "mean_return_mean",
        "mean_return_ci95",
        "timeout_rate_mean",
        "capture_time_mean",
    } <= set(res[0])
    # Aggregation by hand: mean and t-interval over the two seeds of each grid point.
    for r in res:
        mine = [
            float(c["mean_return"])
            for c in cells
            if c["scenario.max_steps"] == r["scenario.max_steps"]
            and c["faults.team.latency_ms"] == r["faults.team.latency_ms"]
        ]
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
    before = {
        c["dir"]: ((out / c["dir"] / "episodes.csv").stat().st_mtime_ns, (out / c["dir"] / sweep.CELL_LOG).read_text())
        for c in man["cells"]
    }
    p = fedmarl(*args, timeout=120)
    assert "8 done before, 0 to run" in p.stderr and "start" not in p.stderr
    after = {
        c["dir"]: ((out / c["dir"] / "episodes.csv").stat().st_mtime_ns, (out / c["dir"] / sweep.CELL_LOG).read_text())
        for c in man["cells"]
    }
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
    sw = sweep.plan_sweep(
        None, ["scenario.max_steps=20"], seeds="0,1", out=str(tmp_path / "sw"), sets=CELL, say=lambda *_: None
    )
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


@pytest.mark.parametrize(
    "key,value",
    [
        ("scenario.max_stepz", "20,30"),
        ("foo.bar", "1"),
        ("learner.batch_sise", "8"),
        ("faults.team.latncy", "5"),
        ("run.episodes", "many"),
    ],
)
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
    assert grid.split_values('a,["x","y"],\'p,q\', b') == ["a", '["x","y"]', "'p,q'", "b"]
    assert grid.parse_grid(['fed.params=["actor"],["actor","critic"]', "run.episodes=1,2"]) == {
        "fed.params": ['["actor"]', '["actor","critic"]'],
        "run.episodes": ["1", "2"],
    }
    for bad, where in (
        (["x"], "--grid"),
        (["a=1", "a=2"], "--grid a"),
        (["run.seed=1,2"], "--grid run.seed"),
        (["a=1,,2"], "--grid a"),
        (["a=1,1"], "--grid a"),
    ):
        with pytest.raises(ConfigError) as e:
            grid.parse_grid(bad)
        assert e.value.path == where
    assert grid.parse_seeds("0, 1,5") == [0, 1, 5]
    for bad in ("", "a", "1,1", "-1"):
        with pytest.raises(ConfigError):
            grid.parse_seeds(bad)


@settings(max_examples=50, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=12), st.text(min_size=1, max_size=30), min_size=1, max_size=4))
def test_point_names_are_filesystem_safe(params):
    name = grid.point_name(params)
    assert name and "/" not in name and "\x00" not in name and name not in (".", "..")
    assert len(name) <= grid.MAX_NAME
    assert all(ch.isascii() and (ch.isalnum() or ch in "._=+-") for ch in name)


def test_jobs_are_capped_by_the_cores(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "cores", lambda: 2)
    said = []
    sw = sweep.plan_sweep(None, [], seeds="0", mode="run", jobs=4, out=str(tmp_path / "a"), sets=CELL, say=said.append)
    assert sw.jobs == 1 and sw.procs_per_cell == 4 and "oversubscribe 2 cores" in said[0]
    sw = sweep.plan_sweep(
        None, [], seeds="0", mode="debug", jobs=4, out=str(tmp_path / "b"), sets=CELL, say=said.append
    )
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
    assert {
        "success_rate",
        "collision_rate",
        "intrusion_rate",
        "timeout_rate",
        "mean_return",
        "std_return",
        "capture_time",
    } <= set(m)
    saved = json.loads((tmp_path / "a" / "eval.json").read_text())
    assert saved["metrics"]["mean_return"] == pytest.approx(m["mean_return"])
    assert saved["seed"] == 1000 and "fed.enabled=false" in saved["overrides"]
    assert saved["policies"]["defender_1"].endswith("checkpoints/agents/defender_1")
    assert "| success_rate |" in (tmp_path / "a" / "eval.md").read_text()
    # The evaluated episodes: 0..2 of both worlds, the first 5 in (episode, world) order.
    assert [(r["episode"], r["world"]) for r in a["rows"]] == [
        ("0", "0"),
        ("0", "1"),
        ("1", "0"),
        ("1", "1"),
        ("2", "0"),
    ]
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
        evaluate.evaluate(
            trained, ["scenario.n_defenders=2", "scenario.obs_teammates=1"], episodes=2, out=tmp_path / "zbad"
        )


def test_eval_on_the_command_line(trained, tmp_path):
    p = fedmarl(
        "eval",
        str(trained),
        "--episodes",
        "2",
        "--set",
        "faults.team=degraded",
        "--out",
        str(tmp_path / "e"),
        timeout=120,
    )
    assert "| success_rate |" in p.stdout and "eval.json" in p.stderr
    assert json.loads((tmp_path / "e" / "eval.json").read_text())["metrics"]["episodes"] == 2


def _replay(env, obs, ep) -> list:
    """The episode flown in the ParallelEnv by the run's policies, each action chosen at the
    decision ticks of ``learner.decision_interval`` and held in between, as the runtime does."""
    k, t, held = ep.plan.decision_interval, 0, {}
    pos = [env.snapshot()["pos"]]
    while env.agents:
        if t % k == 0:
            held = {u: ep.policies[u].policy.act(obs[u][None])[0] for u in env.agents}
        obs, *_ = env.step({u: held[u] for u in env.agents})
        pos.append(env.snapshot()["pos"])
        t += 1
    return pos


def test_recorded_trajectories_replay_in_the_parallel_env(trained, tmp_path):
    """With perfect links the runtime's episodes are the ParallelEnv's, bit for bit (docs/internals.md)."""
    from fedmarl.sim.parallel import ScenarioParallelEnv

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
        pos = _replay(env, obs, ep)
        recorded = np.stack([s["pos"] for s in rec.snapshots(w, k)])
        assert recorded.shape == (int(row["length"]) + 1, len(ep.plan.entities), 2)
        assert np.array_equal(recorded, np.stack(pos)), (w, k)


def test_recorded_first_episodes_match_the_parallel_env(trained, tmp_path):
    """Episode 0 of every world (before any in-run reset) already agrees bit for bit."""
    from fedmarl.sim.parallel import ScenarioParallelEnv

    ep = evaluate.prepare(trained, episodes=2, out=tmp_path / "r")
    _moving(ep)
    rec = evaluate.TrajectoryRecorder()
    res = evaluate.run(ep, rec)
    assert {int(r["episode"]) for r in res["rows"]} == {0}
    for row in res["rows"]:
        w = int(row["world"])
        env = ScenarioParallelEnv(ep.plan.scenario, world_index=w)
        obs, _ = env.reset(seed=ep.seed)
        pos = _replay(env, obs, ep)
        assert np.array_equal(np.stack([s["pos"] for s in rec.snapshots(w, 0)]), np.stack(pos))


# --------------------------------------------------------------------------- report


def test_report_curves_table_and_trajectories(trained, tmp_path):
    other = tmp_path / "random"
    sets = [s for s in TINY if not s.startswith("learner.")] + ["learner.algo=random", "run.episodes=6"]
    plan = plan_new(None, sets, str(other), mode="debug")
    assert run_debug(plan, show_progress=False) == 0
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
    p1 = plots.learning_curves(
        tmp_path / "c.png",
        [("return", [("a", y), ("b", y + 1)]), ("success", [("a", y > 0)])],
        window=5,
        title="t",
        size_px=(640, 320),
    )
    p2 = plots.metric_vs_param(
        tmp_path / "m.png",
        "faults.team.loss",
        "success_rate",
        ["0", "0.1", "0.3"],
        {"round_every=1": [(0.9, 0.05), (0.7, math.nan), (0.4, 0.1)], "round_every=5": [(math.nan, math.nan)] * 3},
        size_px=(500, 400),
    )
    p3 = plots.metric_vs_param(
        tmp_path / "preset.png", "faults.team", "mean_return", ["perfect", "degraded"], {"": [(1.0, 0.5), (0.5, 0.2)]}
    )
    p4 = plots.metric_vs_param(
        tmp_path / "empty.png", "k", "capture_time", ["1", "2"], {"": [(math.nan, math.nan)] * 2}
    )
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


# --------------------------------------------------------------------------- eval sweep


def _eval_rows(d):
    return [r for r in rows(d / "eval" / "episodes.csv") if r["status"] == "done"]


def test_eval_sweep_latency_grid_table_plots_and_rerun(trained, tmp_path):
    out = tmp_path / "es"
    args = [
        "sweep",
        "--eval",
        str(trained),
        "--episodes",
        "2",
        "--grid",
        "faults.team.latency_ms=0,100",
        "--seeds",
        "0,1",
        "--jobs",
        "2",
        "--out",
        str(out),
    ]
    p = fedmarl(*args, timeout=200)
    assert "4 to run" in p.stderr and "mode eval" in p.stderr
    man = json.loads((out / sweep.MANIFEST).read_text())
    assert man["mode"] == "eval" and man["eval"] == {"source": str(trained), "episodes": 2, "policy": "uav"}
    assert man["grid"] == {"faults.team.latency_ms": ["0", "100"]}
    assert [c["status"] for c in man["cells"]] == ["completed"] * 4
    cells = {c["cell"]: c for c in rows(out / "cells.csv")}
    assert len(cells) == 4
    for c in man["cells"]:
        ev = json.loads((out / c["dir"] / "eval" / "eval.json").read_text())
        lat = c["params"]["faults.team.latency_ms"]
        # The cell is `fedmarl eval SOURCE --set <cell> --seed S --episodes N`: no learning, its own value.
        assert ev["seed"] == c["seed"] and ev["episodes"] == 2 and ev["source"] == str(trained)
        assert f"faults.team.latency_ms={lat}" in ev["overrides"] and "fed.enabled=false" in ev["overrides"]
        flown = fconfig.load_config(out / c["dir"] / "eval" / "config.toml")
        assert flown.faults.team.latency_ms == float(lat) and not flown.fed.enabled
        assert not (out / c["dir"] / "eval" / "checkpoints").exists()
        # The table's per-seed row is the cell's eval.json (recomputed from its evaluated episodes).
        mine = cells[c["name"]]
        assert int(mine["episodes"]) == 2 == len(_eval_rows(out / c["dir"]))
        for k in ("mean_return", "std_return", "success_rate", "timeout_rate", "mean_length"):
            assert float(mine[k]) == pytest.approx(ev["metrics"][k])
    # Same numbers as one `fedmarl eval` with the cell's arguments.
    direct = evaluate.evaluate(trained, ["faults.team.latency_ms=100"], episodes=2, seed=1, out=tmp_path / "d")
    assert float(cells["faults.team.latency_ms=100__seed=1"]["mean_return"]) == pytest.approx(
        direct["metrics"]["mean_return"]
    )

    res = rows(out / "results.csv")
    assert [r["faults.team.latency_ms"] for r in res] == ["0", "100"]
    assert {
        "success_rate_mean",
        "success_rate_ci95",
        "mean_return_mean",
        "mean_return_ci95",
        "collision_rate_mean",
        "intrusion_rate_mean",
        "timeout_rate_mean",
        "capture_time_mean",
        "std_return_mean",
    } <= set(res[0])
    assert not any(k.startswith(("convergence_episode", "fed_")) for k in res[0])  # nothing was trained
    for r in res:
        mine = [
            float(c["mean_return"])
            for c in cells.values()
            if c["faults.team.latency_ms"] == r["faults.team.latency_ms"]
        ]
        assert r["seeds"] == "2" and float(r["mean_return_mean"]) == pytest.approx(np.mean(mine))
        if np.std(mine) > 0:
            assert float(r["mean_return_ci95"]) == pytest.approx(12.7062047 * np.std(mine, ddof=1) / math.sqrt(2))
    md = (out / "results.md").read_text()
    assert "| faults.team.latency_ms | seeds | mean_return |" in md and "evaluation seeds [0, 1]" in md
    for metric in ("success_rate", "mean_return", "collision_rate", "timeout_rate"):
        assert plots.png_size(out / "plots" / f"{metric}_vs_faults.team.latency_ms.png") == plots.METRIC_SIZE
    assert not (out / "plots" / "curves").exists()

    # A rerun evaluates nothing; one more seed evaluates only its cells.
    before = {
        c["dir"]: (
            (out / c["dir"] / "eval" / "eval.json").stat().st_mtime_ns,
            (out / c["dir"] / sweep.CELL_LOG).read_text(),
        )
        for c in man["cells"]
    }
    p = fedmarl(*args, timeout=120)
    assert "4 done before, 0 to run" in p.stderr and "start" not in p.stderr
    assert before == {
        c["dir"]: (
            (out / c["dir"] / "eval" / "eval.json").stat().st_mtime_ns,
            (out / c["dir"] / sweep.CELL_LOG).read_text(),
        )
        for c in man["cells"]
    }
    more = [a if a != "0,1" else "0,1,2" for a in args]
    p = fedmarl(*more, timeout=120)
    assert "4 done before, 2 to run" in p.stderr
    assert {r["seeds"] for r in rows(out / "results.csv")} == {"3"}
    # Another episode count is another experiment: refused in this directory.
    p = fedmarl(*[a if a != "2" else "3" for a in args], check=False, timeout=60)
    assert p.returncode == 2 and "holds a sweep with eval" in p.stderr


def test_eval_sweep_defaults_and_commands(trained, tmp_path):
    sw = sweep.plan_sweep(None, ["faults.team.loss_p=0,0.1,0.3,0.5"], eval_source=str(trained), say=lambda *_: None)
    # Evaluation seeds default to fedmarl eval's (the run's seed + 1000 ...), not the training episodes.
    assert sw.seeds == [1000, 1001, 1002] and len(sw.cells) == 12 and sw.mode == "eval"
    assert sw.root.parent == trained / "eval" and sw.root.name.startswith("sweep-")
    assert not sw.root.exists()  # planning creates nothing
    cell = sw.cells[4]
    assert cell.params == {"faults.team.loss_p": "0.1"} and cell.seed == 1001
    assert sweep.command(sw, cell, False)[3:] == [
        "eval",
        str(trained),
        "--episodes",
        "100",
        "--seed",
        "1001",
        "--policy",
        "uav",
        "--set",
        "faults.team.loss_p=0.1",
        "--out",
        str(cell.dir / "eval"),
    ]
    sampled = sweep.plan_sweep(
        None, ["faults.team.loss_p=0,0.1,0.3,0.5"], eval_source=str(trained), sample=True, say=lambda *_: None
    )
    assert sweep.command(sampled, sampled.cells[4], False)[3:12] == sweep.command(sw, cell, False)[3:11] + ["--sample"]
    assert sampled.root != sw.root  # another experiment, another directory
    ck = trained / "checkpoints" / "agents" / "defender_0"
    sw = sweep.plan_sweep(
        None,
        ["faults.team.latency_ms=0,500"],
        seeds="3",
        eval_source=str(ck),
        episodes=7,
        policy="global",
        out=str(tmp_path / "x"),
        say=lambda *_: None,
    )
    assert sweep.command(sw, sw.cells[1], False)[4:11] == [
        str(ck),
        "--episodes",
        "7",
        "--seed",
        "3",
        "--policy",
        "global",
    ]


@pytest.mark.parametrize(
    "key,value",
    [
        ("faults.team.latncy", "0,50"),
        ("faults.tem.latency_ms", "0"),
        ("faults.team.ge_pp", "0.1"),
        ("faults.team.blackout_every", "30"),
        ("faults.team", "perfect,jammed"),
        ("faults.team.loss_p", "0,1.5"),
    ],
)
def test_eval_sweep_bad_grid_key_fails_before_anything_runs(trained, tmp_path, key, value):
    out = tmp_path / "es"
    with pytest.raises(ConfigError) as e:
        sweep.plan_sweep(None, [f"{key}={value}"], eval_source=str(trained), out=str(out), say=lambda *_: None)
    assert e.value.path == f"--grid {key}" and key in str(e.value)
    assert not out.exists()


def test_eval_sweep_unknown_key_on_the_command_line(trained, tmp_path):
    out = tmp_path / "es"
    p = fedmarl(
        "sweep",
        "--eval",
        str(trained),
        "--grid",
        "faults.team.latncy=0,100",
        "--out",
        str(out),
        check=False,
        timeout=60,
    )
    assert p.returncode == 2 and "--grid faults.team.latncy" in p.stderr and "latency_ms" in p.stderr
    assert not out.exists()


def test_eval_sweep_refuses_training_flags(trained, tmp_path):
    def plan(**kw):
        return sweep.plan_sweep(
            kw.pop("config", None), ["faults.team.latency_ms=0"], out=str(tmp_path / "x"), say=lambda *_: None, **kw
        )

    for kw, where in (
        ({"config": "encircle_3v1", "eval_source": str(trained)}, "--eval"),
        ({"mode": "run", "eval_source": str(trained)}, "--mode"),
        ({"last": "0.5", "eval_source": str(trained)}, "--last"),
        ({"episodes": 0, "eval_source": str(trained)}, "--episodes"),
        ({"episodes": 5}, "--episodes"),
        ({"policy": "global"}, "--policy"),
        ({"sample": True}, "--sample"),
    ):
        with pytest.raises(ConfigError) as e:
            plan(**kw)
        assert e.value.path == where, kw
    with pytest.raises(FileNotFoundError, match="no such run directory"):
        plan(eval_source=str(tmp_path / "nothing"))


def _team(trained, sw, cell):
    return fconfig.load_config(trained / "config.toml", grid.cell_overrides(sw.sets, cell.params)).faults.team


def test_fault_study_grid_keys(trained, tmp_path):
    said = []

    def plan(grid, sets=()):
        return sweep.plan_sweep(
            None, grid, seeds="0", sets=list(sets), eval_source=str(trained), out=str(tmp_path / "x"), say=said.append
        )

    # Presets: a string value replaces the link's table; the knobs given beside it stay on top.
    sw = plan(
        ["faults.team.latency_ms=0,500", "faults.team=perfect,good,degraded,contested"], ["faults.team.jitter_ms=7"]
    )
    for c in sw.cells:
        lf = _team(trained, sw, c)
        assert lf.preset == c.params["faults.team"] and lf.latency_ms == float(c.params["faults.team.latency_ms"])
        assert lf.jitter_ms == 7.0
    assert _team(trained, sw, sw.cells[7]).loss == "gilbert_elliott"  # contested keeps its own loss model
    # Bernoulli loss, Gilbert–Elliott bursts and periodic blackouts are plain knobs.
    sw = plan(["faults.team.loss_p=0,0.1,0.3,0.5"])
    assert [_team(trained, sw, c).loss_p for c in sw.cells] == [0.0, 0.1, 0.3, 0.5]
    sw = plan(
        ["faults.team.ge_p=0.05,0.2", "faults.team.ge_r=0.1,0.5"],
        ["faults.team.loss=gilbert_elliott", "faults.team.ge_h=0.1"],
    )
    assert [(lf.ge_p, lf.ge_r, lf.ge_h) for lf in (_team(trained, sw, c) for c in sw.cells)] == [
        (0.05, 0.1, 0.1),
        (0.05, 0.5, 0.1),
        (0.2, 0.1, 0.1),
        (0.2, 0.5, 0.1),
    ]
    sw = plan(["faults.team.blackout_duration_s=0,1,5"], ["faults.team.blackout_every_s=30"])
    assert [(lf.blackout_every_s, lf.blackout_duration_s) for lf in (_team(trained, sw, c) for c in sw.cells)] == [
        (30.0, 0.0),
        (30.0, 1.0),
        (30.0, 5.0),
    ]
    sw = plan(["faults.blackouts=[],[{every_s=30.0,duration_s=5.0}]"])
    assert len(sw.cells) == 2
    assert not said
    # A knob the link model does not read there fails, saying what it needs ...
    for items, sets, hint in (
        (["faults.team.ge_p=0,0.1"], [], "loss=gilbert_elliott"),
        (["faults.team.loss_p=0,0.3"], ["faults.team=degraded"], "loss=bernoulli"),
        (["faults.team.blackout_duration_s=1,5"], [], "blackout_every_s=30"),
        (["faults.fed.ge_r=0.1,0.5"], [], "faults.fed.loss=gilbert_elliott"),
    ):
        with pytest.raises(ConfigError, match=hint) as e:
            plan(items, sets)
        assert e.value.path == f"--grid {items[0].partition('=')[0]}"
    # ... and where it is read in some grid points only, the sweep says where it is not.
    plan(["faults.team=good,degraded", "faults.team.loss_p=0,0.3"])
    assert any("faults.team.loss_p has no effect in 2 of 4" in s and "faults.team=degraded" in s for s in said)
    said.clear()
    plan(["faults.team.latency_ms=0,0.0"])
    assert any("resolve to the same config" in s for s in said)


@settings(max_examples=20, deadline=None)
@given(
    st.permutations(
        ["faults.team=degraded", "faults.team.latency_ms=80", "faults.team.loss=bernoulli", "faults.team.loss_p=0.3"]
    ),
    st.integers(0, 4),
)
def test_grid_key_order_does_not_matter(items, n_base):
    """However the --grid flags are ordered, and whichever knobs are on the grid or in the base
    --set (there in the order --set reads them: later wins), a grid preset never wipes a knob."""
    base = sorted(items[:n_base], key=lambda s: s.partition("=")[0].count("."))
    point = dict(s.split("=") for s in items[n_base:])
    lf = fconfig.load_config(None, grid.cell_overrides(base, point)).faults.team
    assert (lf.preset, lf.latency_ms, lf.loss, lf.loss_p, lf.jitter_ms) == ("degraded", 80.0, "bernoulli", 0.3, 20.0)


# --------------------------------------------------------------------------- federation metrics


def test_round_metrics_by_hand():
    rs = [
        {"accepted": "3", "dropped": "0", "late": "0", "quorum_met": "1"},
        {"accepted": "1", "dropped": "2", "late": "0", "quorum_met": "0"},
        {"accepted": "2", "dropped": "0", "late": "1", "quorum_met": "1"},
    ]
    m = stats.round_metrics(rs)
    old = {
        "fed_rounds": 3,
        "fed_accepted_per_round": 2.0,
        "fed_dropped_per_round": pytest.approx(2 / 3),
        "fed_late_per_round": pytest.approx(1 / 3),
        "fed_quorum_rate": pytest.approx(2 / 3),
    }
    assert {k: m[k] for k in old} == old  # rows from before the modes' columns: the new ones NaN
    assert all(math.isnan(m[k]) for k in ("fed_stale_per_round", "fed_recovered_per_round", "fed_staleness_mean"))
    for r, n_stale, tau in zip(rs, ("0", "1", "0"), ("a:0 b:2", "c:4", "")):
        r.update(stale=n_stale, recovered="1", staleness=tau)
    m = stats.round_metrics(rs)
    assert (m["fed_stale_per_round"], m["fed_recovered_per_round"], m["fed_staleness_mean"]) == (
        pytest.approx(1 / 3),
        1.0,
        2.0,
    )
    assert stats.staleness_values(rs) == [0, 2, 4]
    none = stats.round_metrics([])
    assert none["fed_rounds"] == 0 and math.isnan(none["fed_dropped_per_round"])
    assert not set(stats.ROUND_METRICS) & set(tables.metric_columns({"success": "rate"}))
    assert set(stats.ROUND_METRICS) <= set(tables.metric_columns({"success": "rate"}, fed=True))


def test_training_sweep_reports_federation_rounds(tmp_path):
    """`--grid faults.fed.loss_p=... --grid fed.round_every=...` in debug mode: rounds beside episodes."""
    out = tmp_path / "fs"
    base = [
        "scenario.worlds=2",
        "scenario.max_steps=20",
        "run.episodes=6",
        "learner.batch_size=32",
        "learner.learning_starts=32",
        "learner.buffer_size=4096",
        "fed.deadline_ms=100",
    ]
    fedmarl(
        "sweep",
        "--grid",
        "faults.fed.loss_p=0,0.6",
        "--grid",
        "fed.round_every=1,3",
        "--seeds",
        "0",
        "--jobs",
        "2",
        *_sets(base),
        "--out",
        str(out),
        timeout=240,
    )
    cells = {(c["faults.fed.loss_p"], c["fed.round_every"]): c for c in rows(out / "cells.csv")}
    assert len(cells) == 4
    for (loss, every), c in cells.items():
        rs = rows(out / f"faults.fed.loss_p={loss}__fed.round_every={every}__seed=0" / "rounds.csv")
        assert int(c["fed_rounds"]) == len(rs) > 0
        assert float(c["fed_dropped_per_round"]) == pytest.approx(np.mean([int(r["dropped"]) for r in rs]))
        assert float(c["fed_quorum_rate"]) == pytest.approx(np.mean([int(r["quorum_met"]) for r in rs]))
    assert int(cells[("0", "1")]["fed_rounds"]) > int(cells[("0", "3")]["fed_rounds"])  # rounds every 1 vs 3 episodes
    assert float(cells[("0", "1")]["fed_dropped_per_round"]) == 0.0 and float(cells[("0", "1")]["fed_quorum_rate"]) == 1
    assert float(cells[("0.6", "1")]["fed_dropped_per_round"]) > 0
    res = rows(out / "results.csv")
    assert {
        "fed_rounds_mean",
        "fed_dropped_per_round_mean",
        "fed_quorum_rate_mean",
        "success_rate_mean",
        "mean_return_mean",
        "convergence_episode_mean",
    } <= set(res[0])
    assert "| fed_rounds | fed_accepted_per_round | fed_dropped_per_round |" in (out / "results.md").read_text()
    assert plots.png_size(out / "plots" / "fed_dropped_per_round_vs_faults.fed.loss_p.png") == plots.METRIC_SIZE
    assert len(list((out / "plots" / "curves").glob("*.png"))) == 4

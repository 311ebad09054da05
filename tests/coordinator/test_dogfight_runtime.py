"""dogfight_v0 through the runtime: one process per fighter, missiles stepped by their shooter's process.

The runtime must fly a scenario whose entities are not all processes (a fighter owns its
missile slots, steps them and sends them in its state message) and still give the
single-process core's episodes bit for bit, and `run` must still equal `debug`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.plan import plan_from_config
from fedmarl.sim.scenarios.dogfight_v0 import TEAM_TERMS

from fedmarl import sim
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import FAULTY, fedmarl, rows, sets

SMALL = [
    "scenario.n_blue=2",
    "scenario.n_red=2",
    "scenario.worlds=2",
    "run.episodes=4",
    "run.seed=3",
    "scenario.max_steps=200",
    "learner.algo=random",
    "fed.enabled=false",
]


def _core_episodes(seed: int, W: int, n_episodes_per_world: int, **kw):
    """The reference: all entities in one process (`Scenario.tick`), the runtime's seeds for the
    random blue policy and the scripted red, perfect links (view = truth)."""
    core = sim.make_core("dogfight_v0", **kw)
    blue = [e for e in core.learning]
    red = [e for e in core.scripted if e in core.process_entities]
    rng_blue = {e: np.random.default_rng(np.random.SeedSequence([seed, 13, e])) for e in blue}
    rng_red = {e: np.random.default_rng(np.random.SeedSequence([seed, 7, e])) for e in red}
    space = {e: core.action_space(e) for e in blue}
    nxt = np.zeros(W, dtype=np.int64)
    world = core.reset(seed, np.arange(W), nxt.copy())
    nxt += 1
    episode = np.zeros(W, dtype=np.int64)
    returns = np.zeros((W, core.n_entities))
    out = {}
    while len(out) < W * n_episodes_per_world:
        act = np.zeros((W, core.n_entities, core.act_dim), dtype=np.float32)
        for e in blue:
            lo, hi = space[e].low.astype(np.float32), space[e].high.astype(np.float32)
            act[:, e] = rng_blue[e].uniform(lo, hi, size=(W,) + lo.shape).astype(np.float32)
        for e in red:
            act[:, e] = core.scripted_policy(world, e, rng_red[e])
        j = core.tick(world, act)
        returns += j.rewards
        world = j.world
        ended = j.terminated | j.truncated
        for w in np.nonzero(ended)[0]:
            out[(int(w), int(episode[w]))] = {
                "winner": float(j.outcome["winner"][w]),
                "returns": returns[w, blue].copy(),
            }
        if ended.any():
            idx = np.nonzero(ended)[0]
            world = world.put(idx, core.reset(seed, idx, nxt[idx].copy()))
            episode[idx] = nxt[idx]
            nxt[idx] += 1
            returns[idx] = 0.0
    return out, [core.entities[e] for e in blue]


def test_debug_runtime_flies_dogfight_as_the_core_does(tmp_path):
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(tmp_path / "d"), *sets(SMALL))
    eps = [r for r in rows(tmp_path / "d" / "episodes.csv") if r["status"] == "done"]
    assert len(eps) >= 4
    ref, blue = _core_episodes(3, 2, 4, n_blue=2, n_red=2, max_steps=200)
    assert any(float(r["blue_shots"]) + float(r["red_shots"]) > 0 for r in eps), "nobody fired: a weak test"
    for r in eps:
        want = ref[(int(r["world"]), int(r["episode"]))]
        assert float(r["winner"]) == want["winner"]
        got = np.array([float(r[f"return_{u}"]) for u in blue])
        np.testing.assert_array_equal(got, want["returns"])


@pytest.mark.timeout(240)
def test_dogfight_run_equals_debug_with_faults(tmp_path):
    args = ["dogfight_5v5", "--quiet", *sets(SMALL, FAULTY)]
    fedmarl("run", *args, "--out", str(tmp_path / "run"))
    fedmarl("debug", *args, "--out", str(tmp_path / "debug"))
    a = (tmp_path / "run" / "episodes.csv").read_bytes()
    assert a == (tmp_path / "debug" / "episodes.csv").read_bytes()
    # The team faults withheld team terms (every process decided the same fighters were cut
    # off): without the gating the returns are others.
    fedmarl("debug", *args, "--set", "scenario.team_rewards_need_link=false", "--out", str(tmp_path / "given"))
    assert a != (tmp_path / "given" / "episodes.csv").read_bytes()
    listed = json.loads((tmp_path / "run" / "processes.json").read_text())["processes"]
    procs = {p["uav"] for p in listed if p["uav"] is not None}  # None: the coordinator
    assert procs == {"blue_0", "blue_1", "red_0", "red_1"}, "one process per fighter, none per missile"


def test_a_won_dogfight_counts_as_a_success(tmp_path):
    from fedmarl.sim import make_core
    from fedmarl.sim.core import success_outcome

    # Each scenario says what a success is: the `success` outcome by default, a blue win in dogfight.
    assert success_outcome({"success": "1.0"}) == 1.0 and success_outcome({"winner": "1"}) == 0.0
    assert make_core("avoid_v0").episode_success({"success": 1.0, "winner": "1"}) == 1.0
    won = make_core("dogfight_v0").episode_success
    assert won({"winner": "1.0"}) == 1.0 and won({"winner": 1.0, "success": 0.0}) == 1.0
    assert won({"winner": "-1.0"}) == 0.0 and won({"winner": "0.0"}) == 0.0 and won({"winner": ""}) == 0.0
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(tmp_path / "d"), *sets(SMALL))
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    eps = [r for r in rows(tmp_path / "d" / "episodes.csv") if r["status"] == "done"]
    assert summary["success_rate"] == pytest.approx(sum(float(r["winner"]) > 0 for r in eps) / len(eps))


# Blue learns with a small PPO: 2 fighters x 2 worlds, a rollout of 16 ticks.
PPO_SMALL = [
    *[s for s in SMALL if s != "learner.algo=random"],
    "learner.algo=ppo",
    "learner.hidden=[16, 16]",
    "learner.buffer_size=64",
    "learner.minibatch_size=32",
    "run.episodes=6",
]


def _counters(run_dir):
    metas = sorted((run_dir / "checkpoints" / "agents").glob("*/meta.json"))
    return {m.parent.name: json.loads(m.read_text())["counters"] for m in metas}


def test_one_ppo_policy_for_the_team_in_debug(tmp_path):
    """learner.shared: one PPO learner whose rollout steps hold every blue fighter's rows."""
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(tmp_path / "d"), *sets(PPO_SMALL, ["learner.shared=true"]))
    counters = _counters(tmp_path / "d")
    assert list(counters) == ["blue_0"], "one learner, kept by its first member"
    c = counters["blue_0"]
    assert c["streams"] == 2 * 2 and c["updates"] >= 2  # fighters x worlds; 64 / 4 = 16 ticks per rollout
    assert c["transitions"] == c["ticks"] * 4


def test_federated_ppo_averages_each_rollout_as_it_is_consumed(tmp_path):
    """fed.round_every_updates = 1: a round at the very tick each rollout fills (a member's own
    rollout is 64 / 2 worlds = 32 ticks and its first transition arrives at tick 2, so the k-th
    fills at tick 1 + 32k), and run equals debug."""
    extra = ["fed.enabled=true", "fed.round_every_updates=1", "fed.params=actor,critic", "fed.deadline_ms=100"]
    extra.append("learner.shared=false")  # (debug would share one learner: other rows than run's, by design)
    args = ["dogfight_5v5", "--quiet", *sets(PPO_SMALL, extra)]
    fedmarl("run", *args, "--out", str(tmp_path / "run"))
    fedmarl("debug", *args, "--out", str(tmp_path / "debug"))
    for name in ("episodes.csv", "rounds.csv"):
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "debug" / name).read_bytes(), name
    rounds = rows(tmp_path / "run" / "rounds.csv")
    updates = _counters(tmp_path / "run")["blue_0"]["updates"]
    assert len(rounds) >= 2 and [int(r["round"]) for r in rounds] == list(range(1, len(rounds) + 1))
    assert [int(r["tick"]) for r in rounds] == [1 + 32 * k for k in range(1, len(rounds) + 1)]
    assert len(rounds) in (updates, updates - 1) and all(r["accepted"] == "2" for r in rounds)


def test_rounds_after_updates_are_for_on_policy_learners(tmp_path):
    bad = fedmarl("debug", "default", "--quiet", "--set", "fed.round_every_updates=1", check=False)
    assert bad.returncode != 0 and "fed.round_every_updates" in bad.stderr and "on-policy" in bad.stderr
    both = fedmarl(
        "debug",
        "dogfight_5v5",
        "--quiet",
        *sets(PPO_SMALL, ["fed.round_every_updates=1", "fed.round_every_ticks=5"]),
        check=False,
    )
    assert both.returncode != 0 and "not both" in both.stderr


# 3v3 gives all three team terms (focus fire, target share, spread) in a few hundred ticks.
TEAM3 = [*SMALL, "scenario.n_blue=3", "scenario.n_red=3"]
BLACKOUT = ["faults.team.blackout_every_s=2.0", "faults.team.blackout_duration_s=1.0"]  # ticks 20k .. 20k+9


def _judged(tmp_path, name, extra):
    """A debug run; what blue_0's referee was given and decided, tick by tick: ``(tick, alive
    [W, E], cut_off or None, info)``."""
    plan = plan_from_config(load_config("dogfight_5v5", [*TEAM3, *extra]), tmp_path / name, "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)) for u in plan.entities]
    a, seen = agents[0], []
    cut_off, judge = a.team_links.cut_off, a.stepper.judge

    def recorded_cut_off(t, now):
        mask = cut_off(t, now)
        seen.append([t, a.sc.alive(now) & now.active, mask, None])
        return mask

    def recorded_judge(prev, now, actions, mask=None):
        j = judge(prev, now, actions, mask)
        seen[-1][3] = {k: v.copy() for k, v in j.info.items()}
        return j

    a.team_links.cut_off, a.stepper.judge = recorded_cut_off, recorded_judge
    drive(coord, agents, share=True)
    return plan, seen


def test_team_terms_are_withheld_exactly_while_the_team_link_is_down(tmp_path):
    """A periodic team blackout, 1 s in every 2: inside it every alive fighter with an alive
    teammate is cut off and its team terms are 0; outside they are what the geometry gives.
    The random blue policy ignores rewards, so the run without the gating flies the same ticks."""
    plan, on = _judged(tmp_path, "on", BLACKOUT)
    _, off = _judged(tmp_path, "off", [*BLACKOUT, "scenario.team_rewards_need_link=false"])
    assert [s[0] for s in on] == [s[0] for s in off] and len(on) > 150
    sc, F = plan.scenario, plan.scenario.n_fighters
    team = np.array(sc.teams[:F])
    team_keys = [f"r_{k}" for k in TEAM_TERMS]
    given_inside, given_outside = set(), set()
    for (t, alive, cut, info), (_, _, cut_off_run, info_off) in zip(on, off):
        assert cut_off_run is None  # the knob off: no mask is computed
        dark = t % 20 < 10  # t * dt in [2k, 2k + 1) s
        mates = np.stack([(alive[:, :F] & (team == team[i]) & (np.arange(F) != i)).any(axis=1) for i in range(F)], 1)
        want = dark & alive[:, :F] & mates
        got = np.zeros_like(want) if cut is None else cut[:, :F]
        assert (got == want).all(), t
        for k in sc.info_keys:
            expect = np.where(got, 0.0, info_off[k][:, :F]) if k in team_keys else info_off[k][:, :F]
            assert info[k][:, :F].tobytes() == expect.tobytes(), (t, k)
            if k in team_keys and (info_off[k][:, :F] != 0).any():
                (given_inside if dark else given_outside).add(k)
                if not dark:
                    assert (info[k][:, :F] != 0).any()
    # Not a vacuous check: every team term was there to withhold inside and was given outside.
    assert given_inside == given_outside == set(team_keys)
    a = rows(tmp_path / "on" / "episodes.csv")
    b = rows(tmp_path / "off" / "episodes.csv")
    assert [r["winner"] for r in a] == [r["winner"] for r in b]  # the same games ...
    assert [r["return_blue_0"] for r in a] != [r["return_blue_0"] for r in b]  # ... other returns


@pytest.mark.parametrize("team", [[], ["faults.team.latency_ms=150", "faults.team.jitter_ms=50"]])
def test_links_that_drop_nothing_change_no_row(tmp_path, team):
    """Perfect team links, or latency alone, cut no one off: the rows are those of the run with
    the gating switched off, byte for byte (the other classes' faults on)."""
    extra = [*team, "faults.sense.loss_p=0.3"]
    plan, on = _judged(tmp_path, "on", extra)
    _judged(tmp_path, "off", [*extra, "scenario.team_rewards_need_link=false"])
    assert all(s[2] is None for s in on) and len(on) > 150
    assert (tmp_path / "on" / "episodes.csv").read_bytes() == (tmp_path / "off" / "episodes.csv").read_bytes()


SELF_PLAY = [*PPO_SMALL, "learner.shared=true", "scenario.red_agents=true", "run.self_play_every=2"]


def test_self_play_red_flies_a_frozen_copy_of_blue_and_stays_out_of_blue_s_return(tmp_path):
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(tmp_path / "sp"), *sets(SELF_PLAY))
    eps = [r for r in rows(tmp_path / "sp" / "episodes.csv") if r["status"] == "done"]
    assert eps and "return_red_0" in eps[0]
    for r in eps:  # the mean is blue's, the learning team's
        blue = [float(r[f"return_blue_{i}"]) for i in range(2)]
        assert float(r["mean_return"]) == pytest.approx(np.mean(blue))
    assert list(_counters(tmp_path / "sp")) == ["blue_0"], "red learns nothing and keeps nothing"
    # MADRL vs MADRL at evaluation: red flies blue's trained policy.
    out = fedmarl("eval", str(tmp_path / "sp"), "--episodes", "4", "--out", str(tmp_path / "ev"))
    assert out.returncode == 0 and (tmp_path / "ev" / "eval.json").is_file()


def test_self_play_needs_a_second_team_and_the_team_s_learner_in_one_process(tmp_path):
    for mode, extra, words in (
        ("run", [*SELF_PLAY, "fed.enabled=true"], "fedmarl debug"),
        ("debug", [*SELF_PLAY, "learner.shared=false"], "learner.shared = true"),
        ("debug", [*PPO_SMALL, "learner.shared=true", "run.self_play_every=2"], "red_agents"),
    ):
        p = fedmarl(mode, "dogfight_5v5", "--quiet", "--out", str(tmp_path / mode), *sets(extra), check=False)
        assert p.returncode != 0 and "run.self_play_every" in p.stderr and words in p.stderr, p.stderr


def test_eval_sample_flies_the_team_policy_s_draws_reproducibly(tmp_path):
    """`fedmarl eval --sample`: actions drawn from the trained PPO policy (the same rows twice
    for one seed, other rows than its greedy mode), marked in eval.json; a run without a
    stochastic policy is refused naming --sample."""
    from fedmarl.coordinator.experiments import evaluate

    run = tmp_path / "d"
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(run), *sets(PPO_SMALL, ["learner.shared=true"]))
    a = evaluate.evaluate(run, episodes=6, seed=5, out=tmp_path / "a", sample=True)
    b = evaluate.evaluate(run, episodes=6, seed=5, out=tmp_path / "b", sample=True)
    greedy = evaluate.evaluate(run, episodes=6, seed=5, out=tmp_path / "g")
    assert (tmp_path / "a" / "episodes.csv").read_bytes() == (tmp_path / "b" / "episodes.csv").read_bytes()
    assert (tmp_path / "a" / "episodes.csv").read_bytes() != (tmp_path / "g" / "episodes.csv").read_bytes()
    assert a["actions"] == "sampled" and greedy["actions"] == "greedy" and len(b["rows"]) == 6
    assert json.loads((tmp_path / "a" / "eval.json").read_text())["actions"] == "sampled"
    scripted = tmp_path / "r"
    fedmarl("debug", "dogfight_5v5", "--quiet", "--out", str(scripted), *sets(SMALL))
    bad = fedmarl("eval", str(scripted), "--sample", "--episodes", "2", check=False)
    assert bad.returncode != 0 and "--sample" in bad.stderr and "stochastic" in bad.stderr

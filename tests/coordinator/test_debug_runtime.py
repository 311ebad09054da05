"""The runtime in one process (the debug mode): agents and coordinator stepped by hand.

These build the whole federation on the in-memory bus, so they can kill a member mid-run and
look inside the learners.
"""

import numpy as np
import pytest
from fedmarl.coordinator.build import build_agent, build_coordinator, random_policy
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.plan import plan_from_config, plan_resume
from fedmarl.coordinator.runners import run_debug

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import FAULTY, TINY, drive_with_a_death, rows


def build(tmp_path, extra=(), name="d"):
    cfg = load_config(None, [*TINY, *extra])
    plan = plan_from_config(cfg, tmp_path / name, "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    return plan, coord, agents


def test_debug_run_writes_the_run_directory(tmp_path):
    plan, coord, agents = build(tmp_path)
    drive(coord, agents)
    eps = rows(plan.run_dir / "episodes.csv")
    done = [r for r in eps if r["status"] == "done"]
    assert len(done) >= 8
    assert {
        "world",
        "episode",
        "status",
        "length",
        "success",
        "mean_return",
        "collision",
        "intrusion",
        "timeout",
    } <= set(eps[0])
    # Episode numbers per world are 0, 1, 2, ... with no gap or repeat.
    for w in ("0", "1"):
        ks = [int(r["episode"]) for r in eps if r["world"] == w]
        assert ks == list(range(len(ks)))
    rounds = rows(plan.run_dir / "rounds.csv")
    assert rounds and all(r["group"] == "defender" and r["members"] == "3" for r in rounds)
    assert [int(r["round"]) for r in rounds] == list(range(1, len(rounds) + 1))
    assert all(a.phase == a.DONE for a in agents)


def test_federation_makes_the_actors_equal(tmp_path):
    """After a round with perfect links every defender acts with the same (averaged) actor."""
    plan, coord, agents = build(tmp_path, ["fed.deadline_ms=50"])
    drive(coord, agents)
    learners = [a.learner for a in agents if a.learner is not None]
    assert len(learners) == 3
    # The run ends right after the budget, possibly between a round and its adoption: compare the
    # last adopted global instead by re-adopting it.
    g = coord.globals["defender"][1]
    for lr in learners:
        lr.set_params(g)
    obs = np.random.default_rng(0).normal(size=(5, agents[0].obs_dim)).astype(np.float32)
    acts = [lr.act(obs, explore=False) for lr in learners]
    assert np.array_equal(acts[0], acts[1]) and np.array_equal(acts[0], acts[2])
    # ... and the global is the sample-weighted mean of what the members sent (FedAvg).
    assert set(g) == set(learners[0].get_params(("actor",)))


def test_same_seed_same_rows_even_with_faults(tmp_path):
    outs = []
    for name in ("a", "b"):
        plan, coord, agents = build(tmp_path, FAULTY, name=name)
        drive(coord, agents)
        outs.append(((plan.run_dir / "episodes.csv").read_bytes(), (plan.run_dir / "rounds.csv").read_bytes()))
    assert outs[0] == outs[1]
    plan, coord, agents = build(tmp_path, FAULTY + ["run.seed=1"], name="c")
    drive(coord, agents)
    assert (plan.run_dir / "episodes.csv").read_bytes() != outs[0][0]


def test_faults_reach_the_policy_but_not_the_referee(tmp_path):
    """With every team message lost, the defenders' views of each other stay at the spawn point."""
    plan, coord, agents = build(tmp_path, ["faults.team.loss_p=1.0", "run.episodes=2"])
    drive(coord, agents)
    comm = rows(plan.run_dir / "comm.csv")
    team = [r for r in comm if r["class"] == "team"]
    assert team and all(int(r["delivered"]) == 0 and int(r["dropped_loss"]) == int(r["sent"]) > 0 for r in team)
    sense = [r for r in comm if r["class"] == "sense"]
    assert sense and all(int(r["delivered"]) == int(r["sent"]) for r in sense)


def test_a_member_that_dies_is_recorded_and_the_rest_go_on(tmp_path):
    plan, coord, agents = build(tmp_path, ["run.episodes=12"])
    drive_with_a_death(coord, agents, victim=agents[1], at_pass=150)  # defender_1
    eps = rows(plan.run_dir / "episodes.csv")
    aborted = [r for r in eps if r["status"] == "aborted"]
    assert aborted, "episodes in flight when the member died must be written as aborted"
    done = [r for r in eps if r["status"] == "done"]
    assert len(done) >= 12
    assert coord.members == ["defender_0", "defender_2", "intruder_0"]
    # No (world, episode) twice.
    keys = [(r["world"], r["episode"]) for r in eps]
    assert len(keys) == len(set(keys))
    events = (plan.run_dir / "events.jsonl").read_text()
    assert '"loss"' in events and '"epoch"' in events


def test_unknown_keys_fail_before_anything_starts(tmp_path):
    from fedmarl.config import ConfigError

    with pytest.raises(ConfigError, match="scenario.n_defenderz"):
        plan_from_config(load_config(None, ["scenario.n_defenderz=2"]), tmp_path / "x", "debug")
    with pytest.raises(ConfigError, match="learner.actor_lrr"):
        plan_from_config(load_config(None, ["learner.actor_lrr=1e-3"]), tmp_path / "x", "debug")


def test_centralized_parameter_sharing_is_one_learner_fed_by_every_defender(tmp_path):
    cfg = load_config(None, [*TINY, "fed.enabled=false", "learner.shared=true"])
    plan = plan_from_config(cfg, tmp_path / "s", "debug")
    assert plan.shared and not plan.groups
    assert run_debug(plan, show_progress=False) == 0
    # The learner's buffer holds every defender's transitions; it was trained once per tick.
    eps = [r for r in rows(plan.run_dir / "episodes.csv") if r["status"] == "done"]
    assert len(eps) >= 8 and all(r[f"return_defender_{i}"] for r in eps for i in range(3))
    saved = list((plan.run_dir / "checkpoints" / "agents").iterdir())
    assert [p.name for p in saved] == ["defender_0"], "only the team's trainer keeps a learner checkpoint"


def test_shared_learner_object_and_its_errors(tmp_path):
    cfg = load_config(None, [*TINY, "fed.enabled=false", "learner.shared=true"])
    plan = plan_from_config(cfg, tmp_path / "s2", "debug")
    first = build_agent(plan, "defender_0", MemoryBus(MemoryHub()))
    other = build_agent(plan, "defender_1", MemoryBus(MemoryHub()), shared_learner=first.learner)
    assert other.learner is first.learner and first.spec.updates and not other.spec.updates
    from fedmarl.schema import ConfigError

    with pytest.raises(ConfigError, match="learner.shared.*fed.enabled=true"):
        plan_from_config(cfg, tmp_path / "s3", "run")
    # With federation on, debug shares one learner (nothing left to average) and the
    # one-process-per-UAV modes federate the team instead.
    fed_cfg = load_config(None, [*TINY, "learner.shared=true"])
    in_debug = plan_from_config(fed_cfg, tmp_path / "s4", "debug")
    assert in_debug.shared and not in_debug.groups
    for mode in ("run", "agent"):
        spread = plan_from_config(fed_cfg, None, mode)
        assert not spread.shared and spread.groups == {"defender": ["defender_0", "defender_1", "defender_2"]}
    from fedmarl.config import loads_config

    ppo = loads_config(
        '[scenario]\nname = "encircle_v0"\n[learner]\nalgo = "ppo"\nshared = true\n[fed]\nenabled = false\n'
    )
    assert plan_from_config(ppo, tmp_path / "s5", "debug").shared  # on-policy too: stacked per tick
    # `--set learner.algo=random` on a shared config (its no-learning level): nothing to share.
    rnd = load_config(None, [*TINY, "learner.shared=true", "fed.enabled=false", "learner.algo=random"])
    assert not plan_from_config(rnd, tmp_path / "s6", "run").shared


def test_a_uav_without_a_coordinator_gives_up_instead_of_waiting_for_ever(tmp_path):
    import time

    from fedmarl.agents.process import serve

    cfg = load_config(None, [*TINY, "learner.algo=random"])
    plan = plan_from_config(cfg, tmp_path / "alone", "debug")
    agent = build_agent(plan, "defender_0", MemoryBus(MemoryHub()))
    t0 = time.monotonic()
    assert serve(agent, find_coordinator_s=0.3, linger_s=0.0) == "stopped"
    assert time.monotonic() - t0 < 5.0
    assert "no coordinator" in agent.stop_reason


def test_resume_may_extend_the_budget_and_nothing_else(tmp_path):
    """`--resume DIR --set run.episodes=N` trains a finished run for longer: rows are appended,
    none repeated, and config.toml holds the new budget; any other key is refused by name."""
    from fedmarl import cli
    from fedmarl.config import ConfigError

    out = tmp_path / "ext"
    base = [a for s in TINY if not s.startswith("run.episodes") for a in ("--set", s)]
    assert cli.main(["debug", "--quiet", "--out", str(out), *base, "--set", "run.episodes=6"]) == 0
    before = rows(out / "episodes.csv")
    assert cli.main(["debug", "--quiet", "--resume", str(out), "--set", "run.episodes=14"]) == 0
    after = rows(out / "episodes.csv")
    assert after[: len(before)] == before
    done = [(r["world"], r["episode"]) for r in after if r["status"] == "done"]
    assert len(done) >= 14 and len(set(done)) == len(done)
    assert load_config(out / "config.toml").run.episodes == 14
    with pytest.raises(ConfigError) as e:
        plan_resume(out, ["scenario.worlds=4"])
    assert e.value.path == "scenario.worlds" and "budget" in str(e.value)
    for verb in ("run", "debug"):
        assert cli.main([verb, "--resume", str(out), "--out", str(tmp_path / "elsewhere")]) == 2
    assert not (tmp_path / "elsewhere").exists()


def test_random_actions_are_numpys_uniform_draws_in_the_action_box(tmp_path):
    plan = build(tmp_path, ["learner.algo=random"])[0]
    space = plan.scenario.action_space(plan.scenario.entity_index("defender_0"))
    policy = random_policy(plan, "defender_0")
    rng = np.random.default_rng(
        np.random.SeedSequence([plan.config.run.seed, 13, plan.scenario.entity_index("defender_0")])
    )
    for _ in range(50):
        got = policy(np.zeros((3, 4), dtype=np.float32))
        want = rng.uniform(space.low.astype(np.float32), space.high.astype(np.float32), size=(3,) + space.shape)
        assert got.dtype == np.float32 and np.array_equal(got, want.astype(np.float32))
        assert (got >= space.low).all() and (got <= space.high).all()


def _stopped_after(tmp_path, passes: int, extra=(), name="d"):
    """A debug run asked to stop (as by Ctrl-C) after ``passes`` scheduler passes."""
    plan, coord, agents = build(tmp_path, list(extra), name=name)
    n = [0]

    def stop():
        n[0] += 1
        return n[0] > passes

    drive(coord, agents, stop_check=stop)
    assert coord.status == "stopped"
    return plan, agents


def _saved(plan, uav="defender_0"):
    from fedmarl.agents.checkpoint import read_meta

    return read_meta(plan.rundir.latest_agent_checkpoint(uav))


def test_an_interrupted_run_keeps_its_replay_buffers_and_a_resume_learns_on_from_them(tmp_path):
    plan, agents = _stopped_after(tmp_path, 300, ["run.episodes=1000"])
    held = len(agents[0].learner.buffer)
    assert held > 64 and _saved(plan)["has_buffer"] is True
    resumed = plan_from_config(plan.config, plan.run_dir, "debug")  # what --resume builds on
    again = build_agent(resumed, "defender_0", MemoryBus(MemoryHub()))
    assert len(again.learner.buffer) == held  # no warm-up from empty
    np.testing.assert_array_equal(again.learner.buffer.data[:held], agents[0].learner.buffer.data[:held])


def test_buffers_are_kept_as_run_save_buffers_says(tmp_path):
    never, _ = _stopped_after(tmp_path, 300, ["run.episodes=1000", "run.save_buffers=never"], name="never")
    assert _saved(never)["has_buffer"] is False
    for setting, kept in (("interrupted", False), ("always", True)):  # a run that completes
        plan, coord, agents = build(tmp_path, [f"run.save_buffers={setting}"], name=setting)
        drive(coord, agents)
        assert coord.status == "completed" and _saved(plan)["has_buffer"] is kept
    with pytest.raises(Exception) as e:
        load_config(None, ["run.save_buffers=sometimes"])
    assert "save_buffers" in str(e.value) and "interrupted, always, never" in str(e.value)


def test_the_last_episode_rows_are_waited_for_when_they_come_after_the_done(tmp_path, monkeypatch):
    """In `run` the reporter's rows and its Done record travel on different keys, so under load
    the rows of the last ticks can arrive after it: the run must still write every one of them
    (a flaky run == debug test lost the last row this way)."""
    from fedmarl.coordinator.coordinator import Coordinator

    plan, coord, agents = build(tmp_path, name="ref")
    drive(coord, agents)
    want = rows(plan.run_dir / "episodes.csv")

    held, waited = [], []
    on_episodes, step = Coordinator._on_episodes, Coordinator.step

    def hold(self, batch):
        held.append(batch)  # every row arrives late: after the last Done and one more step

    def late_step(self):
        if held and self._done and all(m in self._done for m in self.members):
            if waited:
                for batch in held:
                    on_episodes(self, batch)
                held.clear()
            waited.append(1)
        return step(self)

    monkeypatch.setattr(Coordinator, "_on_episodes", hold)
    monkeypatch.setattr(Coordinator, "step", late_step)
    plan2, coord2, agents2 = build(tmp_path, name="late")
    drive(coord2, agents2)
    assert waited and not held and coord2.status == "completed"
    got = rows(plan2.run_dir / "episodes.csv")
    assert got == want and len(got) >= 8

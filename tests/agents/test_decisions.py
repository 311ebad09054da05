"""The decision interval (``learner.decision_interval``, ``fedmarl.agents.decisions``) in a running swarm.

A debug swarm of encircle at k = 4 with W = 3 worlds whose episodes end at different ticks (the
intruder spawns close and fast, so intrusions and collisions end most of them early, and the
time limit 61 is not a multiple of 4): what the simulator is sent, and what the learner is
handed, are checked against the referee's per-tick decisions, world by world.
"""

from __future__ import annotations

import numpy as np
import pytest
from fedmarl.agents.decisions import DecisionAssembler, DecisionClock
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.plan import plan_from_config

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError, load_config, loads_config
from tests.coordinator.conftest import TINY

K = 4
SETS = [s for s in TINY if not s.startswith(("scenario.worlds", "scenario.max_steps", "run.episodes"))] + [
    "scenario.worlds=3",
    "scenario.max_steps=61",
    "scenario.intruder_spawn_r_min=9.0",
    "scenario.intruder_spawn_r_max=16.0",
    "scenario.intruder_spawn_speed_max=8.0",
    "run.episodes=12",
    "learner.n_step=1",
    f"learner.decision_interval={K}",
]


class Spy:
    """What one agent's tick engine gave its stepper and its learner, tick by tick."""

    def __init__(self, agent):
        self.agent, self.e = agent, agent.e
        self.judged: dict[int, tuple] = {}  # tick -> (reward [W], terminated [W], truncated [W])
        self.sent: dict[int, tuple] = {}  # tick -> (episode tick after the resets [W], action [W, a])
        self.acted: dict[int, tuple] = {}  # tick -> (obs [W, o], decide [W])
        self.handed: dict[int, object] = {}  # tick -> Transition
        st, lr = agent.stepper, agent.learner
        judge, step_own, act, observe = st.judge, st.step_own, lr.act, lr.observe

        def spy_judge(prev, now, actions, cut_off=None):
            j = judge(prev, now, actions, cut_off)
            self.judged[agent.prog.tick] = (j.rewards[:, self.e].copy(), j.terminated.copy(), j.truncated.copy())
            return j

        def spy_step_own(now, a, judged):
            self.sent[agent.prog.tick] = (now.t.copy(), np.array(a, copy=True))
            return step_own(now, a, judged)

        def spy_act(obs, explore, stream=0, decide=None):
            self.acted[agent.prog.tick] = (np.array(obs, copy=True), None if decide is None else decide.copy())
            return act(obs, explore=explore, stream=stream, decide=decide)

        def spy_observe(tr):
            self.handed[agent.prog.tick] = tr
            return observe(tr)

        st.judge, st.step_own, lr.act, lr.observe = spy_judge, spy_step_own, spy_act, spy_observe


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    plan = plan_from_config(load_config(None, SETS), tmp_path_factory.mktemp("k4") / "run", "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)) for u in plan.entities]
    spies = {a.spec.uav: Spy(a) for a in agents if a.learner is not None}
    drive(coord, agents)
    assert coord.status == "completed"
    return plan, agents, spies


def _decisions(spy, w):
    """World w's decision ticks, in order."""
    return [t for t, (et, _) in sorted(spy.sent.items()) if et[w] % K == 0]


def test_actions_are_held_between_the_decisions_of_each_world(swarm):
    plan, agents, spies = swarm
    intruder = next(a for a in agents if a.spec.uav == "intruder_0")
    assert intruder.decisions.k == 1 and all(a.decisions.k == K for a in agents if a.learner is not None)
    spy = spies["defender_0"]
    ticks = sorted(spy.sent)
    W = plan.config.scenario.worlds
    phases = set()
    for w in range(W):
        held = None
        for t in ticks:
            et, a = spy.sent[t]
            if et[w] % K == 0:  # a decision: the policy was asked, with this world marked
                assert spy.acted[t][1][w], (w, t)
                held = a[w]
            else:
                assert not spy.acted.get(t, (None, np.zeros(W, bool)))[1][w]
                np.testing.assert_array_equal(a[w], held)  # the simulator got the same action
        phases.add(tuple(t % K for t in _decisions(spy, w)[-3:]))
    # new actions at the decisions (noise and observations move), and no tick asked for nothing
    assert all(spy.acted[t][1].any() for t in spy.acted) and set(spy.acted) < set(ticks)
    assert len(phases) > 1, "the worlds decided in phase: a weak test"


def test_one_transition_per_decision_with_the_interval_rewards_summed(swarm):
    plan, agents, spies = swarm
    W = plan.config.scenario.worlds
    for uav, spy in spies.items():
        mate = spies["defender_1" if uav == "defender_0" else "defender_0"]
        peers = agents[[a.spec.uav for a in agents].index(uav)].peers
        ends_inside = 0
        for w in range(W):
            dec = _decisions(spy, w)
            for d, nxt in zip(dec, dec[1:]):
                tr = spy.handed.get(nxt + 1)
                if tr is None:  # the run stopped before it was handed
                    continue
                assert tr.valid[w], (uav, w, d, nxt)
                r = sum(spy.judged[t][0][w] for t in range(d + 1, nxt + 1))
                assert tr.reward[w] == np.float32(r)
                np.testing.assert_array_equal(tr.obs[w], spy.acted[d][0][w])
                np.testing.assert_array_equal(tr.action[w], spy.sent[d][1][w])
                np.testing.assert_array_equal(tr.joint_action[w, peers.index(mate.e)], mate.sent[d][1][w])
                term, trunc = spy.judged[nxt][1][w], spy.judged[nxt][2][w]
                assert (tr.terminated[w], tr.truncated[w]) == (term, trunc)
                if term or trunc:  # the episode ended: the new one decides at once
                    assert spy.sent[nxt][0][w] == 0
                    ends_inside += (nxt - d) % K != 0
                else:
                    assert nxt - d == K
                    np.testing.assert_array_equal(tr.next_obs[w], spy.acted[nxt][0][w])
                for t in range(d + 2, nxt + 1):  # the ticks between: this world's row not valid
                    assert not spy.handed[t].valid[w]
        assert ends_inside > 0, "no episode ended inside an interval: a weak test"
        learner = agents[[a.spec.uav for a in agents].index(uav)].learner
        valid_rows = sum(int(tr.valid.sum()) for tr in spy.handed.values())
        assert len(learner.buffer) == valid_rows < W * len(spy.handed) / 2
        assert len(spy.handed) >= len(spy.sent) - 2  # a batch every tick: the schedules count ticks


def test_the_clock_and_the_assembler_at_one_tick_are_todays():
    clock = DecisionClock(1, 3, 2)
    assert clock.due(np.array([0, 5, 7])) is None
    assert clock.act(None, lambda: np.ones((3, 2), np.float32)).sum() == 6
    plan = plan_from_config(load_config(None, [*TINY, "learner.decision_interval=1"]), None, "debug")
    agent = build_agent(plan, "defender_0", MemoryBus(MemoryHub()))
    assert agent.decisions.k == 1 and type(agent.transitions) is not DecisionAssembler
    with pytest.raises(ValueError, match="integer >= 1"):
        DecisionClock(0, 3, 2)


def _plan(*sets, algo=None):
    """The plan of the default config with ``sets``, or of a bare encircle config of ``algo``."""
    if algo is None:
        return plan_from_config(load_config(None, list(sets)), None, "run")
    src = f'[scenario]\nname = "encircle_v0"\n[learner]\nalgo = "{algo}"\n'
    return plan_from_config(loads_config(src, list(sets)), None, "run")


@pytest.mark.parametrize("bad", ["0", "-2", "2.5", '"4"', "true"])
def test_a_bad_decision_interval_is_refused_naming_it(bad):
    with pytest.raises(ConfigError, match="learner.decision_interval.*integer >= 1"):
        _plan(f"learner.decision_interval={bad}")


def test_n_step_targets_go_with_an_interval_and_on_policy_learners_are_refused():
    assert _plan("learner.decision_interval=4", "learner.n_step=5").decision_interval == 4
    assert _plan("learner.decision_interval=4", "learner.n_step=1").decision_interval == 4
    assert _plan("learner.decision_interval=1", "learner.n_step=5").decision_interval == 1
    with pytest.raises(ConfigError, match="learner.decision_interval.*on-policy"):
        _plan("learner.decision_interval=2", algo="ppo")


def test_gamma_per_second_sets_the_discount_per_decision():
    def plan(*sets):
        return _plan(*sets, algo="matd3")

    p = plan("learner.gamma_per_second=0.9", "learner.decision_interval=4")
    assert p.learner_params["gamma"] == pytest.approx(0.9 ** (4 * 0.05)) and "gamma_per_second" not in p.learner_params
    assert plan("learner.gamma_per_second=0.9").learner_params["gamma"] == pytest.approx(0.9**0.05)
    with pytest.raises(ConfigError, match="learner.gamma_per_second.*not both"):
        _plan("learner.gamma=0.95")  # the default config sets learner.gamma_per_second
    for bad in ("0.0", "1.5", '"x"'):
        with pytest.raises(ConfigError, match="learner.gamma_per_second"):
            plan(f"learner.gamma_per_second={bad}")


def test_an_agent_that_leaves_the_game_inside_an_interval_ends_its_decision_there():
    """A mortal scenario (a downed fighter, an arrived UAV): the decision closes, terminated, at
    the tick the agent left; its decisions while out of the game are not valid."""
    from types import SimpleNamespace

    class Mortal:
        mortal = True

        def alive(self, world):  # the World is its [W, E] alive mask here
            return world

    asm = DecisionAssembler(Mortal(), 0, [0], 1, 2)
    alive = {t: np.array([[True], [t < 2]]) for t in range(10)}  # world 1: gone at tick 2
    handed = {}
    for t in range(10):
        handed[t] = asm.take({}, np.array([True]))
        decide = np.full(2, t % K == 0)
        if t > 0:
            j = SimpleNamespace(
                rewards=np.array([[t], [10.0 * t]]),
                terminated=np.zeros(2, bool),
                truncated=np.zeros(2, bool),
                world=alive[t],
            )
            asm.close(
                j, np.full((2, 1, 1), float(t), np.float32), np.full((2, 1), t, np.float32), None, alive[t - 1], decide
            )
        if decide.any():
            asm.open(
                np.full((2, 1), t, np.float32), np.zeros((2, 1), np.float32), np.full((2, 1), t, np.float32), decide
            )
    left = handed[3]
    assert left.valid.tolist() == [False, True] and left.terminated.tolist() == [False, True]
    assert left.reward[1] == 10 + 20 and left.next_obs[1, 0] == 2
    assert handed[5].valid.tolist() == [True, False] and handed[5].reward[0] == 1 + 2 + 3 + 4
    assert not handed[5].terminated.any()
    assert handed[9].valid.tolist() == [True, False]  # world 1's decision at tick 4 was made out of the game
    assert asm.take_samples() == 3

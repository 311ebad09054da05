"""The work the debug swarm shares (agents.share.TickShare) gives what each agent computes alone.

* the shared referee's judgement equals each agent's own, call by call;
* a debug run with the share writes the same bytes as without it (one learner per UAV, with
  faults, and a learner the team shares);
* batched acting for a shared learner returns exactly what per-agent calls return, and
  leaves the learner's random stream where they leave it.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from fedmarl.agents import share as share_mod
from fedmarl.agents.share import TickShare, rows_exact, same_world
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.plan import plan_from_config

from fedmarl import sim
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config

AVOID = [
    'scenario.name="avoid_v0"',
    "scenario.n_uavs=4",
    "scenario.n_obstacles=4",
    "scenario.max_steps=60",
    'learner.algo="mad3qn"',
    "learner.batch_size=32",
    "learner.learning_starts=64",
    "learner.buffer_size=4096",
    "learner.eps_decay_steps=400",
    "run.checkpoint_every=1",
]


def _run(tmp_path, name, extra, share, config="avoid_4uav", base=AVOID):
    cfg = load_config(config, [*base, *extra])
    plan = plan_from_config(cfg, tmp_path / name, "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents, team = [], None
    for u in plan.entities:
        a = build_agent(plan, u, MemoryBus(hub), shared_learner=team if plan.shared else None)
        team = team or a.learner
        agents.append(a)
    drive(coord, agents, share=share)
    return plan, agents


def _rows(plan):
    rounds = plan.run_dir / "rounds.csv"  # none without federation
    return (plan.run_dir / "episodes.csv").read_bytes(), rounds.read_bytes() if rounds.exists() else b""


@pytest.mark.parametrize(
    "extra",
    [
        ["scenario.worlds=3", "run.episodes=10"],  # federated, a learner per UAV
        ["scenario.worlds=3", "run.episodes=10", "faults.team.latency_ms=1500", "faults.team.loss_p=0.3"],
        ["scenario.worlds=8", "run.episodes=12", "fed.enabled=false", "learner.shared=true"],
        ["scenario.worlds=3", "run.episodes=8", "fed.enabled=false", "learner.shared=true"],
    ],
    ids=["federated", "faulty", "shared-w8", "shared-w3"],
)
def test_sharing_writes_the_same_rows(tmp_path, extra, monkeypatch):
    """With the share on, each shared referee call is checked against the agent's own."""
    calls = {"judge": 0, "hit": 0}
    judge = TickShare.judge

    def checked(self, sc, prev, now, actions, cut_off=None):
        before = self.hits["judge"]
        j = judge(self, sc, prev, now, actions, cut_off)
        own = sc.judge(prev, now, actions) if cut_off is None else sc.judge(prev, now, actions, cut_off=cut_off)
        calls["judge"] += 1
        calls["hit"] += self.hits["judge"] - before
        for f in ("rewards", "terminated", "truncated"):
            assert getattr(j, f).tobytes() == getattr(own, f).tobytes()
        assert {k: v.tobytes() for k, v in j.outcome.items()} == {k: v.tobytes() for k, v in own.outcome.items()}
        assert {k: v.tobytes() for k, v in j.info.items()} == {k: v.tobytes() for k, v in own.info.items()}
        assert same_world(j.world, own.world)
        return j

    monkeypatch.setattr(TickShare, "judge", checked)
    on, agents = _run(tmp_path, "on", extra, share=True)
    assert calls["judge"] > 0 and calls["hit"] >= calls["judge"] // 2  # most calls were shared
    off, _ = _run(tmp_path, "off", extra, share=False)
    assert _rows(on) == _rows(off)
    assert len(_rows(on)[0].splitlines()) > 8


# encircle_v0 (the default config: 3 MATD3 defenders, one scripted intruder), every fault class
# on. Its observe returns column-major arrays while the share hands out row-major rows: the
# actor must give both the same bits (agents.policy.canonical), or debug leaves run's rows.
ENCIRCLE = [
    "scenario.worlds=2",
    "scenario.max_steps=30",
    "run.episodes=4",
    "learner.batch_size=32",
    "learner.learning_starts=16",
    "learner.buffer_size=4096",
    "fed.round_every=1",
    "fed.deadline_ms=100",
    "faults.team.latency_ms=60",
    "faults.team.jitter_ms=30",
    "faults.team.loss_p=0.2",
    "faults.team.blackout_every_s=1.0",
    "faults.team.blackout_duration_s=0.2",
    "faults.fed.loss_p=0.3",
]


def test_sharing_writes_the_same_rows_on_encircle_with_faults(tmp_path):
    on, agents = _run(tmp_path, "on", [], share=True, config=None, base=ENCIRCLE)
    share = agents[0].share
    assert share.hits["observe"] > 0 and share.hits["judge"] > 0  # the shared path really ran
    assert share.hits["own"] > 0  # and the agents' own dynamics were stepped together
    off, _ = _run(tmp_path, "off", [], share=False, config=None, base=ENCIRCLE)
    assert _rows(on) == _rows(off)
    assert len(_rows(on)[0].splitlines()) > 4 and len(_rows(on)[1].splitlines()) > 1


def test_sharing_writes_the_same_rows_with_one_ppo_policy_for_the_team(tmp_path, monkeypatch):
    """dogfight with one PPO policy for blue: its exploring draws take their rows from the
    batched pass (one actor pass per tick for the team, not one per fighter), and the rows are
    those of each fighter's own pass."""
    from fedmarl.agents.policy import Policy

    passes = {"n": 0}
    real = Policy.output_tensor

    def counted(self, obs):
        passes["n"] += 1
        return real(self, obs)

    monkeypatch.setattr(Policy, "output_tensor", counted)
    base = [
        "scenario.n_blue=3",
        "scenario.n_red=2",
        "scenario.worlds=8",
        "scenario.max_steps=60",
        "run.episodes=12",
        "learner.algo=ppo",
        "learner.hidden=[16, 16]",
        "learner.buffer_size=96",
        "learner.minibatch_size=48",
        "learner.shared=true",
        "fed.enabled=false",
    ]
    on, agents = _run(tmp_path, "on", [], share=True, config="dogfight_5v5", base=base)
    share, on_passes = agents[0].share, passes["n"]
    assert share.hits["forward"] > 0 and share.misses["forward"] > 0
    passes["n"] = 0
    off, _ = _run(tmp_path, "off", [], share=False, config="dogfight_5v5", base=base)
    assert _rows(on) == _rows(off)
    assert 0 < on_passes < passes["n"] / 2  # 3 fighters: a third of the passes, give or take
    assert len(_rows(on)[0].splitlines()) > 8


def _learner(seed=5):
    from fedmarl.agents.learners import make_learner

    sc = sim.make_core("avoid_v0", n_uavs=4)
    return sc, make_learner(
        "mad3qn",
        obs_dim=52,
        action_space=sc.action_space(0),
        state_dim=sc.state_dim,
        n_agents=4,
        seed=seed,
        eps_decay_steps=10,
        eps_end=0.3,
    )


@pytest.mark.parametrize("W", [8, 3, 16])
def test_batched_acting_returns_what_per_agent_calls_return(W):
    import torch

    torch.set_num_threads(1)
    sc, mine = _learner()
    _, ref = _learner()
    for lr in (mine, ref):
        lr.ticks = 5  # half-way through the epsilon schedule: both greedy and random rows
    world = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    acts = np.random.default_rng(1).integers(0, 9, (W, 4, 1)).astype(np.float32)
    now = world.advanced(sc.step_entities(world.ent, np.arange(4), acts, world))
    agents = [SimpleNamespace(share=None, e=e, sc=sc, learner=mine) for e in range(4)]
    share = TickShare(agents).attach()
    share._produced(now)  # a World the share made: every agent's view of the truth
    age = np.zeros((W, 4), dtype=np.int64)
    for _tick in range(3):
        obs = [share.observe(sc, now, a.e, age) for a in agents]
        for a, o in zip(agents, obs):
            assert o.tobytes() == sc.observe(now, a.e, age).tobytes()  # the shared observation too
        got = []
        for a, o in zip(agents, obs):  # as UavAgent._act: the batch, or the agent's own call
            g = share.act(a, o, explore=True)
            got.append(g if g is not None else mine.act(o, explore=True, stream=a.e))
        want = [ref.act(o.copy(), explore=True, stream=a.e) for a, o in zip(agents, obs)]
        for g, w_ in zip(got, want):
            assert g.dtype == w_.dtype and g.tobytes() == w_.tobytes()
        # The random stream was drawn alike: the next draws agree.
        assert mine.np_rng.random() == ref.np_rng.random()
        # A gradient step between two ticks changes the network: the next batch sees it.
        with torch.no_grad():
            for lr in (mine, ref):
                for p in lr.q.parameters():
                    p.mul_(0.9)
        now = now.advanced(sc.step_entities(now.ent, np.arange(4), acts, now))
        share._produced(now)
    if rows_exact(mine.policy.net, W, 4, 52):
        assert share.hits["forward"] > 0  # the batch was really shared


def test_a_parameter_change_between_members_is_seen(monkeypatch):
    """A step taken after the first member acted makes the next member's pass a fresh one."""
    import torch

    torch.set_num_threads(1)
    sc, mine = _learner()
    W = 8
    if not rows_exact(mine.policy.net, W, 4, 52):
        pytest.skip("this machine's kernels do not give batches of 8 rows the per-call bits")
    world = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    agents = [SimpleNamespace(share=None, e=e, sc=sc, learner=mine) for e in range(4)]
    share = TickShare(agents).attach()
    share._produced(world)
    obs = [share.observe(sc, world, a.e, None) for a in agents]
    share.act(agents[0], obs[0], explore=False)
    with torch.no_grad():
        for p in mine.q.parameters():
            p.add_(0.5)
    got = share.act(agents[1], obs[1], explore=False)
    assert got.tobytes() == mine.act(obs[1].copy(), explore=False).tobytes()
    assert share.misses["forward"] >= 2


def test_own_views_are_not_shared():
    """A view that is not the share's truth is observed by its agent alone."""
    sc = sim.make_core("avoid_v0", n_uavs=4)
    W = 2
    world = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    agents = [SimpleNamespace(share=None, e=e, sc=sc, learner=None) for e in range(4)]
    share = TickShare(agents).attach()
    o = share.observe(sc, world, 1, None)
    assert o.tobytes() == sc.observe(world, 1, None).tobytes()
    assert share.misses["observe"] == 0 and share.hits["observe"] == 0
    assert share_mod.same_world(world, world.replace(ent=world.ent.copy()))
    assert not share_mod.same_world(world, world.replace(ent=world.ent + 1.0))


def test_each_team_observes_a_world_once_whoever_observes_between():
    """Two observation spaces (dogfight's teams): a red fighter observing the shared World does
    not evict blue's observations of it, so the last blue fighter gets its row from the first
    blue call (one observe_many per team per World)."""
    sc = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    W = 2
    prev = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    acts = np.zeros((W, sc.n_entities, 3), dtype=np.float32)
    agents = [SimpleNamespace(share=None, e=e, sc=sc, learner=None) for e in range(sc.n_entities)]
    share = TickShare(agents).attach()
    now = share.judge(sc, prev, sc.tick(prev, acts).world, acts).world  # a World the share made
    for e in (1, 3, 4, 2, 0):  # blue, red, red, blue, blue: the scheduler's order puts trainers last
        assert share.observe(sc, now, e, None).tobytes() == sc.observe(now, e, None).tobytes()
    assert share.misses["observe"] == 2 and share.hits["observe"] == 3


def test_a_shared_judgement_is_one_of_the_same_team_link_mask():
    """The team-link mask (agents.team_link) is an input of the referee like the worlds: a
    judgement is handed on only for the same mask bytes."""
    sc = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    W = 2
    prev = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    acts = np.zeros((W, sc.n_entities, 3), dtype=np.float32)
    now = sc.tick(prev, acts).world
    cut = np.zeros((W, sc.n_entities), dtype=bool)
    cut[0, :3] = True
    share = TickShare([])
    linked = share.judge(sc, prev, now, acts)
    gated = share.judge(sc, prev, now, acts, cut)
    assert gated is not linked and share.misses["judge"] == 2
    assert share.judge(sc, prev, now, acts, cut.copy()) is gated and share.hits["judge"] == 1
    own = sc.judge(prev, now, acts, cut_off=cut)
    assert gated.info_array.tobytes() == own.info_array.tobytes()
    assert share.judge(sc, prev, now, acts) is not gated  # and no mask is not that mask


def _own_requests(sc, W, seed=3):
    """A judged dogfight World and a random action for every process, as the agents hold them."""
    prev = sc.reset(seed, np.arange(W), np.zeros(W, dtype=np.int64))
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, (W, sc.n_entities, 3)).astype(np.float32)
    now = sc.tick(prev, acts).world
    procs = list(sc.process_entities)
    return now, [(np.asarray(sc.owned_rows(j), dtype=np.intp), acts[:, j]) for j in procs]


def _alone(sc, now, rows, act):
    ent = now.ent.copy()
    ent[:, rows] = sc.step_entities(now.ent[:, rows], rows, np.repeat(act[:, None, :], len(rows), axis=1), now)
    return ent


@pytest.mark.parametrize("W", [1, 2, 8])
def test_own_dynamics_stepped_together_give_each_agent_its_own_bits(W):
    """Every process's rows (a fighter and its missile slots) stepped in one call: each agent
    gets the bytes of its own step, after the checked batches too, and the joint call ran."""
    sc = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    share = TickShare([])
    for tick in range(share_mod._OwnSteps.CHECKS + 4):
        now, reqs = _own_requests(sc, W, seed=tick)
        later = [share.step_own(sc, now, rows, act) for rows, act in reqs]
        for (rows, act), get in zip(reqs, later):
            assert get().tobytes() == _alone(sc, now, rows, act).tobytes()
    (left,) = share._step_checks.values()  # one layout, checked: exact (0 left) or off (False)
    assert left is False or left == 0
    # The joint call served the 4 ticks after the checks, where the layout was exact (here it
    # is, at every W tried); where it was not, nothing was saved.
    assert share.hits["own"] == (0 if left is False else (len(reqs) - 1) * 4)


def test_a_layout_that_steps_other_bits_together_is_stepped_alone():
    """A scenario whose joint step differs in the last bit from the separate ones: the check
    sees it, hands out the separate results, and steps that layout alone from then on."""
    sc = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    real = sc.step_entities

    class Skewed:
        def __getattr__(self, name):
            return getattr(sc, name)

        def step_entities(self, ent, idx, actions, world):
            out = real(ent, idx, actions, world)
            return out if len(idx) <= 3 else np.nextafter(out, np.inf)  # wider calls: other bits

    odd = Skewed()
    share = TickShare([])
    for tick in range(3):
        now, reqs = _own_requests(sc, 2, seed=tick)
        later = [share.step_own(odd, now, rows, act) for rows, act in reqs]
        for (rows, act), get in zip(reqs, later):
            assert get().tobytes() == _alone(sc, now, rows, act).tobytes()
    assert list(share._step_checks.values()) == [False]


def test_an_agent_reading_its_step_before_the_others_ask_gets_its_own():
    """A request read before the next one is in is stepped on its own; the later ones still
    get theirs."""
    sc = sim.make_core("avoid_v0", n_uavs=4)
    W = 3
    prev = sc.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    acts = np.random.default_rng(0).integers(0, 9, (W, 4, 1)).astype(np.float32)
    now = sc.tick(prev, acts).world
    share = TickShare([])
    first = share.step_own(sc, now, np.array([0]), acts[:, 0])
    got0 = first()
    rest = [share.step_own(sc, now, np.array([j]), acts[:, j]) for j in (1, 2, 3)]
    assert got0.tobytes() == _alone(sc, now, np.array([0]), acts[:, 0]).tobytes()
    for j, get in zip((1, 2, 3), rest):
        assert get().tobytes() == _alone(sc, now, np.array([j]), acts[:, j]).tobytes()
    assert len(share._step_checks) == 1  # the three later requests in one (checked) call


def _layouts(x: np.ndarray):
    """The same float32 values laid out four ways: as given, row-major, column-major, and
    row-major starting 4 bytes past an aligned address."""
    buf = np.zeros(x.size + 16, dtype=np.float32)
    off = (-(buf.ctypes.data // 4) % 16) + 1  # one float past a 64-byte boundary
    shifted = buf[off : off + x.size].reshape(x.shape)
    shifted[...] = x
    return [x, np.ascontiguousarray(x), np.asfortranarray(x), shifted]


@pytest.mark.parametrize("W", [2, 3, 8])  # here (MKL, AVX2) 2 and 3 rows took other kernels per layout
@pytest.mark.parametrize("algo", ["matd3", "mad3qn", "ppo"])
def test_acting_gives_the_same_bits_however_the_observation_sits_in_memory(algo, W):
    """The actor's output depends on the values only. encircle's observe returns column-major
    arrays, a TickShare hands out rows of one row-major stack: before agents.policy.canonical
    the two gave different bits for the same values, and debug with the share wrote other rows
    than run (tests/coordinator/test_run_processes.py)."""
    import torch
    from fedmarl.agents.learners import make_learner

    torch.set_num_threads(1)
    sc = sim.make_core("encircle_v0")
    world = sc.reset(3, np.arange(W), np.zeros(W, dtype=np.int64))
    age = np.zeros((W, len(sc.entities)), dtype=np.int64)
    age[1, 2] = -1  # one teammate never heard in world 1: the masked path
    obs = sc.observe(world, 0, age)
    share = TickShare([SimpleNamespace(share=None, e=e, sc=sc, learner=None) for e in range(3)]).attach()
    share._produced(world)
    row = share.observe(sc, world, 0, age)
    assert row.tobytes() == obs.tobytes() and row.strides != obs.strides  # same values, other layout
    space = sc.action_space(0) if algo != "mad3qn" else __import__("gymnasium").spaces.Discrete(5)
    outs = set()
    for x in [*_layouts(obs), row]:  # a fresh learner each: the same weights, noise state and draws
        lr = make_learner(algo, obs_dim=obs.shape[1], action_space=space, state_dim=sc.state_dim, n_agents=3, seed=2)
        acts = [lr.policy.act(x)] + [lr.act(x, explore=e, stream=0) for e in (False, True, True)]
        outs.add(b"|".join(np.asarray(a).tobytes() for a in acts))
    assert len(outs) == 1, (algo, W)

"""Who is cut off from their team's data link (agents.team_link.TeamLinks): the referee's mask."""

import numpy as np
from fedmarl.agents.team_link import TeamLinks
from fedmarl.sim.scenarios.dogfight_v0 import ALIVE
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import sim
from fedmarl.faults import Blackout, FaultModel, FaultsConfig, LinkFaults, Partition

# 3 blue, 2 red: blue_0..2 are entities 0..2, red_0..1 are 3..4 (then the missile slots).
CORE = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
W = 2


def joint_truth(dead=(), inactive=()):
    """S(t) of W worlds with the fighters alive but for ``dead [(world, entity)]``."""
    world = CORE.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    ent, act = world.ent.copy(), world.active.copy()
    for w, e in dead:
        ent[w, e, ALIVE] = 0.0
    for w, e in inactive:
        act[w, e] = False
    return world.replace(ent=ent, active=act)


def links(core=CORE, **faults):
    cfg = FaultsConfig(**faults)
    return TeamLinks(core, FaultModel(11, cfg), core.dt)


def test_a_team_blackout_cuts_off_exactly_its_ticks():
    tl = links(team=LinkFaults(blackout_windows=((1.0, 1.5),)))
    now = joint_truth()
    for t in range(30):
        cut = tl.cut_off(t, now)
        if 10 <= t < 15:  # t * dt in [1.0, 1.5): every team message dropped, both teams
            want = np.zeros((W, CORE.n_entities), dtype=bool)
            want[:, :5] = True
            assert cut is not None and (cut == want).all(), t
        else:
            assert cut is None, t


def test_a_partition_cuts_off_the_fighter_alone_not_the_pair():
    part = Partition(groups=(("blue_0",), ("blue_1", "blue_2")), start_s=0.5, end_s=1.0)
    tl = links(partitions=(part,))
    now = joint_truth()
    assert tl.cut_off(4, now) is None
    cut = tl.cut_off(5, now)
    assert cut is not None and np.flatnonzero(cut[0]).tolist() == [0] and (cut[0] == cut[1]).all()
    assert tl.cut_off(10, now) is None


def test_only_alive_teammates_count():
    # A blackout of blue_1's links: blue_0 and blue_2 still hear each other, blue_1 hears no one.
    tl = links(blackouts=(Blackout(nodes=("blue_1",), classes=("team",), windows=((0.0, 1.0),)),))
    cut = tl.cut_off(3, joint_truth())
    assert np.flatnonzero(cut[0]).tolist() == [1] and np.flatnonzero(cut[1]).tolist() == [1]
    # blue_2 shot down in world 0, blue_2 departed in world 1: blue_0's only teammate left is
    # blue_1, whose messages do not reach it -> blue_0 is cut off there too.
    cut = tl.cut_off(3, joint_truth(dead=[(0, 2)], inactive=[(1, 2)]))
    assert np.flatnonzero(cut[0]).tolist() == [0, 1] and np.flatnonzero(cut[1]).tolist() == [0, 1]
    # With blue_1 dead as well, blue_0 has no team to lose (nothing to withhold), and the dead
    # are never cut off: no one is.
    cut = tl.cut_off(3, joint_truth(dead=[(0, 1), (0, 2), (1, 1), (1, 2)]))
    assert cut is None
    assert tl.cut_off(10, joint_truth()) is None  # after the window


def test_latency_and_queue_drops_do_not_cut_a_link():
    late = links(team=LinkFaults(latency_ms=5000.0, jitter_ms=3000.0))
    # 100 B/s with a 100-byte queue: the stateful Link tail-drops most messages; the pure
    # decision (the only one every process can make) delivers them all.
    queued = links(team=LinkFaults(bandwidth_bytes_s=100.0, queue_bytes=100))
    lk = queued.model.link("blue_1", "blue_0", "team")
    drops = [lk.send(t, t * CORE.dt, 80).dropped for t in range(20)]
    assert drops.count("queue") > 10
    now = joint_truth()
    assert all(late.cut_off(t, now) is None and queued.cut_off(t, now) is None for t in range(20))


def test_no_mask_without_faults_or_without_team_terms():
    blackout = LinkFaults(blackout_windows=((0.0, 10.0),))
    off = sim.make_core("dogfight_v0", n_blue=3, n_red=2, team_rewards_need_link=False)
    assert not TeamLinks(CORE, None, CORE.dt).active  # perfect links: no fault model
    assert not links().active  # a fault model with perfect team links
    assert not links(sense=blackout, fed=LinkFaults(loss_p=0.5)).active  # other classes only
    assert not links(core=off, team=blackout).active  # the knob off
    assert not links(core=sim.make_core("avoid_v0"), team=blackout).active  # a scenario without team terms
    assert links(team=blackout).active and links(team=blackout).cut_off(0, joint_truth()) is not None


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    tick=st.integers(0, 5000),
    dead=st.lists(st.tuples(st.integers(0, W - 1), st.integers(0, 4)), max_size=6),
)
def test_the_mask_is_the_definition(seed, tick, dead):
    """Cut off = some alive teammate, and no alive teammate's message of the tick not dropped
    and not corrupted (by ``FaultModel.decide``), under bursty loss and corruption."""
    faults = FaultsConfig(
        team=LinkFaults(preset="contested", loss="gilbert_elliott", ge_p=0.3, ge_r=0.3, ge_h=0.0, corrupt_p=0.2)
    )
    model = FaultModel(seed, faults)
    now = joint_truth(dead=dead)
    cut = TeamLinks(CORE, model, CORE.dt).cut_off(tick, now)
    cut = np.zeros((W, CORE.n_entities), dtype=bool) if cut is None else cut
    alive = CORE.alive(now) & now.active
    names, teams = CORE.entities, CORE.teams
    for w in range(W):
        for i in CORE.process_entities:
            mates = [j for j in CORE.process_entities if j != i and teams[j] == teams[i] and alive[w, j]]
            heard = []
            for j in mates:
                d = model.decide(names[j], names[i], "team", tick, tick * CORE.dt)
                heard.append(d.dropped is None and not d.corrupt)
            assert cut[w, i] == (bool(alive[w, i]) and bool(mates) and not any(heard)), (w, i)
    assert not cut[:, CORE.n_fighters :].any()  # missile slots are not processes

"""Updates screened before aggregation (issue 15, item 3), against hand-made updates.

The pure screen (`fedmarl.strategies.screen_norms`) first, then a real Coordinator on the
in-memory bus fed updates by hand-made members: the samples cap, the norm bound (clip and
reject), the rounds.csv fields and the events.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fedmarl.coordinator.coordinator import Coordinator, CoordinatorSpec
from fedmarl.coordinator.runfiles import RunFiles

from fedmarl import keys, strategies, wire
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError, FedConfig, load_config
from fedmarl.strategies import Update, screen_norms, update_distance

RNG = np.random.default_rng(3)


def _model(scale=1.0, shift=0.0):
    return {
        "actor.0.weight": (RNG.standard_normal((8, 4)) * scale + shift).astype(np.float32),
        "actor.0.bias": (RNG.standard_normal(8) * scale + shift).astype(np.float32),
    }


def _near(g, eps):
    return {k: (v + eps * RNG.standard_normal(v.shape)).astype(np.float32) for k, v in g.items()}


def _norm(p):
    return math.sqrt(sum(float(np.sum(v.astype(np.float64) ** 2)) for v in p.values()))


def test_clip_pulls_an_update_back_onto_the_bound_and_leaves_the_honest_alone():
    g = _model()
    honest = [Update(_near(g, 0.01), 10, f"d{i}") for i in range(2)]
    evil = Update({k: np.full_like(v, 1e6) for k, v in g.items()}, 10, "d2")
    s = screen_norms(honest + [evil], g, 0.5, norm="relative", action="clip")
    assert [i for i, _ in s.clipped] == [2] and not s.rejected
    assert s.bound == pytest.approx(0.5 * _norm(g))
    assert update_distance(s.updates[2].params, g) == pytest.approx(s.bound, rel=1e-5)
    for a, b in zip(s.updates[:2], honest):
        assert all(np.array_equal(a.params[k], b.params[k]) for k in g)
    # The direction is kept: the clipped update is on the segment from g to the attacker's.
    d = s.updates[2].params["actor.0.bias"] - g["actor.0.bias"]
    assert np.all(d > 0)


def test_reject_leaves_it_out_and_absolute_bounds_are_absolute():
    g = _model()
    ups = [Update(_near(g, 0.01), 1, "a"), Update(_near(g, 3.0), 1, "b")]
    s = screen_norms(ups, g, 1.0, norm="absolute", action="reject")
    assert s.kept == [0] and [i for i, _ in s.rejected] == [1] and s.bound == 1.0
    assert "beyond" in s.rejected[0][1]
    assert screen_norms(ups, g, 0.0).updates == ups  # 0: no bound


def test_with_no_global_yet_the_median_is_the_reference():
    base = _model()
    ups = [Update(_near(base, 0.01), 1, f"d{i}") for i in range(3)]
    ups.append(Update({k: np.full_like(v, 1e6) for k, v in base.items()}, 1, "evil"))
    ups.append(Update({k: np.full_like(v, -1e6) for k, v in base.items()}, 1, "evil2"))
    s = screen_norms(ups, None, 0.5)
    assert sorted(i for i, _ in s.clipped) == [3, 4]
    avg = strategies.fedavg(s.updates)
    assert update_distance(avg.params, base) < 0.6 * _norm(base)


def test_config_knobs():
    f = FedConfig(max_update_norm=2.0, update_norm="absolute", norm_action="reject")
    assert (f.max_update_norm, f.update_norm, f.norm_action) == (2.0, "absolute", "reject")
    for bad in (["fed.max_update_norm=-1"], ["fed.norm_action=drop"], ["fed.update_norm=l1"]):
        with pytest.raises(ConfigError):
            load_config(None, bad)


# ---------------------------------------------------------------------------- the coordinator

MEMBERS = ["defender_0", "defender_1", "defender_2"]
W = 4


def _coordinator(tmp_path, **fed):
    spec = CoordinatorSpec(
        run_id="s",
        expected=MEMBERS,
        groups={"defender": MEMBERS},
        worlds=W,
        episodes_budget=0,
        dt=0.1,
        strategy=fed.pop("strategy", "fedavg"),
        strategy_kwargs={},
        quorum=1.0,
        deadline_s=1.0,
        checkpoint_every=0,
        fed=FedConfig(**fed),
    )
    hub = MemoryHub()
    coord = Coordinator(spec, MemoryBus(hub), RunFiles(tmp_path, episode_columns=["world", "episode", "status"]))
    coord.members, coord.phase, coord.epoch = list(MEMBERS), coord.RUNNING, 0
    return coord, MemoryBus(hub)


def _send(bus, uav, rnd, tick, samples, params):
    bus.publish(
        keys.fed_up("s", "defender", uav),
        wire.encode(
            wire.LocalUpdate(
                run="s", sender=uav, group="defender", round=rnd, tick=tick, samples=samples, params=params
            )
        ),
    )


def _rounds(tmp_path):
    import csv

    with open(tmp_path / "rounds.csv", newline="") as f:
        return list(csv.DictReader(f))


def _events(tmp_path, kind):
    return [e for e in map(json.loads, (tmp_path / "events.jsonl").read_text().splitlines()) if e["event"] == kind]


@pytest.mark.parametrize("strategy", ["fedavg", "fedavgm", "median", "trimmed_mean"])
def test_the_poisoned_update_of_the_issue_stays_within_the_bound_in_every_strategy(tmp_path, strategy):
    coord, bus = _coordinator(tmp_path, max_update_norm=0.5, strategy=strategy)
    g = _model()
    for rnd in (1, 2, 3):
        ref = coord.globals["defender"][1] if "defender" in coord.globals else g
        for u in MEMBERS[:2]:
            _send(bus, u, rnd, 50 * rnd, 50 * W, _near(ref, 0.01))
        _send(bus, "defender_2", rnd, 50 * rnd, 10**9, {k: np.full_like(v, 1e6) for k, v in g.items()})
        coord.step()
        new = coord.globals["defender"][1]
        # the bound is 0.5 of the reference's norm; FedAvg of one clipped of three moves a third of it
        assert update_distance(new, ref) <= 0.5 * _norm(ref) + 1e-3, (rnd, update_distance(new, ref))
        assert np.abs(new["actor.0.weight"]).max() < 10
    rows = _rounds(tmp_path)
    assert [r["round"] for r in rows] == ["1", "2", "3"]
    for r in rows:
        assert r["capped"] == "1" and r["clipped"] == "1", r
        assert r["screened"] == "defender_2:cap defender_2:clip", r
        assert r["accepted"] == "3" and r["rejected"] == "0"
    ev = _events(tmp_path, "screened")
    assert [(e["round"], e["uav"], e["action"]) for e in ev] == [
        (r, "defender_2", a) for r in (1, 2, 3) for a in ("cap", "clip")
    ]
    assert "samples 1000000000 capped to 204" in ev[0]["detail"]
    p = coord.progress()
    assert p["clipped"] == 6 and p["rejected"] == 0


def test_samples_are_capped_at_what_a_member_could_have_collected(tmp_path):
    coord, bus = _coordinator(tmp_path)
    g = _model()
    # Round 1 at tick 99: at most 100 ticks x 4 worlds since the start; round 2 at tick 149: 50 x 4.
    _send(bus, "defender_0", 1, 99, 400, _near(g, 0.01))
    _send(bus, "defender_1", 1, 99, 401, _near(g, 0.01))
    _send(bus, "defender_2", 1, 99, 10**9, {k: v + 1.0 for k, v in g.items()})
    coord.step()
    first = coord.globals["defender"][1]
    # Equal weights after the cap: the mean of the three.
    assert coord.progress()["clipped"] == 2
    for u, extra in zip(MEMBERS, (200, 0, 200)):
        _send(bus, u, 2, 149, extra, _near(first, 0.01))
    coord.step()
    rows = _rounds(tmp_path)
    assert [r["capped"] for r in rows] == ["2", "0"]
    assert rows[0]["screened"] == "defender_1:cap defender_2:cap"
    ev = _events(tmp_path, "screened")
    assert all(e["action"] == "cap" for e in ev) and "capped to 400" in ev[0]["detail"]
    # The caps are in the weights: the first round's global is the plain mean.
    # (Zero-sample updates still weigh 1, as before the screen.)


def test_reject_mode_leaves_the_attacker_out_of_the_global(tmp_path):
    coord, bus = _coordinator(tmp_path, max_update_norm=0.5, norm_action="reject")
    g = _model()
    coord.globals["defender"] = (0, g)
    ups = {u: _near(g, 0.01) for u in MEMBERS[:2]}
    for u, p in ups.items():
        _send(bus, u, 1, 10, 40, p)
    _send(bus, "defender_2", 1, 10, 40, {k: -50 * v for k, v in g.items()})
    coord.step()
    new = coord.globals["defender"][1]
    want = strategies.fedavg([Update(ups[u], 40, u) for u in MEMBERS[:2]]).params
    assert all(np.array_equal(new[k], want[k]) for k in want)
    r = _rounds(tmp_path)[0]
    assert (r["rejected"], r["accepted"], r["clipped"], r["screened"]) == ("1", "2", "0", "defender_2:reject")
    assert coord.progress()["rejected"] == 1


def test_a_median_step_bound_is_set_by_the_honest_majority():
    g = _model()
    honest = [Update(_near(g, 0.01), 1, f"h{i}") for i in range(3)]
    # Far from g by 50 honest steps, yet well inside a bound relative to the model's size.
    evil = Update(_near(g, 0.5), 1, "evil")
    assert not screen_norms(honest + [evil], g, 3.0, norm="relative").clipped
    s = screen_norms(honest + [evil], g, 3.0, norm="median_step")
    steps = sorted(update_distance(u.params, g) for u in honest + [evil])
    assert s.bound == pytest.approx(3.0 * (steps[1] + steps[2]) / 2)
    assert [i for i, _ in s.clipped] == [3]
    assert update_distance(s.updates[3].params, g) == pytest.approx(s.bound, rel=1e-5)


def _stepped(g, step):
    return {k: (g[k] + step[k]).astype(np.float32) for k in g}


def test_a_reversed_step_is_left_out_by_direction_and_passes_every_norm_bound():
    from fedmarl.strategies import screen_directions

    g = _model()
    common = {k: 0.05 * RNG.standard_normal(v.shape) for k, v in g.items()}  # the majority's direction
    honest = [
        Update(_stepped(g, {k: common[k] + 0.02 * RNG.standard_normal(v.shape) for k, v in g.items()}), 1, f"h{i}")
        for i in range(3)
    ]
    own = {k: common[k] + 0.02 * RNG.standard_normal(v.shape) for k, v in g.items()}
    flipped = Update(_stepped(g, {k: -own[k] for k in own}), 1, "flip")
    ups = honest + [flipped]
    assert not screen_norms(ups, g, 3.0, norm="median_step").clipped  # its norm is an honest one
    s = screen_directions(ups, g, 0.0)
    assert [i for i, _ in s.rejected] == [3] and "cosine -" in s.rejected[0][1]
    assert s.kept == [0, 1, 2] and [u.sender for u in s.updates] == ["h0", "h1", "h2"]
    # Off, without a global model, or with fewer than three updates: everything passes.
    assert screen_directions(ups, g, -1.0).rejected == []
    assert screen_directions(ups, None, 0.0).rejected == []
    assert screen_directions([honest[0], flipped], g, 0.0).rejected == []
    with pytest.raises(ConfigError, match="min_step_cosine"):
        FedConfig(min_step_cosine=1.5)


def test_the_coordinator_rejects_a_sign_flipped_update_and_counts_it(tmp_path):
    coord, bus = _coordinator(tmp_path, min_step_cosine=0.0)
    g = _model()
    coord.globals["defender"] = (0, g)
    common = {k: 0.05 * RNG.standard_normal(v.shape) for k, v in g.items()}
    ups = {
        u: _stepped(g, {k: common[k] + 0.01 * RNG.standard_normal(v.shape) for k, v in g.items()}) for u in MEMBERS[:2]
    }
    for u, p in ups.items():
        _send(bus, u, 1, 10, 40, p)
    _send(bus, "defender_2", 1, 10, 40, _stepped(g, {k: -common[k] for k in common}))
    coord.step()
    new = coord.globals["defender"][1]
    want = strategies.fedavg([Update(ups[u], 40, u) for u in MEMBERS[:2]]).params
    assert all(np.array_equal(new[k], want[k]) for k in want)
    r = _rounds(tmp_path)[0]
    assert (r["rejected"], r["accepted"], r["screened"]) == ("1", "2", "defender_2:reject")
    ev = _events(tmp_path, "screened")
    assert ev[0]["uav"] == "defender_2" and "median step" in ev[0]["detail"]

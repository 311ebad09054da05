"""Fault models: statistics match the configured distributions, decisions are pure and exact in time."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl.config import ConfigError, load_config
from fedmarl.faults import (
    COMM_COLUMNS,
    PRESETS,
    Blackout,
    Delivery,
    FaultModel,
    FaultsConfig,
    LinkFaults,
    LinkOverride,
    Partition,
    _mix64,
    _mix64_np,
    _uniform,
    _uniform_np,
)


def model(seed: int = 0, **team) -> FaultModel:
    return FaultModel(seed, FaultsConfig(team=LinkFaults(**team)))


def decisions(fm: FaultModel, n: int, src="a", dst="b", cls="team", dt=0.05, size=100) -> list[Delivery]:
    return [fm.decide(src, dst, cls, i, i * dt, size) for i in range(n)]


def test_perfect_links_deliver_everything_at_once():
    fm = FaultModel(0)
    for d in decisions(fm, 100):
        assert d == Delivery()
    assert all(p.preset == name for name, p in PRESETS.items())
    assert PRESETS["perfect"].perfect and not PRESETS["good"].perfect


def test_hash_rng_scalar_and_vector_agree_and_look_uniform():
    key = 0xDEADBEEF12345678
    vec = _uniform_np(key, 1000, 64)
    assert [_uniform(key, 1000 + i) for i in range(64)] == vec.tolist()
    x = np.arange(10, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    assert [_mix64(int(v)) for v in x] == _mix64_np(x).tolist()
    u = _uniform_np(key, 0, 100_000)
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() - 1 / 12) < 0.002
    assert 0.0 <= u.min() and u.max() < 1.0


def test_bernoulli_loss_within_three_sigma():
    p, n = 0.1, 20_000
    lost = sum(d.dropped == "loss" for d in decisions(model(1, loss_p=p), n))
    assert abs(lost / n - p) <= 3 * math.sqrt(p * (1 - p) / n)


def _bursts(flags: list[bool]) -> list[int]:
    out, run = [], 0
    for f in flags:
        if f:
            run += 1
        elif run:
            out.append(run)
            run = 0
    if run:
        out.append(run)
    return out


def test_gilbert_elliott_bursts_have_mean_length_one_over_r():
    p, r, n = 0.05, 0.25, 100_000
    fm = model(2, loss="gilbert_elliott", ge_p=p, ge_r=r, ge_k=1.0, ge_h=0.0)
    lost = [d.dropped == "loss" for d in decisions(fm, n)]
    bursts = _bursts(lost)
    mean = sum(bursts) / len(bursts)
    sd_mean = math.sqrt((1 - r) / r**2) / math.sqrt(len(bursts))
    assert abs(mean - 1 / r) <= 4 * sd_mean, (mean, 1 / r, sd_mean)
    # Stationary loss rate p / (p + r).
    assert abs(sum(lost) / n - p / (p + r)) < 0.02


def test_gilbert_elliott_loss_inside_states():
    p, r, k, h, n = 0.1, 0.3, 0.9, 0.2, 60_000
    fm = model(3, loss="gilbert_elliott", ge_p=p, ge_r=r, ge_k=k, ge_h=h)
    st_ = fm._link_static("a", "b", "team")
    bad = [st_.ge_bad(i) for i in range(n)]
    lost = [d.dropped == "loss" for d in decisions(fm, n)]
    in_bad = [l for l, b in zip(lost, bad) if b]
    in_good = [l for l, b in zip(lost, bad) if not b]
    assert abs(sum(in_bad) / len(in_bad) - (1 - h)) < 0.02
    assert abs(sum(in_good) / len(in_good) - (1 - k)) < 0.01


def test_gilbert_elliott_state_does_not_depend_on_query_order():
    kw = dict(loss="gilbert_elliott", ge_p=0.05, ge_r=0.2, ge_k=0.95, ge_h=0.1)
    n = 20_000
    seq = decisions(model(4, **kw), n)
    fm = model(4, **kw)
    order = list(range(n))
    random.Random(0).shuffle(order)
    order = [n - 1, 9_000] + order  # jump far ahead first
    shuffled = {i: fm.decide("a", "b", "team", i, i * 0.05, 100) for i in order}
    assert [shuffled[i] for i in range(n)] == seq


def test_periodic_blackout_is_exact_to_the_tick():
    dt = 0.05  # ticks are 50 ms: offset 1 s, every 2 s, 0.5 s dark
    fm = model(0, blackout_every_s=2.0, blackout_duration_s=0.5, blackout_offset_s=1.0)
    for k, d in enumerate(decisions(fm, 2_000, dt=dt)):
        ms = 50 * k
        dark = ms >= 1000 and (ms - 1000) % 2000 < 500
        assert (d.dropped == "blackout") == dark, k


def test_blackout_windows_are_half_open_and_exact():
    fm = model(0, blackout_windows=((1.25, 1.5), (3.0, 3.05)))
    dark = [k for k, d in enumerate(decisions(fm, 100, dt=0.05)) if d.dropped == "blackout"]
    assert dark == [25, 26, 27, 28, 29, 60]


def test_node_and_global_blackouts_and_partitions():
    cfg = FaultsConfig(
        blackouts=(Blackout(nodes=("b",), windows=((1.0, 2.0),)), Blackout(windows=((5.0, 6.0),), classes=("fed",))),
        partitions=(Partition(groups=(("a", "b"), ("c",)), start_s=3.0, end_s=4.0),),
    )
    fm = FaultModel(0, cfg)

    def d(s, r, t, cls="team"):
        return fm.decide(s, r, cls, int(t * 20), t, 10).dropped

    assert d("a", "b", 1.5) == "blackout" and d("b", "c", 1.5) == "blackout" and d("a", "c", 1.5) is None
    assert d("a", "b", 2.0) is None
    assert d("a", "c", 5.5) is None and d("a", "c", 5.5, "fed") == "blackout"
    assert d("a", "c", 3.5) == "partition" and d("c", "b", 3.5) == "partition"
    assert d("a", "b", 3.5) is None and d("a", "x", 3.5) is None and d("a", "c", 4.0) is None


def _ks(sample: np.ndarray, cdf) -> float:
    x = np.sort(sample)
    n = len(x)
    f = np.array([cdf(v) for v in x])
    return max(np.max(np.arange(1, n + 1) / n - f), np.max(f - np.arange(n) / n))


@pytest.mark.parametrize(
    "dist,lat,jit,cdf",
    [
        ("uniform", 50.0, 10.0, lambda x: min(max((x - 40.0) / 20.0, 0.0), 1.0)),
        ("normal", 100.0, 10.0, lambda x: 0.5 * (1 + math.erf((x - 100.0) / (10.0 * math.sqrt(2))))),
        ("pareto", 20.0, 10.0, lambda x: 0.0 if x < 20 else 1 - (1 + (x - 20.0) / 20.0) ** -3.0),
    ],
)
def test_latency_distribution_matches(dist, lat, jit, cdf):
    n = 20_000
    fm = model(5, latency_ms=lat, jitter_ms=jit, jitter_dist=dist)
    ms = np.array([d.delay_s * 1e3 for d in decisions(fm, n, size=0)])
    # Kolmogorov–Smirnov at alpha = 0.001.
    assert _ks(ms, cdf) < 1.95 / math.sqrt(n)
    if dist == "pareto":
        assert abs(ms.mean() - (lat + jit)) < 0.5  # mean excess = jitter_ms


def test_bandwidth_adds_transmission_time():
    fm = model(0, latency_ms=10.0, bandwidth_bytes_s=1000.0)
    assert fm.decide("a", "b", "team", 0, 0.0, 500).delay_s == pytest.approx(0.5 + 0.010)


def test_queue_delays_then_tail_drops():
    fm = model(0, bandwidth_bytes_s=1000.0, queue_bytes=2500)
    link = fm.link("a", "b", "team")
    out = [link.send(i, t, 1000) for i, t in enumerate([0.0, 0.1, 0.2, 1.5])]
    assert out[0].delay_s == pytest.approx(1.0)
    assert out[1].delay_s == pytest.approx(1.9)  # waits 0.9 s for message 0, then 1 s on the wire
    assert out[2].dropped == "queue"  # 1800 B still queued + 1000 B > 2500 B
    assert out[3].delay_s == pytest.approx(0.5 + 1.0)  # the queue drained to 500 B
    assert link.counters.dropped["queue"] == 1 and link.counters.delivered == 3
    with pytest.raises(ValueError, match="increasing index"):
        link.send(2, 1.0, 10)


def test_no_reordering_keeps_arrivals_in_order():
    kw = dict(latency_ms=20.0, jitter_ms=30.0, jitter_dist="uniform")
    free = model(6, **kw).link("a", "b", "team")
    fifo = model(6, reorder=False, **kw).link("a", "b", "team")

    def arrivals(link):
        return [0.01 * i + d.delay_s for i in range(2_000) if (d := link.send(i, 0.01 * i, 10)).delivered]

    a_free, a_fifo = arrivals(free), arrivals(fifo)
    assert any(y < x for x, y in zip(a_free, a_free[1:]))  # jitter reorders...
    assert all(y >= x for x, y in zip(a_fifo, a_fifo[1:]))  # ...unless reordering is off


def test_duplicate_and_corrupt_rates_and_deterministic_bit_flip():
    n, p = 20_000, 0.05
    ds = decisions(model(7, duplicate_p=p, corrupt_p=p, latency_ms=5.0), n)
    for rate in (sum(d.duplicate for d in ds) / n, sum(d.corrupt for d in ds) / n):
        assert abs(rate - p) <= 3 * math.sqrt(p * (1 - p) / n)
    fm = model(7, corrupt_p=1.0)
    payload = bytes(range(256)) * 4
    bad = fm.corrupt_payload("a", "b", "team", 3, payload)
    diff = np.unpackbits(np.frombuffer(bad, np.uint8) ^ np.frombuffer(payload, np.uint8))
    assert diff.sum() == 1
    assert bad == fm.corrupt_payload("a", "b", "team", 3, payload)
    assert bad != fm.corrupt_payload("a", "b", "team", 4, payload)


def test_position_noise_is_normal_pure_and_per_message():
    fm = model(3, noise_std=2.0)
    z = fm.position_noise("a", "b", "team", 5, (4000, 1, 2))
    assert z.shape == (4000, 1, 2) and abs(z.mean()) < 4 * 2.0 / math.sqrt(8000)
    assert abs(z.std() - 2.0) < 0.1
    assert np.array_equal(
        z, FaultModel(3, FaultsConfig(team=LinkFaults(noise_std=2.0))).position_noise("a", "b", "team", 5, (4000, 1, 2))
    )
    assert not np.array_equal(z, fm.position_noise("a", "b", "team", 6, (4000, 1, 2)))
    assert not np.array_equal(z, fm.position_noise("b", "a", "team", 5, (4000, 1, 2)))
    assert model(3).position_noise("a", "b", "team", 5, (2, 1, 2)) is None
    # a noisy link still delivers everything, at once
    assert all(d.delivered and d.delay_s == 0.0 for d in decisions(fm, 50))
    with pytest.raises(ConfigError, match="fed.noise_std"):
        load_config(None, ["faults.fed.noise_std=1.0"])
    with pytest.raises(ConfigError, match="range_m"):
        load_config(None, ["faults.team.range_m=100"])  # never applied, so gone


def test_links_and_seeds_are_independent():
    fm = model(8, loss_p=0.5)
    ab = [d.dropped for d in decisions(fm, 400)]
    ba = [d.dropped for d in decisions(fm, 400, src="b", dst="a")]
    other = [d.dropped for d in decisions(model(9, loss_p=0.5), 400)]
    assert ab != ba and ab != other
    assert ab == [d.dropped for d in decisions(model(8, loss_p=0.5), 400)]


def test_per_link_overrides_and_presets():
    cfg = load_config(None, ["faults.team=good"]).faults
    cfg = dataclasses.replace(
        cfg,
        links=(
            LinkOverride(src="a", knobs={"latency_ms": 200}),
            LinkOverride(dst="z", link_class="team", preset="contested"),
        ),
    )
    fm = FaultModel(0, cfg)
    assert fm.faults_for("a", "b", "team").latency_ms == 200.0
    assert fm.faults_for("a", "b", "team").loss_p == PRESETS["good"].loss_p
    assert fm.faults_for("b", "a", "team") == PRESETS["good"]
    assert fm.faults_for("a", "z", "team") == PRESETS["contested"]  # later override wins
    assert fm.faults_for("a", "b", "sense").latency_ms == 200.0  # the first override has link_class "*"
    assert fm.faults_for("b", "a", "sense") == PRESETS["perfect"]
    with pytest.raises(ValueError):
        fm.faults_for("a", "b", "radio")


def test_bad_knobs_fail_with_the_path():
    with pytest.raises(ConfigError, match=r"faults\.team\.loss_p"):
        load_config(None, ["faults.team.loss_p=1.5"])
    with pytest.raises(ConfigError, match=r"faults\.team\.queue_bytes"):
        load_config(None, ["faults.team.queue_bytes=10"])
    with pytest.raises(ConfigError, match="blackout_duration_s"):
        LinkFaults(blackout_every_s=1.0, blackout_duration_s=2.0)
    with pytest.raises(ConfigError, match="latency_mz"):
        LinkOverride(knobs={"latency_mz": 3})


def test_counter_rows_have_the_comm_columns():
    fm = FaultModel(0, load_config(None, ["faults.team=contested"]).faults)
    for i in range(300):
        fm.link("a", "b", "team").send(i, 0.05 * i, 400)
        fm.link("b", "a", "team").send(i, 0.05 * i, 400)
    rows = fm.counter_rows()
    assert [(r["src"], r["dst"]) for r in rows] == [("a", "b"), ("b", "a")]
    for r in rows:
        assert tuple(r) == COMM_COLUMNS
        assert r["sent"] == 300 == r["delivered"] + r["dropped"] + r["corrupted"]
        assert r["dropped"] == sum(r[c] for c in COMM_COLUMNS if c.startswith("dropped_"))
        assert r["dropped_blackout"] > 0 and r["dropped_loss"] > 0 and r["mean_delay_ms"] > 150


def _decision_tuples(fm, queries):
    out = []
    for s, d, c, i, t, n in queries:
        x = fm.decide(s, d, c, i, t, n)
        out.append([x.dropped, repr(x.delay_s), x.duplicate, repr(x.duplicate_delay_s), x.corrupt])
    return out


def test_decisions_agree_across_processes_and_query_orders(python, env):
    rng = random.Random(5)
    links = [
        ("defender_0", "defender_1", "team"),
        ("defender_1", "defender_0", "team"),
        ("defender_2", "coordinator", "fed"),
        ("coordinator", "defender_2", "fed"),
    ]
    queries = [(*rng.choice(links), i, round(i * 0.05, 10), rng.randrange(50, 5000)) for i in range(3_000)]
    rng.shuffle(queries)
    code = (
        "import json, sys\n"
        "from fedmarl.config import load_config\n"
        "from fedmarl.faults import FaultModel\n"
        "cfg = load_config(None, ['faults.team=contested', 'faults.fed=degraded']).faults\n"
        "fm = FaultModel(int(sys.argv[1]), cfg)\n"
        "out = []\n"
        "for s, d, c, i, t, n in json.loads(sys.stdin.read()):\n"
        "    x = fm.decide(s, d, c, i, t, n)\n"
        "    out.append([x.dropped, repr(x.delay_s), x.duplicate, repr(x.duplicate_delay_s), x.corrupt])\n"
        "print(json.dumps(out))\n"
    )
    res = subprocess.run(
        [python, "-c", code, "42"], input=json.dumps(queries), capture_output=True, text=True, env=env, timeout=60
    )
    assert res.returncode == 0, res.stderr
    theirs = json.loads(res.stdout)
    fm = FaultModel(42, load_config(None, ["faults.team=contested", "faults.fed=degraded"]).faults)
    order = sorted(range(len(queries)), key=lambda k: queries[k][3])  # a different order here
    mine = dict(zip(order, _decision_tuples(fm, [queries[k] for k in order])))
    assert [mine[k] for k in range(len(queries))] == theirs
    assert any(t[0] is not None for t in theirs) and any(t[0] is None for t in theirs)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32), st.integers(0, 10**5), st.floats(0, 1e5, allow_nan=False))
def test_decide_is_pure(seed, index, t):
    fm1 = FaultModel(seed, load_config(None, ["faults.team=contested"]).faults)
    fm2 = FaultModel(seed, load_config(None, ["faults.team=contested"]).faults)
    fm2.decide("a", "b", "team", index + 1, t, 10)  # unrelated queries first
    assert fm1.decide("a", "b", "team", index, t, 10) == fm2.decide("a", "b", "team", index, t, 10)


@pytest.mark.parametrize("preset", ["perfect", "good", "degraded", "contested"])
def test_reaches_is_decide_says_neither_dropped_nor_corrupted(preset):
    """What the referee's team-link mask reads (agents.team_link): the pure decision alone, so
    any process can ask it of any link; a delay is no drop, and a queue drop is not seen."""
    part = Partition(groups=(("a",), ("b",)), start_s=3.0, end_s=4.0)
    team = dataclasses.replace(PRESETS[preset], corrupt_p=0.1)
    fm = FaultModel(9, FaultsConfig(team=team, partitions=(part,)))
    got = [fm.reaches("a", "b", "team", i, i * 0.05) for i in range(3000)]
    want = [d.dropped is None and not d.corrupt for d in decisions(fm, 3000)]
    assert got == want and 0 < sum(got) < len(got)
    assert not fm.never_drops("a", "b", "team") and FaultModel(9).never_drops("a", "b", "team")


def test_a_corrupted_message_is_a_loss_in_the_counters():
    fm = model(4, corrupt_p=0.3, loss_p=0.2, latency_ms=10.0)
    link = fm.link("a", "b", "team")
    ds = [link.send(i, 0.05 * i, 100) for i in range(2_000)]
    c = link.counters
    corrupt = sum(1 for d in ds if d.dropped is None and d.corrupt)
    lost = sum(1 for d in ds if d.dropped is not None)
    assert 400 < corrupt < 560 and 300 < lost < 500
    assert (c.sent, c.corrupted, sum(c.dropped.values())) == (2_000, corrupt, lost)
    assert c.delivered == 2_000 - corrupt - lost  # sent = delivered + dropped + corrupted
    row = c.row()
    assert row["delivered"] + row["dropped"] + row["corrupted"] == row["sent"]


def test_comm_rows_say_when_messages_were_lost_and_the_longest_outage():
    # a blackout of [1.0, 2.0) s on a 20 Hz link: messages 20..39 lost, 40 delivered
    fm = FaultModel(0, FaultsConfig(team=LinkFaults(blackout_windows=((1.0, 2.0),), loss_p=0.0)))
    link = fm.link("a", "b", "team")
    for i in range(100):
        link.send(i, 0.05 * i, 10)
    row = link.counters.row()
    assert (row["dropped_blackout"], row["first_loss_s"]) == (20, 1.0)
    assert row["last_loss_s"] == pytest.approx(1.95)
    assert row["longest_outage_from_s"] == 1.0 and row["longest_outage_msgs"] == 20
    assert row["longest_outage_s"] == pytest.approx(1.0)  # from the first lost to the next delivered
    # lost to the end: the outage runs to the last send; a clean link says nothing was lost
    fm = FaultModel(0, FaultsConfig(team=LinkFaults(blackout_windows=((4.0, 99.0),))))
    link = fm.link("a", "b", "team")
    for i in range(100):
        link.send(i, 0.05 * i, 10)
    row = link.counters.row()
    assert row["longest_outage_from_s"] == 4.0 and row["longest_outage_msgs"] == 20
    assert row["longest_outage_s"] == pytest.approx(0.95)
    clean = FaultModel(0, None).link("a", "b", "team")
    clean.send(0, 0.0, 10)
    r = clean.counters.row()
    assert (r["first_loss_s"], r["longest_outage_s"], r["longest_outage_msgs"]) == (None, 0.0, 0)
    assert list(r) == list(COMM_COLUMNS)

"""Federation modes (issue 18): sync rounds, FedAsync folding, FedBuff buffering, partial rounds
and retransmissions, decided in simulated time; run == debug; resume keeps the server state."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fedmarl.coordinator.build import build_coordinator
from fedmarl.coordinator.federation import FederationServer, RoundState
from fedmarl.coordinator.plan import plan_resume

from fedmarl import wire
from fedmarl.asynchronous import mix, staleness_factor
from fedmarl.config import FaultsConfig, FedConfig, load_config
from fedmarl.faults import FaultModel, LinkFaults
from tests.coordinator.conftest import FAULTY, ROOT, TINY, fedmarl, rows, sets

M = ["d0", "d1", "d2"]
DT = 0.1


def _server(fed: FedConfig, fed_faults: dict | None = None, quorum: float = 1.0, deadline_s: float = 1.0):
    faults = FaultModel(7, FaultsConfig(fed=LinkFaults(**fed_faults))) if fed_faults else None
    return FederationServer({"g": M}, 2, DT, "fedavg", {}, quorum, deadline_s, fed, faults)


def _round(rnd: int, values: dict[str, float], base: dict[str, int] | None = None, tick: int | None = None):
    rs = RoundState("g", rnd)
    for m, v in values.items():
        rs.updates[m] = wire.LocalUpdate(
            run="r",
            sender=m,
            group="g",
            round=rnd,
            tick=tick or 10 * rnd,
            samples=20,
            params={"w": np.full(4, v, np.float32)},
            base_round=(base or {}).get(m, -1),
        )
    return rs


def _arrivals(fault_model, rnd, send_time):
    return sorted((send_time + fault_model.decide(m, "coordinator", "fed", rnd, send_time).delay_s, m) for m in M)


def test_async_folds_each_arrival_in_the_order_it_arrives_mixed_by_its_staleness():
    fed = FedConfig(mode="async", async_alpha=0.5, staleness="polynomial", staleness_decay=0.5, max_update_norm=0)
    srv = _server(fed, {"latency_ms": 300, "jitter_ms": 250})
    vals = {"d0": 1.0, "d1": 2.0, "d2": 3.0}
    out = srv.close(_round(1, vals), M)
    order = [m for _, m in _arrivals(srv.faults, 1, 1.0)]
    assert len(set(order)) == 3 and order != M, "the jitter should reorder them for this test to mean anything"
    # by hand: the first arrival is the first model; each next one mixed in by α s(τ)
    want = {"w": np.full(4, vals[order[0]], np.float32)}
    for tau, m in enumerate(order[1:], start=1):
        want = mix(want, {"w": np.full(4, vals[m], np.float32)}, 0.5 * staleness_factor(tau, "polynomial", 0.5))
    np.testing.assert_array_equal(out.params["w"], want["w"])
    assert out.version == 3 and out.row["version"] == 3 and out.row["accepted"] == 3
    assert out.row["staleness"] == " ".join(f"{m}:{order.index(m)}" for m in M)  # every one based on no global
    assert out.time_s == pytest.approx(_arrivals(srv.faults, 1, 1.0)[-1][0])  # made at the last arrival
    # a member that adopted version 3 is fresh in the next round; one still on version 1 is 2 behind
    out2 = srv.close(_round(2, vals, base={"d0": 3, "d1": 3, "d2": 1}), M)
    tau = dict(x.split(":") for x in out2.row["staleness"].split())
    order2 = [m for _, m in _arrivals(srv.faults, 2, 2.0)]
    assert int(tau["d2"]) == 2 + order2.index("d2") and int(tau[order2[0]]) == (0 if order2[0] != "d2" else 2)


def test_async_rejects_what_is_older_than_max_staleness_and_counts_it():
    srv = _server(FedConfig(mode="async", max_staleness=1, max_update_norm=0))
    out = srv.close(_round(1, {"d0": 1.0, "d1": 2.0, "d2": 3.0}), M)  # no faults: arrivals in name order, τ 0 1 2
    assert out.row["stale"] == 1 and out.row["accepted"] == 2 and out.version == 2
    assert [s[:2] for s in out.screened] == [("d2", "stale")]


def test_buffered_makes_a_version_every_k_arrivals_whatever_their_round():
    srv = _server(FedConfig(mode="buffered", buffer_size=2, max_update_norm=0))
    versions, buffered = [], []
    for rnd in (1, 2, 3):
        out = srv.close(_round(rnd, {"d0": rnd, "d1": rnd + 1.0, "d2": rnd + 2.0}, base={m: rnd - 1 for m in M}), M)
        versions.append(out.row["version"])
        buffered.append(srv.buffers["g"].count)
    assert versions == [1, 3, 4] and buffered == [1, 0, 1]  # 3, 6, 9 arrivals: 1, 3, 4 versions made
    # the first version averages the first two models; the second applies the mean step from it
    # (the third arrival's step from version 0, the fourth's from version 1)


def test_a_sync_round_that_misses_its_quorum_closes_with_whoever_arrived_when_partial():
    lossy = {"loss_p": 0.5}
    closed = {}
    for partial in (False, True):
        srv = _server(FedConfig(partial=partial, max_update_norm=0), lossy)
        rs = [srv.close(_round(r, {"d0": 1.0, "d1": 2.0, "d2": 3.0}), M).row for r in range(1, 41)]
        closed[partial] = rs
    short = [k for k, r in enumerate(closed[False]) if 0 < r["accepted"] < 3 or (r["dropped"] and r["dropped"] < 3)]
    assert short, "loss 0.5 should leave some rounds short"
    for k in short:
        a, b = closed[False][k], closed[True][k]
        assert (a["quorum_met"], a["partial"]) == (0, 0)
        assert (b["quorum_met"], b["partial"]) == (1, 1) and b["participants"] == a["participants"]
    assert all(r["partial"] == 0 for r in closed[True] if r["dropped"] == 0)


def test_a_lost_update_is_retransmitted_and_the_tries_are_counted():
    counts = {}
    for retries in (0, 1):
        srv = _server(FedConfig(retries=retries, max_update_norm=0), {"loss_p": 0.5}, deadline_s=2.0)
        rs = [srv.close(_round(r, {"d0": 1.0, "d1": 2.0, "d2": 3.0}), M).row for r in range(1, 101)]
        counts[retries] = {k: sum(r[k] for r in rs) for k in ("dropped", "retried", "recovered", "quorum_met")}
    assert counts[0]["retried"] == counts[0]["recovered"] == 0
    c = counts[1]
    assert c["retried"] == c["recovered"] + c["dropped"]  # every lost first try was tried again, once
    assert 0.35 * 300 < c["retried"] < 0.65 * 300 and c["dropped"] < 0.6 * counts[0]["dropped"]
    assert c["quorum_met"] > counts[0]["quorum_met"]


def test_knobs_of_another_mode_fail_naming_them():
    from fedmarl.config import ConfigError

    for bad, name in (
        (["fed.mode=async", "fed.strategy=median"], "strategy"),
        (["fed.mode=buffered", "fed.partial=true"], "partial"),
        (["fed.retries=4"], "retries"),
        (["fed.async_alpha=0"], "async_alpha"),
        (["fed.mode=eventual"], "mode"),
    ):
        with pytest.raises(ConfigError, match=name):
            load_config(None, bad)


# ---------------------------------------------------------------------------- the runtime

ASYNC_FAULTS = [*FAULTY, "faults.fed.latency_ms=150", "faults.fed.jitter_ms=120", "fed.retries=1"]


@pytest.mark.parametrize("mode", ["async", "buffered"])
def test_run_and_debug_write_the_same_rows_in_every_mode(tmp_path, mode):
    extra = [*ASYNC_FAULTS, f"fed.mode={mode}"]
    fedmarl("run", "--quiet", "--out", str(tmp_path / "run"), *sets(TINY, extra))
    fedmarl("debug", "--quiet", "--out", str(tmp_path / "debug"), *sets(TINY, extra))
    for name in ("episodes.csv", "rounds.csv"):
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "debug" / name).read_bytes(), name
    rs = rows(tmp_path / "run" / "rounds.csv")
    assert {r["mode"] for r in rs} == {mode} and int(rs[-1]["version"]) >= 2
    assert any(int(r["dropped"]) or int(r["recovered"]) for r in rs), "fed loss 0.3 should cost some tries"


def test_members_adopt_a_version_when_the_downlink_delivers_it(tmp_path):
    """With a fast downlink every member starts its next round from the newest version; with one
    slower than the rounds are apart, from none, so their staleness keeps growing."""
    stale = {}
    for name, latency in (("fast", 0), ("slow", 60_000)):
        fedmarl(
            "debug",
            "--quiet",
            "--out",
            str(tmp_path / name),
            *sets(TINY, ["fed.mode=async", "fed.max_staleness=100", f"faults.fed.latency_ms={latency}"]),
        )
        rs = rows(tmp_path / name / "rounds.csv")
        stale[name] = [sorted(int(x.split(":")[1]) for x in r["staleness"].split()) for r in rs]
    assert all(s == [0, 1, 2] for s in stale["fast"]), stale["fast"]
    assert [s[0] for s in stale["slow"]] == [3 * k for k in range(len(stale["slow"]))], stale["slow"]


@pytest.mark.parametrize(
    "extra", [["fed.mode=buffered", "fed.buffer_size=2", "run.checkpoint_every=0"], ["fed.strategy=fedavgm"]]
)
def test_resume_keeps_the_server_state(tmp_path, extra):
    out = tmp_path / "r"
    fedmarl("debug", "--quiet", "--out", str(out), *sets(TINY, ["run.episodes=6", *extra]))
    plan = plan_resume(out, [], mode="debug")
    coord = build_coordinator(plan, __import__("fedmarl.bus", fromlist=["MemoryBus"]).MemoryBus())
    last = rows(out / "rounds.csv")[-1]
    srv = coord.fed
    if "fed.mode=buffered" in extra:
        folded = sum(int(r["accepted"]) for r in rows(out / "rounds.csv"))
        assert srv.versions["defender"] == int(last["version"]) == folded // 2
        assert srv.buffers.get("defender") is not None and srv.buffers["defender"].count == folded % 2
        assert srv.globals["defender"][0] == int(last["version"])
    else:
        vel = srv.server_state["defender"]
        saved = plan.rundir.read_resume()["server"]["defender"][0]
        assert vel and all(np.array_equal(vel[k], saved[f"velocity/{k}"]) for k in vel)
        assert not math.isnan(float(next(iter(vel.values())).sum()))


def test_a_config_from_before_the_modes_still_loads_and_the_old_values_are_refused_when_given():
    from fedmarl.config import ConfigError

    old = (ROOT / "docs" / "results" / "avoid" / "avoid_mad3qn_n2_s0" / "config.toml").read_text()
    assert 'staleness = "drop"' in old  # (every field resolved; nothing read it before fed.mode)
    assert load_config(ROOT / "docs" / "results" / "avoid" / "avoid_mad3qn_n2_s0" / "config.toml").fed.staleness == (
        "polynomial"
    )
    with pytest.raises(ConfigError, match="fed.staleness"):
        load_config(None, ["fed.staleness=drop"])

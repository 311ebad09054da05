"""Issue 15's attacks from outside, without TLS: forged senders and well-formed-but-wrong messages.

A swarm on the in-memory bus is attacked by one more bus handle on the same medium (an
outsider that can reach the run's network); then one real `fedmarl run` is attacked from a
plain Zenoh session with msgpack. Every attack must be refused and counted, nothing may crash,
and the rows must be the bytes of the unattacked run of the same seed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.plan import plan_from_config

from fedmarl import keys, wire
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from fedmarl.screen import Screen, control_problem, episode_row_problem
from tests.coordinator.conftest import ROOT, TINY, fedmarl, sets

RUN = "d"
FILES = ("episodes.csv", "rounds.csv")


def _pack(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def _arr(a: np.ndarray) -> list:
    return [a.dtype.name, list(a.shape), np.ascontiguousarray(a, a.dtype.newbyteorder("<")).tobytes()]


def forged(run: str, worlds: int, tick: int, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """The attacks of issue 15's table that a receiver can refuse without authentication."""
    W, big = worlds, np.full((64, 12), 1e6, dtype=np.float32)
    out = []
    # 1. a poisoned update on defender_0's key, but sent as another member, and as a stranger
    for sender in ("defender_1", "mallory"):
        out.append(
            (
                keys.fed_up(run, "defender", "defender_0"),
                wire.encode(
                    wire.LocalUpdate(
                        run=run, sender=sender, group="defender", round=1, samples=10**9, params={"actor.0.weight": big}
                    )
                ),
            )
        )
    out.append(
        (
            keys.fed_up(run, "defender", "mallory"),
            wire.encode(
                wire.LocalUpdate(
                    run=run, sender="mallory", group="defender", round=1, samples=10**9, params={"actor.0.weight": big}
                )
            ),
        )
    )
    # 2. stop / halt / pause "from the coordinator": on the old keys, on a UAV's keys, and by a UAV
    for kind in ("stop", "halt", "pause"):
        c = wire.encode(wire.Control(run=run, sender="coordinator", kind=kind, data={"reason": "attack"}))
        out += [(f"fedmarl/{run}/ctl/{kind}", c), (keys.ctl(run, "defender_0", kind), c)]
        out.append(
            (
                keys.ctl(run, "coordinator", kind),
                wire.encode(wire.Control(run=run, sender="defender_0", kind=kind, data={})),
            )
        )
        out.append(
            (
                keys.ctl(run, "defender_0", kind),
                wire.encode(wire.Control(run=run, sender="defender_0", kind=kind, data={})),
            )
        )
    # 3. state of intruder_0 ahead of the swarm, positions of 1e3 (and the same, as someone else)
    for t in (tick + 1, tick + 2, tick + 50):
        s = wire.StateMsg(
            run=run,
            sender="intruder_0",
            tick=t,
            epoch=0,
            state=np.full((W, 5), 1e3),
            obs=np.zeros((W, 18), np.float32),  # intruder_0 of encircle_v0 3v1 sees 18
            action=np.zeros((W, 2), np.float32),
        )
        out.append((keys.state(run, "intruder_0"), wire.encode(s)))
        s.sender = "defender_2"
        out.append((keys.state(run, "intruder_0"), wire.encode(s)))
    # 4. episode rows without mean_return, with episode 10^9, a world of another run, text as numbers
    good = {
        "world": 0,
        "episode": 0,
        "status": "done",
        "end_tick": 5,
        "length": 5,
        "terminated": True,
        "truncated": False,
        "mean_return": -1.0,
        "success": 1.0,
        "collision": 0.0,
        "intrusion": 0.0,
        "timeout": 0.0,
        "capture_time": 0.5,
        "return_defender_0": -1.0,
        "return_defender_1": -1.0,
        "return_defender_2": -1.0,
    }
    bad_rows = [
        {k: v for k, v in good.items() if k != "mean_return"},
        {**good, "episode": 10**9},
        {**good, "world": 99},
        {**good, "mean_return": "lots"},
        {**good, "success": "yes"},
        {**good, "episode": -1},
        {**good, "status": "won"},
    ]
    for r in bad_rows:
        out.append(
            (
                keys.episodes(run, "defender_0"),
                _pack({"v": 1, "type": "episodes", "run": run, "sender": "defender_0", "rows": [r]}),
            )
        )
    # 5. plausible-but-wrong protocol: acks with the wrong fields, a start naming strangers
    out.append(
        (
            keys.ctl(run, "defender_0", "ready"),
            wire.encode(
                wire.Control(run=run, sender="defender_0", kind="ready", data={"uav": "defender_0", "tick": "now"})
            ),
        )
    )
    out.append(
        (
            keys.ctl(run, "defender_0", "done"),
            wire.encode(
                wire.Control(run=run, sender="defender_0", kind="done", data={"status": "completed", "ticks_run": "x"})
            ),
        )
    )
    out.append(
        (
            keys.ctl(run, "coordinator", "start"),
            wire.encode(wire.Control(run=run, sender="defender_0", kind="start", data={"members": ["mallory"]})),
        )
    )
    # 6. random bytes and random msgpack maps on every key kind
    ks = [
        keys.state(run, "defender_1"),
        keys.fed_up(run, "defender", "defender_1"),
        keys.ctl(run, "defender_1", "ready"),
        keys.episodes(run, "defender_0"),
        keys.fed_global(run, "defender"),
        keys.ctl(run, "coordinator", "start"),
    ]
    for i in range(600):
        k = ks[i % len(ks)]
        if i % 3 == 0:
            data = rng.bytes(int(rng.integers(1, 300)))
        else:
            data = _pack(
                {
                    "v": 1,
                    "type": ["state", "update", "control", "episodes", "global"][i % 5],
                    "run": run,
                    "sender": ["defender_1", "coordinator", "x"][i % 3],
                    "tick": int(rng.integers(0, 10**9)),
                    "rows": [{"world": int(rng.integers(0, 4)), "episode": int(rng.integers(0, 10**9))}],
                    "kind": ["start", "ready", "done", "stop"][i % 4],
                    "data": {"members": [1, 2]},
                }
            )
        out.append((k, data))
    return out


# ---------------------------------------------------------------------------- unit screens


def test_the_sender_must_be_the_one_its_key_names():
    sc = Screen(RUN, "coordinator", ["defender_0", "defender_1", "intruder_0"], worlds=2)
    up = wire.LocalUpdate(run=RUN, sender="defender_1", group="defender", round=1, samples=3, params={})
    assert sc.admit(keys.fed_up(RUN, "defender", "defender_1"), wire.encode(up)) is not None
    assert sc.admit(keys.fed_up(RUN, "defender", "defender_0"), wire.encode(up)) is None
    assert sc.admit(keys.fed_up(RUN, "attacker", "defender_1"), wire.encode(up)) is None  # the group too
    assert sc.admit(keys.state(RUN, "defender_1"), wire.encode(up)) is None  # an update on a state key
    up.run = "other"
    assert sc.admit(keys.fed_up(RUN, "defender", "defender_1"), wire.encode(up)) is None
    assert sc.drops == {"sender": 1, "key": 1, "type": 1, "run": 1}
    g = wire.GlobalModel(run=RUN, sender="defender_0", group="defender", round=1, params={})
    agent = Screen(RUN, "defender_1", ["defender_0", "defender_1", "intruder_0"], worlds=2)
    assert agent.admit(keys.fed_global(RUN, "defender"), wire.encode(g)) is None  # only the coordinator's
    g.sender = "coordinator"
    assert agent.admit(keys.fed_global(RUN, "defender"), wire.encode(g)) is not None
    assert (
        agent.admit("fedmarl/d/ctl/stop", wire.encode(wire.Control(run=RUN, sender="coordinator", kind="stop"))) is None
    )
    assert agent.drops == {"sender": 1, "key": 1}
    assert agent.admit(keys.fed_up(RUN, "defender", "defender_1"), b"\x00") is None  # our own key: skipped
    assert agent.drops == {"sender": 1, "key": 1}


def test_control_kinds_belong_to_roles_and_carry_the_protocol_fields():
    names = ["defender_0", "intruder_0"]
    where = {"uav": "defender_0", "epoch": 0, "tick": 3, "e_done": 0, "next_round": 1, "next_episode": [1, 1]}
    ok = wire.Control(run=RUN, sender="defender_0", kind="ready", data=where)
    assert control_problem(ok, 2, names) is None
    for kind, data, sender in [
        ("stop", {}, "defender_0"),
        ("ready", {**where, "tick": -1}, "defender_0"),
        ("ready", {**where, "next_episode": [1]}, "defender_0"),
        ("ready", {**where, "uav": "intruder_0"}, "defender_0"),
        ("ready", {**where, "tick": 1 << 60}, "defender_0"),
        ("ready", where, "coordinator"),
        ("bogus", {}, "coordinator"),
        (
            "start",
            {"epoch": 0, "members": ["mallory"], "tick": 0, "e_done": 0, "next_round": 1, "next_episode": [0, 0]},
            "coordinator",
        ),
        ("done", {"status": "completed", "ticks_run": "x"}, "defender_0"),
    ]:
        assert control_problem(wire.Control(run=RUN, sender=sender, kind=kind, data=data), 2, names), (kind, data)


def test_episode_rows_follow_the_columns_and_each_worlds_counter():
    cols = ["world", "episode", "status", "end_tick", "length", "terminated", "truncated", "mean_return", "success"]
    row = {
        "world": 1,
        "episode": 4,
        "status": "done",
        "end_tick": 40,
        "length": 10,
        "terminated": True,
        "truncated": False,
        "mean_return": -2.5,
        "success": float("nan"),
    }
    nxt = np.array([0, 4])
    assert episode_row_problem(row, cols, nxt) is None
    assert episode_row_problem({**row, "episode": 3}, cols, nxt) is None  # a repeat: the CSV skips it
    for bad in [
        {**row, "episode": 5},
        {**row, "world": 2},
        {**row, "mean_return": float("inf")},
        {k: v for k, v in row.items() if k != "mean_return"},
        {**row, "length": 42},
        {**row, "terminated": 1},
        {**row, "success": "1"},
        {**row, "world": True},
    ]:
        assert episode_row_problem(bad, cols, nxt), bad


# ---------------------------------------------------------------------------- a swarm under attack


def _swarm(tmp_path, name):
    plan = plan_from_config(load_config(None, TINY), tmp_path / name, "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    return plan, hub, coord, agents


def _drive(coord, agents, each_pass=None):
    passes = 0
    while coord.phase != coord.DONE:
        if each_pass is not None:
            each_pass(passes)
        coord.step()
        for a in agents:
            while a.step():
                pass
        passes += 1
        assert passes < 200_000


def test_a_swarm_under_forged_and_malformed_messages_writes_the_rows_of_the_quiet_run(tmp_path):
    plan, _, coord, agents = _swarm(tmp_path, "quiet")
    _drive(coord, agents)
    quiet = {f: (plan.run_dir / f).read_bytes() for f in FILES}
    assert coord.screen.dropped == 0 and all(a.screen.dropped == 0 for a in agents)

    plan, hub, coord, agents = _swarm(tmp_path, "attacked")
    attacker = MemoryBus(hub)
    rng = np.random.default_rng(15)
    sent = []

    def attack(k):
        if k % 40 == 5 and coord.phase == coord.RUNNING:
            batch = forged(plan.run_id, 2, agents[0].prog.tick, rng)
            for key, data in batch:
                attacker.publish(key, data)
            sent.append(len(batch))

    _drive(coord, agents, attack)
    assert len(sent) >= 3, "the attack ran while the swarm did"
    assert coord.status == "completed" and all(a.status == "completed" for a in agents)
    assert {f: (plan.run_dir / f).read_bytes() for f in FILES} == quiet
    assert coord.screen.drops["sender"] and coord.screen.drops["row"] and coord.screen.drops["protocol"]
    assert coord.screen.drops["malformed"]
    # A stranger's own keys (fed/up/defender/mallory) are not among those the coordinator
    # subscribes to, so nothing of them is even delivered.
    assert not coord.screen.drops["stranger"]
    for a in agents:
        assert a.screen.drops["sender"] and a.screen.drops["malformed"], a.spec.uav
        assert a.spec.uav == "intruder_0" or a.screen.drops["bounds"], a.spec.uav  # (its own key it skips)
    events = [json.loads(x) for x in (plan.run_dir / "events.jsonl").read_text().splitlines()]
    refused = [e for e in events if e["event"] == "refused"]
    assert {e["reason"] for e in refused} >= {"sender", "row", "protocol", "malformed"}
    total = next(e for e in events if e["event"] == "refusals")
    assert total["coordinator"] == dict(coord.screen.drops)
    assert set(total["uavs"]) == {a.spec.uav for a in agents}


# ---------------------------------------------------------------------------- a real run under attack

OUTSIDER = r"""
import json, sys, time, msgpack, numpy as np, zenoh
sys.path.insert(0, sys.argv[3])
from tests.coordinator.test_forged_messages import forged
run_dir, run = sys.argv[1], sys.argv[2]
procs = json.load(open(run_dir + "/processes.json"))["processes"]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([p["endpoint"] for p in procs]))
rng = np.random.default_rng(1)
n = 0
with zenoh.open(conf) as s:
    time.sleep(0.5)
    deadline = time.monotonic() + float(sys.argv[4])
    while time.monotonic() < deadline:
        for key, data in forged(run, 2, 0, rng):
            s.put(key, data)
            n += 1
        time.sleep(0.2)
print(n, flush=True)
"""


def test_a_real_run_attacked_from_a_plain_zenoh_session_writes_the_rows_of_the_quiet_run(tmp_path):
    out = tmp_path / "run"
    # Episodes of up to 200 ticks, so the run outlives the outsider's start (~1.5 s: its imports and
    # its 0.5 s wait) and its 3 s of attack: with TINY's 40 ticks a fast machine finished the run
    # before the first forged message arrived, and nothing was refused.
    extra = ["run.episodes=16", "scenario.max_steps=200"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(out), *sets(TINY, extra)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    outsider = None
    try:
        deadline = time.monotonic() + 120
        while not (out / "processes.json").exists() or not (out / "episodes.csv").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the run never started"
            time.sleep(0.05)
        outsider = subprocess.run(
            [sys.executable, "-c", OUTSIDER, str(out), "run", str(ROOT), "3"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert outsider.returncode == 0, outsider.stderr
        output, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert int(outsider.stdout.split()[-1]) > 1000
    # The rows of the same run unattacked (run == debug is checked elsewhere).
    fedmarl("run", "--quiet", "--out", str(tmp_path / "quiet"), *sets(TINY, extra), timeout=400)
    for f in FILES:
        assert (out / f).read_bytes() == (tmp_path / "quiet" / f).read_bytes(), f
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    total = next(e for e in events if e["event"] == "refusals")
    assert total["coordinator"].get("row") and total["coordinator"].get("sender"), total
    assert any(d.get("sender") and d.get("bounds") for d in total["uavs"].values()), total


@pytest.mark.parametrize("scenario,W", [("encircle_v0", 1), ("encircle_v0", 16), ("dogfight_v0", 2)])
def test_state_messages_are_checked_against_shapes_bounds_the_tick_window_and_repeats(scenario, W):
    from fedmarl import sim

    core = sim.make_core(scenario)
    me, j = core.entities[core.process_entities[0]], core.process_entities[1]
    sc = Screen.for_agent(RUN, me, core, W)
    shapes = sc._shapes[j]

    def msg(tick=5, epoch=0, state=None, obs=None, act=None):
        m = wire.StateMsg(
            run=RUN,
            sender=core.entities[j],
            tick=tick,
            epoch=epoch,
            state=np.zeros(shapes[0]) if state is None else state,
            obs=np.zeros(shapes[1], np.float32) if obs is None else obs,
            action=np.zeros(shapes[2], np.float32) if act is None else act,
        )
        return wire.decode(wire.encode(m))

    good = msg()
    assert sc.state(good, j, 0, 5, True, None) and sc.state(msg(tick=6), j, 0, 5, True, None)
    assert not sc.state(msg(tick=4), j, 0, 5, True, None) and not sc.state(msg(epoch=1), j, 0, 5, True, None)
    assert sc.dropped == 0  # old ticks and other epochs are retransmissions: skipped, not counted
    nan = np.zeros(shapes[1], np.float32)
    nan[-1, -1] = np.nan
    far = np.zeros(shapes[0])
    far[-1, 0] = 1e3
    for bad in (
        msg(obs=nan),
        msg(state=far),
        msg(state=np.full(shapes[0], np.inf)),
        msg(act=np.full(shapes[2], -np.inf)),
    ):
        assert not sc.state(bad, j, 0, 5, True, None)
    assert sc.drops == {"bounds": 4}
    assert not sc.state(msg(tick=7), j, 0, 5, True, None) and sc.drops["tick"] == 1
    assert not sc.state(msg(tick=7), j, 0, 5, False, None) and sc.drops["tick"] == 1  # not running: skipped
    assert not sc.state(msg(state=np.ones(shapes[0])), j, 0, 5, True, {j: good}) and sc.drops["conflict"] == 1
    assert not sc.state(msg(), j, 0, 5, True, {j: good}) and sc.drops["conflict"] == 1  # a retransmission
    assert not sc.state(msg(act=np.zeros((W, shapes[2][1] + 1), np.float32)), j, 0, 5, True, None)
    assert sc.drops["shape"] == 1

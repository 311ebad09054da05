"""Floods (issue 15, item 6): an outside Zenoh session publishing at full speed on a live
`fedmarl run`'s state, fed/up and ctl keys (and on keys of no member) neither stalls the lockstep
beyond the bound below nor grows any process's memory without limit, and what was dropped is
counted, and nothing of it reaches the rows.

The bounds: each receive queue holds at most 4096 messages, 1024 of one key, 64 MiB of one key
and 512 MiB in all (``fedmarl.bus``); keys of no member are not subscribed to at all, so Zenoh
drops them. Asserted: every process's resident memory grows by less than ``RSS_GROWTH_MB``
while flooded, and the swarm keeps ticking (at least ``MIN_TICK_SHARE`` of the ticks per
second it made just before the flood).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

from tests.coordinator.conftest import ROOT, TINY, sets
from tests.coordinator.conftest import rows as rows_of

RSS_GROWTH_MB = 300
MIN_TICK_SHARE = 0.05  # measured: 14 % on an idle 2-core machine (the flooder takes a core), 63 % on a loaded one
FLOOD_S = 4.0

FLOODER = r"""
import json, sys, time, msgpack, numpy as np, zenoh
run_dir, run, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
procs = json.load(open(run_dir + "/processes.json"))["processes"]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([p["endpoint"] for p in procs]))
rng = np.random.default_rng(6)
p = f"fedmarl/{run}"
small = [rng.bytes(200) for _ in range(8)]
state = msgpack.packb({"v": 1, "type": "state", "run": run, "sender": "defender_1", "tick": 10**6, "epoch": 0,
                       "state": b"x" * 64, "obs": b"y" * 64, "action": b"z" * 8})
big = rng.bytes(2 << 20)
plan = [(f"{p}/state/defender_1", small), (f"{p}/state/defender_1", [state]), (f"{p}/state/mallory", small),
        (f"{p}/ctl/coordinator/start", small), (f"{p}/ctl/defender_1/ready", small),
        (f"{p}/episodes/defender_0", small), (f"{p}/fed/up/defender/defender_1", small),
        (f"{p}/fed/up/defender/mallory", small)]
n = nbytes = 0
with zenoh.open(conf) as s:
    time.sleep(0.5)
    pubs = [(s.declare_publisher(k), xs) for k, xs in plan]
    big_pub = s.declare_publisher(f"{p}/fed/up/defender/defender_2")
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        for pub, xs in pubs:
            for x in xs:
                pub.put(x)
                n += 1
                nbytes += len(x)
        if n % 400 < len(plan):  # a 2 MB update now and then
            big_pub.put(big)
            n += 1
            nbytes += len(big)
print(n, nbytes, round(time.monotonic() - t0, 3), flush=True)
"""


def _rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except FileNotFoundError:
        return None
    return None


def _max_end_tick(run_dir) -> int:
    p = run_dir / "episodes.csv"
    if not p.exists():
        return 0
    with open(p, newline="") as f:
        ticks = [int(r["end_tick"]) for r in csv.DictReader(f) if r.get("end_tick") not in (None, "")]
    return max(ticks, default=0)


def test_a_flood_from_outside_neither_stalls_the_swarm_nor_grows_its_memory_and_is_counted(tmp_path):
    out = tmp_path / "run"
    extra = ["run.episodes=80"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(out), *sets(TINY, extra)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    flooder = None
    try:
        deadline = time.monotonic() + 120
        while _max_end_tick(out) < 80:
            assert time.monotonic() < deadline and proc.poll() is None, "the run never got going"
            time.sleep(0.05)
        pids = [p["pid"] for p in json.loads((out / "processes.json").read_text())["processes"]]
        # The quiet tick rate just before the flood, over as long as the flood will last.
        t0, k0 = time.monotonic(), _max_end_tick(out)
        time.sleep(FLOOD_S)
        quiet_rate = (_max_end_tick(out) - k0) / (time.monotonic() - t0)
        rss0 = {p: _rss_mb(p) for p in pids}
        flooder = subprocess.Popen(
            [sys.executable, "-c", FLOODER, str(out), "run", str(FLOOD_S)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        t1, k1, peak = time.monotonic(), _max_end_tick(out), dict(rss0)
        while flooder.poll() is None:
            for p in pids:
                r = _rss_mb(p)
                if r is not None and peak[p] is not None:
                    peak[p] = max(peak[p], r)
            time.sleep(0.05)
            assert time.monotonic() - t1 < FLOOD_S + 60, "the flooder did not stop"
        flood_rate = (_max_end_tick(out) - k1) / (time.monotonic() - t1)
        sent = flooder.stdout.read().split()
        assert flooder.returncode == 0, flooder.stderr.read()
        output, _ = proc.communicate(timeout=300)
    finally:
        for p in (flooder, proc):
            if p is not None and p.poll() is None:
                p.kill()
    assert proc.returncode == 0, output
    n, nbytes = int(sent[0]), int(sent[1])
    growth = {p: peak[p] - rss0[p] for p in pids if rss0[p] is not None}
    print(
        f"flood: {n} messages, {nbytes / 2**20:.0f} MiB in {float(sent[2]):.1f} s; ticks/s quiet {quiet_rate:.1f},"
        f" flooded {flood_rate:.1f}; RSS growth MB {sorted(round(g) for g in growth.values())}"
    )
    assert n > 10_000
    assert max(growth.values()) < RSS_GROWTH_MB, growth
    assert flood_rate >= MIN_TICK_SHARE * quiet_rate, (flood_rate, quiet_rate)
    # What was dropped is counted: the refusals at the end, by reason, per process.
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    total = next(e for e in events if e["event"] == "refusals")
    assert total["coordinator"].get("malformed"), total
    assert all(d.get("malformed") for u, d in total["uavs"].items() if u != "defender_1"), total
    # Nothing of it reached the rows: every episode once, each world's episodes in order, the
    # budget done, and the run ended with every member. (A full-speed flood can still cost a
    # membership flap — a pause, the episodes in flight aborted — when a process's links miss a
    # lease while it is flooded; see docs/security.md, "Floods".)
    eps = rows_of(out / "episodes.csv")
    assert len({(r["world"], r["episode"]) for r in eps}) == len(eps)
    for w in {r["world"] for r in eps}:
        assert sorted(int(r["episode"]) for r in eps if r["world"] == w) == list(
            range(len([r for r in eps if r["world"] == w]))
        )
    assert len([r for r in eps if r["status"] == "done"]) >= 80
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and len(summary["members"]) == 4
    pauses = [e for e in events if e["event"] == "pause"]
    print(f"pauses under the flood: {len(pauses)}")

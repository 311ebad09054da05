"""Runtime benchmark (issue 5): per-tick synchronization cost, run vs debug, scaling in UAV processes.

    python benchmarks/bench_runtime.py [--quick] [--repeats N] [--parts abc]

(a) per-tick cost of 4 UAV processes (encircle 3v1, W = 1, learning off: `learner.algo=random`),
    pinned to CPUs round-robin (`run.pin_cpus=always`) and not (`never`), beside the raw Zenoh
    round trip of a state-sized message between two processes, same run,
    and two bare barriers of 4 processes that only exchange one message per tick: in plain
    zenoh-python, and through ZenohBus and the StateMsg codec (what each layer adds);
(b) world-steps/s of the default config (3 MATD3 defenders + APF intruder) as `run` and as
    `debug`, steady state (each UAV times its own ticks, start-up excluded);
(s) the cost of secure mode (issue 15): (a)'s runtime tick and (b)'s world-steps/s of `run`,
    with and without `transport.secure` (mutual TLS on every link and Zenoh access control),
    interleaved in one run;
(c) per-tick cost from 2 to 16 UAV processes (1..15 defenders + 1 intruder, W = 1, random), also
    as a multiple of (a)'s round trip: where the processes do not outnumber the cores, the bar
    of (a) can be read off the 2-process row.

Figures are medians; the machine is shared and noisy, so ratios matter more than absolutes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ECHO = r"""
import sys, time
from fedmarl.zenoh_bus import ZenohBus
bus = ZenohBus(listen=[sys.argv[1]], connect=[])
sub = bus.subscribe("bench/ping")
bus.declare_token("bench/alive/echo")
n = int(sys.argv[2])
for _ in range(n):
    item = sub.recv(30.0)
    if item is None:
        break
    bus.publish("bench/pong", item[1])
bus.close()
"""


BARRIER = r"""
import json, sys, time
import numpy as np
from fedmarl import wire
from fedmarl.zenoh_bus import ZenohBus
me, eps, ticks = int(sys.argv[1]), sys.argv[2].split(","), int(sys.argv[3])
busy_s = float(sys.argv[4]) * 1e-6  # synthetic own work per tick (a spin), to show what work costs here
n = len(eps)
bus = ZenohBus(listen=[eps[me]], connect=[e for i, e in enumerate(eps) if i > me])
sub = bus.subscribe("bench/state/*")
watch = bus.watch_tokens("bench/alive/*")
bus.declare_token(f"bench/alive/{me}")
seen = set()
while len(seen) < n:
    ev = watch.recv(30.0)
    if ev is None:
        raise SystemExit("peers did not show up")
    seen.add(ev[0])
time.sleep(1.0)  # subscriptions propagate before the first tick
state = np.zeros((1, 5))
got, last, times = {}, {}, []
for t in range(ticks):
    t0 = time.perf_counter()
    data = wire.encode(wire.StateMsg(run="b", sender=str(me), tick=t, state=state))
    last[t] = data
    bus.publish(f"bench/state/{me}", data, echo=False)
    while len(got.get(t, ())) < n - 1:
        item = sub.recv(0.2)
        if item is None:  # a message lost before the subscriptions met: send ours again
            for d in last.values():
                bus.publish(f"bench/state/{me}", d, echo=False)
            continue
        msg = wire.decode(item[1])
        if msg.sender != str(me):
            got.setdefault(msg.tick, set()).add(msg.sender)
    got.pop(t, None)
    last.pop(t - 2, None)
    if busy_s:
        end = time.perf_counter() + busy_s
        while time.perf_counter() < end:
            pass
    times.append(time.perf_counter() - t0)
print(json.dumps({"tick_us": 1e6 * float(np.median(times[ticks // 5:]))}))
time.sleep(1.0)  # the others finish their last tick
bus.close()
"""


RAW_BARRIER = r"""
import collections, json, statistics, struct, sys, threading, time
import zenoh
me, eps, ticks = int(sys.argv[1]), sys.argv[2].split(","), int(sys.argv[3])
n = len(eps)
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([eps[me]]))
c.insert_json5("connect/endpoints", json.dumps([e for i, e in enumerate(eps) if i > me]))
s = zenoh.open(c)
q, cond = collections.deque(), threading.Condition()
def on_sample(sample):
    with cond:
        q.append(sample.payload.to_bytes())
        cond.notify()
sub = s.declare_subscriber("bench/raw/*", on_sample)
pub = s.declare_publisher(f"bench/raw/{me}", express=True, congestion_control=zenoh.CongestionControl.BLOCK,
                          allowed_destination=zenoh.Locality.REMOTE)
time.sleep(3.0)  # every peer connected and subscribed (a lost first message is resent below)
got, times, last = {}, [], {}
for t in range(ticks):
    t0 = time.perf_counter()
    last[t] = struct.pack("<qi", t, me) + bytes(200)
    last.pop(t - 2, None)
    pub.put(last[t])
    while len(got.get(t, ())) < n - 1:
        with cond:
            if not q:
                cond.wait(0.2)
            d = q.popleft() if q else None
        if d is None:
            for m in list(last.values()):
                pub.put(m)
            continue
        tk, sender = struct.unpack_from("<qi", d)
        got.setdefault(tk, set()).add(sender)
    got.pop(t, None)
    times.append(time.perf_counter() - t0)
print(json.dumps({"tick_us": 1e6 * statistics.median(times[ticks // 5:])}))
time.sleep(1.5)  # the others finish their last tick
s.close()
"""


def raw_barrier_tick(n: int, ticks: int) -> float:
    """Median tick (µs) of the same barrier in plain zenoh-python: 200-byte payloads, a Python
    callback per message, no fedmarl code (what the bus, the codec and the runtime add on top)."""
    from fedmarl.zenoh_bus import free_tcp_ports

    eps = ",".join(f"tcp/127.0.0.1:{p}" for p in free_tcp_ports(n))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", RAW_BARRIER, str(i), eps, str(ticks)], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        for i in range(n)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    return statistics.median(json.loads(o.strip().splitlines()[-1])["tick_us"] for o in outs)


def barrier_tick(n: int, ticks: int, busy_us: float = 0.0) -> float:
    """Median tick (µs) of ``n`` processes doing only the lockstep barrier: publish one state
    message, wait for the n-1 others' of the same tick (no simulation, no learning), then spin
    for ``busy_us`` (a stand-in for a tick's own work)."""
    from fedmarl.zenoh_bus import free_tcp_ports

    eps = ",".join(f"tcp/127.0.0.1:{p}" for p in free_tcp_ports(n))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BARRIER, str(i), eps, str(ticks), str(busy_us)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(n)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    return statistics.median(json.loads(o.strip().splitlines()[-1])["tick_us"] for o in outs)


def zenoh_rtt(n: int = 2000, size: int = 200) -> float:
    """Median round trip (µs) of a ``size``-byte message between two OS processes over tcp/127.0.0.1."""
    from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports

    port = free_tcp_ports(1)[0]
    ep = f"tcp/127.0.0.1:{port}"
    echo = subprocess.Popen([sys.executable, "-c", ECHO, ep, str(n + 200)], cwd=ROOT)
    bus = ZenohBus(listen=[], connect=[ep])
    try:
        watch = bus.watch_tokens("bench/alive/*")
        deadline = time.monotonic() + 30
        while watch.recv(0.1) is None and time.monotonic() < deadline:
            pass
        sub = bus.subscribe("bench/pong")
        time.sleep(0.3)  # let the subscriptions propagate both ways
        payload = b"x" * size
        rtts = []
        for i in range(n + 200):
            t0 = time.perf_counter()
            bus.publish("bench/ping", payload)
            if sub.recv(5.0) is None:
                raise RuntimeError("echo did not answer")
            if i >= 200:  # warm-up
                rtts.append(time.perf_counter() - t0)
        return 1e6 * statistics.median(rtts)
    finally:
        bus.close()
        echo.wait(timeout=30)


def fedmarl(verb: str, out: Path, sets: list[str], config: str | None = None) -> dict:
    cmd = [sys.executable, "-m", "fedmarl", verb, "--quiet", "--out", str(out)]
    if config:
        cmd.insert(4, config)
    for s in sets:
        cmd += ["--set", s]
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--quick",
        action="store_true",
        help="smaller budgets (a first look, not the figures: (b) then ends before most learning starts)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--parts", default="abc", help="which of (a), (b), (s), (c) to run, e.g. --parts a (default abc)")
    args = ap.parse_args()
    if not args.parts or set(args.parts) - set("absc"):
        ap.error(f"--parts takes letters of 'absc', got {args.parts!r}")
    ticks = 600 if args.quick else 2000
    tmp = Path(tempfile.mkdtemp(prefix="bench-runtime-"))

    rtt = None
    if "a" in args.parts:
        rtt = part_a(args, ticks, tmp)
    if "b" in args.parts:
        part_b(args, tmp)
    if "s" in args.parts:
        part_s(args, ticks, tmp)
    if "c" in args.parts:
        part_c(ticks, tmp, rtt if rtt is not None else zenoh_rtt(1000 if args.quick else 3000))
    print(f"(run directories under {tmp})")


def part_a(args, ticks: int, tmp: Path) -> float:
    """(a); returns the round trip (µs) that (c) is read against."""
    print("(a) per-tick cost, 4 UAV processes, W=1, learning off, vs raw Zenoh round trip")
    rtts, ticks_ms, compute_ms, barrier, alone_ms, raw, unpinned, busy = [], [], [], [], [], [], [], []
    sets_a = [
        "learner.algo=random",
        "scenario.worlds=1",
        f"run.max_ticks={ticks}",
        "run.episodes=1000000",
        "fed.enabled=false",
        "run.pin_cpus=always",
    ]
    for r in range(args.repeats):
        rtts.append(zenoh_rtt(1000 if args.quick else 3000))
        raw.append(raw_barrier_tick(4, ticks * 2))
        barrier.append(barrier_tick(4, ticks * 2))
        busy.append(barrier_tick(4, ticks * 2, busy_us=100.0))
        s = fedmarl("run", tmp / f"a{r}", sets_a)
        ticks_ms.append(s["tick_ms"])
        compute_ms.append(s.get("compute_ms", float("nan")))
        unpinned.append(fedmarl("run", tmp / f"a{r}_unpinned", sets_a + ["run.pin_cpus=never"])["tick_ms"])
        # The same swarm in one process (debug): each UAV's own work without 4 processes and
        # their transport threads sharing the cores, i.e. what the code itself costs.
        alone_ms.append(fedmarl("debug", tmp / f"a{r}_debug", sets_a).get("compute_ms", float("nan")))
    rtt, tick = statistics.median(rtts), statistics.median(ticks_ms)
    bar, comp, alone = statistics.median(barrier), statistics.median(compute_ms), statistics.median(alone_ms)
    runs = lambda xs, k=1.0: ", ".join(f"{k * x:.0f}" for x in xs)  # noqa: E731
    print(f"    zenoh round trip (2 procs)   p50 {rtt:8.1f} us   (runs: {runs(rtts)})")
    rb = statistics.median(raw)
    print(
        f"    raw zenoh barrier (4 procs)  p50 {rb:8.1f} us   (runs: {runs(raw)})   = {rb / rtt:.2f}x round trip"
        "   (plain zenoh-python, no fedmarl code)"
    )
    print(
        f"    barrier only (4 procs)       p50 {bar:8.1f} us   (runs: {runs(barrier)})   = {bar / rtt:.2f}x round trip"
        "   (ZenohBus + StateMsg codec)"
    )
    bb = statistics.median(busy)
    print(
        f"    barrier + 100 us spin        p50 {bb:8.1f} us   (runs: {runs(busy)})   = {bb / rtt:.2f}x round trip"
        "   (what 100 us of own work per process costs on these cores)"
    )
    print(f"    runtime tick (4 procs)       p50 {1e3 * tick:8.1f} us   (runs: {runs(ticks_ms, 1e3)})   pinned to CPUs")
    unp = statistics.median(unpinned)
    print(
        f"      the same, unpinned         p50 {1e3 * unp:8.1f} us   (runs: {runs(unpinned, 1e3)})   = {unp / tick:.2f}x pinned"
        "   (run.pin_cpus=never)"
    )
    print(
        f"      of which own work/process  p50 {1e3 * comp:8.1f} us   (judge, view, observe, act, step, codec, publish)"
    )
    print(f"      own work in one process        {1e3 * alone:8.1f} us   (debug mode, same swarm: no core sharing)")
    print(
        f"      sync = tick - own work         {1e3 * (tick - comp):8.1f} us   = {1e3 * (tick - comp) / rtt:.2f}x round trip"
    )
    print(f"    ratio tick / round trip = {1e3 * tick / rtt:.2f}  (bar: <= 3)")
    return rtt


def part_b(args, tmp: Path) -> None:
    print("(b) default config: run (one process per UAV) vs debug (one process), steady state")
    budget = ["run.episodes=48"] if args.quick else []
    run_s, dbg_s = [], []
    for r in range(1 if args.quick else 2):
        run_s.append(fedmarl("run", tmp / f"b_run{r}", budget)["steady_world_steps_per_s"])
        dbg_s.append(fedmarl("debug", tmp / f"b_dbg{r}", budget)["steady_world_steps_per_s"])
    rs, ds = statistics.median(run_s), statistics.median(dbg_s)
    print(f"    run   {rs:9.1f} world-steps/s   (runs: {', '.join(f'{x:.0f}' for x in run_s)})")
    print(f"    debug {ds:9.1f} world-steps/s   (runs: {', '.join(f'{x:.0f}' for x in dbg_s)})")
    print(f"    ratio run / debug = {rs / ds:.2f}  (bar: >= 1.2)")


def part_s(args, ticks: int, tmp: Path) -> None:
    print("(s) secure mode (mutual TLS + access control) vs plain TCP, interleaved")
    sets_a = [
        "learner.algo=random",
        "scenario.worlds=1",
        f"run.max_ticks={ticks}",
        "run.episodes=1000000",
        "fed.enabled=false",
        "run.pin_cpus=always",
    ]
    budget = ["run.episodes=48" if args.quick else "run.episodes=96"]
    tick = {False: [], True: []}
    steps = {False: [], True: []}
    for r in range(args.repeats):
        for secure in (False, True):
            on = [f"transport.secure={str(secure).lower()}"]
            tick[secure].append(fedmarl("run", tmp / f"s_tick{r}_{secure}", sets_a + on)["tick_ms"])
            steps[secure].append(fedmarl("run", tmp / f"s_run{r}_{secure}", budget + on)["steady_world_steps_per_s"])
    runs = lambda xs, k=1.0: ", ".join(f"{k * x:.0f}" for x in xs)  # noqa: E731
    t0, t1 = statistics.median(tick[False]), statistics.median(tick[True])
    w0, w1 = statistics.median(steps[False]), statistics.median(steps[True])
    print(f"    runtime tick, tcp            p50 {1e3 * t0:8.1f} us   (runs: {runs(tick[False], 1e3)})")
    print(
        f"    runtime tick, secure         p50 {1e3 * t1:8.1f} us   (runs: {runs(tick[True], 1e3)})   = {t1 / t0:.2f}x"
    )
    print(f"    default run, tcp             {w0:9.1f} world-steps/s   (runs: {runs(steps[False])})")
    print(f"    default run, secure          {w1:9.1f} world-steps/s   (runs: {runs(steps[True])})   = {w1 / w0:.2f}x")


def part_c(ticks: int, tmp: Path, rtt: float) -> None:
    print("(c) per-tick cost vs number of UAV processes (W=1, learning off)")
    for n in (2, 4, 8, 12, 16):
        s = fedmarl(
            "run",
            tmp / f"c{n}",
            [
                "learner.algo=random",
                "scenario.worlds=1",
                f"scenario.n_defenders={n - 1}",
                f"run.max_ticks={ticks // 2}",
                "run.episodes=1000000",
                "fed.enabled=false",
            ],
        )
        print(
            f"    {n:2d} processes: {1e3 * s['tick_ms']:8.1f} us per tick   = {1e3 * s['tick_ms'] / rtt:5.2f}x round trip"
            f"   ({os.cpu_count()} CPUs here)"
        )


if __name__ == "__main__":
    main()

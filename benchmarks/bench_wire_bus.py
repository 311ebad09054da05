"""Benchmark of the wire codec and the Zenoh bus between two OS processes.

Prints:
  * codec: encode / decode time of a W = 16 state message, and throughput for a 10 MiB
    float32 update (bars: state encode + decode <= 20 us; >= 1 GB/s on large arrays);
  * Zenoh round trip of that state message between two processes on tcp/127.0.0.1 (p50/p99);
  * transfer of 1 MiB and 10 MiB parameter blobs to the other process (time until its 8-byte
    acknowledgement is back), with Zenoh shared memory off and on.

Usage: python benchmarks/bench_wire_bus.py [--quick]
The child process (``--echo ENDPOINT SHM``) echoes small messages and acknowledges blobs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from fedmarl import wire
from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports, tcp_endpoint

W, D, OBS, ACT = 16, 5, 24, 2
MB = 1024 * 1024


def state_msg() -> wire.StateMsg:
    rng = np.random.default_rng(0)
    return wire.StateMsg(
        run="bench",
        sender="defender_0",
        tick=12345,
        epoch=1,
        state=rng.standard_normal((W, D)),
        obs=rng.standard_normal((W, OBS)).astype(np.float32),
        action=rng.uniform(-1, 1, (W, ACT)).astype(np.float32),
    )


def best_per_call(fn, number: int, repeat: int = 7) -> float:
    """Best mean seconds per call over ``repeat`` batches (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def bench_codec(quick: bool) -> None:
    m = state_msg()
    data = wire.encode(m)
    n = 2000 if quick else 20000
    enc = best_per_call(lambda: wire.encode(m), n // 7 + 1)
    dec = best_per_call(lambda: wire.decode(data), n // 7 + 1)
    print(
        f"codec  state W={W} ({len(data)} B): encode {enc * 1e6:6.2f} us  decode {dec * 1e6:6.2f} us  "
        f"sum {(enc + dec) * 1e6:6.2f} us  (bar <= 20 us)"
    )
    p = {"actor.w": np.random.default_rng(1).standard_normal(10 * MB // 4).astype(np.float32)}
    u = wire.LocalUpdate(run="bench", sender="defender_0", group="defender", round=1, samples=100, params=p)
    blob = wire.encode(u)
    k = 5 if quick else 20
    enc = best_per_call(lambda: wire.encode(u), k, 3)
    dec = best_per_call(lambda: wire.decode(blob), k, 3)
    nbytes = p["actor.w"].nbytes
    print(
        f"codec  update 10 MiB float32: encode {nbytes / enc / 1e9:5.2f} GB/s ({enc * 1e3:.2f} ms)  "
        f"decode {nbytes / dec / 1e9:5.2f} GB/s ({dec * 1e3:.2f} ms)  (bar >= 1 GB/s)"
    )


def echo(endpoint: str, shm: bool) -> None:
    """Child: echo ``bench/in/ping`` on ``bench/out/pong``; acknowledge ``bench/in/blob`` with its size."""
    with ZenohBus(listen=[endpoint], shared_memory=shm) as bus:
        inbox = bus.subscribe("bench/in/*", maxlen=65536)
        print("READY", flush=True)
        while True:
            item = inbox.recv(timeout=1.0)
            if item is None:
                continue
            key, payload = item
            if key == "bench/in/ping":
                bus.publish("bench/out/pong", payload)
            elif key == "bench/in/blob":
                bus.publish("bench/out/ack", len(payload).to_bytes(8, "little"))
            else:
                return


def bench_zenoh(shm: bool, quick: bool) -> None:
    (port,) = free_tcp_ports(1)
    ep = tcp_endpoint(port)
    env = dict(os.environ)
    child = subprocess.Popen(
        [sys.executable, __file__, "--echo", ep, "1" if shm else "0"], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout.readline().strip() == "READY"
        with ZenohBus(connect=[ep], shared_memory=shm) as bus:
            pong = bus.subscribe("bench/out/pong", maxlen=65536)
            ack = bus.subscribe("bench/out/ack")
            bus.wait_for_peers(1, 10)
            data = wire.encode(state_msg())
            # Warm up until the child's subscriptions have reached us.
            while True:
                bus.publish("bench/in/ping", data)
                if pong.recv(timeout=0.1) is not None:
                    break
            time.sleep(0.2)
            pong.drain()
            n = 300 if quick else 3000
            rtts = []
            for _ in range(n):
                t0 = time.perf_counter()
                bus.publish("bench/in/ping", data)
                item = pong.recv(timeout=5)
                rtts.append(time.perf_counter() - t0)
                assert item is not None
            rtts.sort()
            label = "shm on " if shm else "shm off"
            print(
                f"zenoh  {label} state RTT ({len(data)} B): p50 {rtts[n // 2] * 1e6:7.1f} us  "
                f"p99 {rtts[int(n * 0.99)] * 1e6:7.1f} us  (n={n})"
            )
            for size, reps in ((MB, 10 if quick else 40), (10 * MB, 4 if quick else 15)):
                payload = np.random.default_rng(2).bytes(size)
                times = []
                for _ in range(reps + 1):
                    t0 = time.perf_counter()
                    bus.publish("bench/in/blob", payload)
                    item = ack.recv(timeout=30)
                    assert item is not None and int.from_bytes(item[1], "little") == size
                    times.append(time.perf_counter() - t0)
                times = times[1:]  # the first one pays for publisher set-up
                med = statistics.median(times)
                print(
                    f"zenoh  {label} blob {size // MB:2d} MiB: median {med * 1e3:7.2f} ms  "
                    f"({size / med / 1e9:5.2f} GB/s incl. ack)  min {min(times) * 1e3:7.2f} ms  (n={reps})"
                )
            bus.publish("bench/in/stop", b"")
    finally:
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer iterations")
    ap.add_argument("--echo", nargs=2, metavar=("ENDPOINT", "SHM"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        echo(args.echo[0], args.echo[1] == "1")
        return
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, {os.cpu_count()} CPUs")
    bench_codec(args.quick)
    for shm in (False, True):
        bench_zenoh(shm, args.quick)


if __name__ == "__main__":
    main()

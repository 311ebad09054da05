"""Reaction times (issue 16): how long the swarm of a real `fedmarl run` takes to react to a
killed UAV, a frozen UAV (and its return), and a killed coordinator.

    python benchmarks/bench_reaction.py [--trials 5]

Each trial launches one `fedmarl run` of the default config, small (W = 2, 60-step episodes,
learning on), and once episodes are being written:

1. SIGSTOP of ``defender_1``: time to the coordinator's ``loss`` event (the lease,
   ``transport.lease_ms``) and to the next ``epoch`` without it (the swarm goes on);
2. SIGCONT: time to the ``epoch`` that has it again (links back, coordinator seen, taken in);
3. SIGKILL of ``defender_2``: time to ``loss`` and to the next ``epoch`` without it;
4. SIGKILL of the coordinator (``fedmarl run`` itself): time until every UAV process has exited
   (``transport.coordinator_grace_ms`` of waiting, then a save).

Times are wall clock from the signal, taken from events.jsonl (its ``time`` stamps) and from
polling the processes every 10 ms; printed per trial and as medians.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETS = [
    "scenario.worlds=2",
    "scenario.max_steps=60",
    "run.episodes=100000",
    "learner.batch_size=32",
    "learner.learning_starts=64",
    "learner.buffer_size=4096",
    "fed.round_every=1",
    "fed.deadline_ms=100",
]


def _events(run_dir: Path) -> list[dict]:
    p = run_dir / "events.jsonl"
    if not p.exists():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written
            pass
    return out


def _wait(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.01)
    raise TimeoutError(f"waited {timeout:.0f} s for {what}")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _event_after(run_dir, t0, pred):
    return next((e for e in _events(run_dir) if e["time"] >= t0 and pred(e)), None)


def _lose(run_dir: Path, pids: dict[str, int], uav: str, sig: int) -> tuple[float, float]:
    """Send ``sig`` to ``uav``: seconds to the coordinator's ``loss`` of it and to the next
    epoch without it."""
    t = time.time()
    os.kill(pids[uav], sig)
    loss = _wait(
        lambda: _event_after(run_dir, t, lambda e: e["event"] == "loss" and e["uav"] == uav), 30, f"the loss of {uav}"
    )
    ep = _wait(
        lambda: _event_after(run_dir, t, lambda e: e["event"] == "epoch" and uav not in e["members"]),
        30,
        f"an epoch without {uav}",
    )
    return loss["time"] - t, ep["time"] - t


def trial(tmp: Path, k: int) -> dict[str, float]:
    run_dir = tmp / f"trial{k}"
    cmd = [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(run_dir)]
    for s in SETS:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pids: dict[str, int] = {}
    try:
        _wait(lambda: any(e["event"] == "checkpoint" for e in _events(run_dir)), 180, "the first round")
        procs = json.loads((run_dir / "processes.json").read_text())["processes"]
        pids = {p["uav"]: p["pid"] for p in procs if p["role"] == "agent"}
        r: dict[str, float] = {}

        r["sigstop_loss_s"], r["sigstop_epoch_s"] = _lose(run_dir, pids, "defender_1", signal.SIGSTOP)
        time.sleep(3.0)
        t = time.time()
        os.kill(pids["defender_1"], signal.SIGCONT)
        back = _wait(
            lambda: _event_after(run_dir, t, lambda e: e["event"] == "epoch" and "defender_1" in e["members"]),
            30,
            "an epoch with it again",
        )
        r["sigcont_rejoin_s"] = back["time"] - t
        time.sleep(1.0)

        r["sigkill_loss_s"], r["sigkill_epoch_s"] = _lose(run_dir, pids, "defender_2", signal.SIGKILL)
        time.sleep(1.0)

        rest = [p for u, p in pids.items() if u != "defender_2"]
        t = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        _wait(lambda: not any(_alive(p) for p in rest), 60, "every UAV process to exit")
        r["coordinator_kill_exit_s"] = time.monotonic() - t
        return r
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in pids.values():
            if _alive(p):
                os.kill(p, signal.SIGCONT)
                os.kill(p, signal.SIGKILL)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.trials):
            r = trial(Path(d), k)
            results.append(r)
            print(f"trial {k}: " + "  ".join(f"{n} {v:.2f}" for n, v in r.items()), flush=True)
    print(f"\nmedian of {len(results)} trials (wall seconds from the signal):")
    for name in results[0]:
        vals = [r[name] for r in results]
        print(f"  {name:24s} {statistics.median(vals):6.2f}   (min {min(vals):.2f}, max {max(vals):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What TensorBoard logging costs the default run: world-steps/s with ``log.tensorboard`` off and on.

    .venv/bin/python benchmarks/bench_logging.py [--episodes 160] [--repeats 3] [--out bench-out/logging]

Each measurement is one `fedmarl debug` of the default config (encircle_v0 2v1, 16 worlds,
federated MATD3) with its budget cut to ``--episodes`` world-episodes, in a fresh subprocess;
off and on alternate (ABBA order), so a slow spell of a shared machine hits both alike. The
figures are each run's ``summary.json``: ``world_steps_per_s`` (wall time of the whole run,
start-up included) and ``steady_world_steps_per_s`` (the UAVs' own ticks, first to last), the
median of each side and the ratio on / off. Learner summaries (``log.learner_every``, on by
default) are sent in both: what differs is the event files alone. Then, in this process, the
coordinator's CPU time per episode for its TensorBoard scalars beside its episodes.csv append.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(out: Path, tensorboard: bool, episodes: int) -> dict:
    if out.exists():
        shutil.rmtree(out)
    cmd = [
        sys.executable,
        "-m",
        "fedmarl",
        "debug",
        "--quiet",
        "--out",
        str(out),
        "--set",
        f"run.episodes={episodes}",
        "--set",
        f"log.tensorboard={'true' if tensorboard else 'false'}",
    ]
    t0 = time.monotonic()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
    s = json.loads((out / "summary.json").read_text())
    tb = sum(f.stat().st_size for f in (out / "tb").glob("*")) if tensorboard else 0
    return {
        "tensorboard": tensorboard,
        "wall_s": round(time.monotonic() - t0, 2),
        "world_steps_per_s": s["world_steps_per_s"],
        "steady_world_steps_per_s": s.get("steady_world_steps_per_s"),
        "episodes": s["episodes"],
        "event_bytes": tb,
    }


def per_call(root: Path, n: int = 2000) -> dict:
    """The coordinator's own cost of one episode's scalars: ``Loggers.log_scalars`` into a
    TensorBoard writer beside the episodes.csv append of the same row (the peer: what every run
    pays), both in CPU µs per episode, in this process."""
    from fedmarl.coordinator.loggers import Loggers, TensorBoardLogger
    from fedmarl.coordinator.runfiles import RunFiles

    d = root / "per-call"
    if d.exists():
        shutil.rmtree(d)
    row = {
        "world": 0,
        "episode": 0,
        "status": "done",
        "end_tick": 200,
        "length": 200,
        "terminated": True,
        "truncated": False,
        "mean_return": -12.5,
        **{k: 0.0 for k in ("success", "collision", "intrusion", "timeout")},
        "capture_time": float("nan"),
        "return_defender_0": -12.0,
        "return_defender_1": -13.0,
    }
    rf = RunFiles(d, episode_columns=list(row))
    lg = Loggers([TensorBoardLogger(d / "tb")])
    skip = {"world", "episode", "status", "end_tick", "mean_return"}
    t0 = time.process_time()
    for k in range(n):
        rf.append_csv("episodes.csv", [{**row, "episode": k}], key=("world", "episode"))
    csv_us = (time.process_time() - t0) / n * 1e6
    t0 = time.process_time()
    for k in range(n):
        scalars = {c: v for c, v in row.items() if c not in skip}
        scalars.update({"return": -12.5, "success": 0.0, "success_ma100": 0.1, "return_ma100": -12.0})
        lg.log_scalars(k + 1, scalars, "episode")
    lg.close()  # (the writer's thread writes; closing waits for it, so its work is in the figure)
    tb_us = (time.process_time() - t0) / n * 1e6
    return {"episodes": n, "csv_append_us": round(csv_us, 1), "tensorboard_us": round(tb_us, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=160, help="world-episodes per run (default 160)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per side (default 3)")
    ap.add_argument("--out", default=str(ROOT / "bench-out" / "logging"))
    a = ap.parse_args()
    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    order = []
    for k in range(a.repeats):  # ABBA: off, on, on, off, ...
        order += [False, True] if k % 2 == 0 else [True, False]
    runs = []
    for i, tb in enumerate(order):
        r = one(root / f"{i:02d}-{'on' if tb else 'off'}", tb, a.episodes)
        runs.append(r)
        print(
            f"{'on ' if tb else 'off'}  {r['world_steps_per_s']:9.1f} world-steps/s  steady "
            f"{r['steady_world_steps_per_s'] or float('nan'):9.1f}  wall {r['wall_s']:6.1f}s  "
            f"event files {r['event_bytes']} B",
            flush=True,
        )
    pc = per_call(root)
    print(
        f"\nper episode, CPU in this process: episodes.csv append {pc['csv_append_us']:.1f} µs, "
        f"TensorBoard scalars {pc['tensorboard_us']:.1f} µs ({pc['episodes']} episodes)"
    )
    print(f"\ndefault config, run.episodes={a.episodes}, {a.repeats} runs per side, interleaved")
    for key in ("world_steps_per_s", "steady_world_steps_per_s"):
        off = statistics.median(r[key] for r in runs if not r["tensorboard"] and r[key])
        on = statistics.median(r[key] for r in runs if r["tensorboard"] and r[key])
        print(f"{key:26s} median off {off:9.1f}  on {on:9.1f}  on/off {on / off:.3f}")
    out = {"episodes": a.episodes, "runs": runs, "per_call": pc}
    (root / "bench_logging.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

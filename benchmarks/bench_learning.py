"""Learning speed of a config: `run` beside `debug`, one benchmark run (issue 12 item 5 for
avoid_v0, issue 14 item 5 for encircle_v0).

    python benchmarks/bench_learning.py [--config avoid_mad3qn_n4] [--target 0.95]
                                        [--window 100] [--limit-s 1800] [--modes debug,run]
    python benchmarks/bench_learning.py --config encircle_matd3_2v1 --target 0.5,0.9 --episodes 8000 \
        --set run.snapshot_every=500

``--target`` takes one success level or several (comma-separated): each gets its own wall time,
episodes and world-steps to reach it, from the same training.

Each mode trains the same config from scratch (`debug`: one shared network, the papers' way;
`run`: one OS process per UAV over Zenoh, federation every `fed.round_every_ticks` standing in
for the shared network) and is stopped (Ctrl-C: an orderly, resumable stop) as soon as the
success rate over its last `--window` completed episodes reaches `--target`, or at `--limit-s`.
The script polls the growing `episodes.csv` every second, so "wall time to target" is measured
here, from the launch of the command (start-up included), to the poll that saw the target
(the highest one, when there are several).

With ``--greedy`` (the default), the target is read on greedy evaluations instead, since the
training curve explores (ε = 0.05) and rarely holds 95 %: each mode trains its full
``--episodes`` budget, keeping snapshots every ``run.snapshot_every`` episodes; then the
snapshots are evaluated in order (``fedmarl eval``, 100 episodes, the validation seed + 2000)
and the first that reaches a target gives that target's wall time (when it was written, from the
launch) and the episodes and world-steps trained to it. ``--no-greedy`` stops on the rolling
training success instead.

Printed per mode: world-steps/s (the run's own summary: ticks × worlds over its wall time),
episodes and world-steps at the target, wall time to the target. Both modes run one after the
other on the same machine in the same invocation, so compare their ratio, not the absolutes.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _done_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("status") == "done" and r.get("success") not in (None, "")]


def greedy_hits(out: Path, t0_wall: float, targets: list[float], episodes: int) -> dict[float, dict]:
    """For each of ``targets``, the first snapshot of the run in ``out`` whose greedy validation
    success reaches it (targets no snapshot reaches are left out)."""
    snaps = sorted((out / "checkpoints" / "snapshots").glob("e_*"))
    rows = _done_rows(out / "episodes.csv")
    import tomllib

    seed = tomllib.loads((out / "config.toml").read_text())["run"]["seed"] + 2000 if snaps else 0
    hits: dict[float, dict] = {}
    for d in snaps:
        if len(hits) == len(targets):
            break
        ev = out / "bench_eval" / d.name
        subprocess.run(
            [
                sys.executable,
                "-m",
                "fedmarl",
                "eval",
                str(d),
                "--episodes",
                str(episodes),
                "--seed",
                str(seed),
                "--out",
                str(ev),
            ],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        rate = json.loads((ev / "eval.json").read_text())["metrics"]["success_rate"]
        e_done = int(d.name[2:])
        print(f"  {d.name}: greedy success {rate:.0%}", flush=True)
        written = max(f.stat().st_mtime for f in d.rglob("*") if f.is_file())
        for target in targets:
            if target not in hits and rate >= target:
                hits[target] = {
                    "episodes": e_done,
                    "wall_s": round(written - t0_wall, 1),
                    "greedy_success": rate,
                    "world_steps": sum(int(r["length"]) for r in rows[:e_done]),
                }
    return hits


def train_until(
    mode: str,
    config: str,
    out: Path,
    targets: list[float],
    window: int,
    limit_s: float,
    sets: list[str],
    greedy: bool = False,
) -> dict:
    """Train ``config`` in ``mode`` until the rolling success reaches every one of ``targets``
    (or, ``greedy``, for the whole budget, then read the targets on the snapshots); the figures."""
    cmd = [sys.executable, "-m", "fedmarl", mode, config, "--quiet", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    out.parent.mkdir(parents=True, exist_ok=True)
    log = open(out.parent / f"{mode}.log", "w")
    t0 = time.monotonic()
    t0_wall = time.time()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    reached: dict[float, dict] = {}
    last_print = 0.0
    try:
        while proc.poll() is None:
            time.sleep(1.0)
            rows = _done_rows(out / "episodes.csv")
            now = time.monotonic() - t0
            if len(rows) >= window:
                rate = sum(float(r["success"]) for r in rows[-window:]) / window
                if now - last_print > 30:
                    print(
                        f"  {mode}: {len(rows)} episodes, success over the last {window}: {rate:.0%}, {now:.0f} s",
                        flush=True,
                    )
                    last_print = now
                for target in targets:
                    if rate >= target and target not in reached and not greedy:
                        reached[target] = {
                            "episodes": len(rows),
                            "wall_s": round(now, 1),
                            "world_steps": sum(int(r["length"]) for r in rows),
                        }
                if len(reached) == len(targets):
                    break
            if now > limit_s:
                break
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # an orderly stop: the run stays resumable
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
    if proc.returncode not in (0, 130):
        tail = (out.parent / f"{mode}.log").read_text()[-2000:]
        raise SystemExit(f"fedmarl {mode} {config} exited {proc.returncode}:\n{tail}")
    train_s = round(time.monotonic() - t0, 1)  # the training command's wall time, start-up included
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    rows = _done_rows(out / "episodes.csv")
    if greedy:
        reached = greedy_hits(out, t0_wall, targets, 100)
    # "wall_s" is the training's alone: the greedy evaluations of the snapshots come after it and
    # are not part of the learning speed (they were counted in it before).
    return {
        "mode": mode,
        "reached": reached.get(targets[0]),  # the first target's (what older readers of the JSON take)
        "reached_at": {f"{t:g}": reached.get(t) for t in targets},
        "episodes": len(rows),
        "world_steps_per_s": summary.get("world_steps_per_s"),
        "wall_s": train_s,
        "eval_s": round(time.monotonic() - t0 - train_s, 1),
        "status": summary.get("status"),
        "world_steps": summary.get("world_steps"),
        "stopped_at_limit": train_s > limit_s,
    }


def _hit_text(hit: dict | None) -> str:
    return "not reached" if hit is None else f"{hit['wall_s']} / {hit['episodes']} / {hit['world_steps']}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="avoid_mad3qn_n4")
    ap.add_argument("--target", default="0.95", help="success level(s) to time, comma-separated (e.g. 0.5,0.9)")
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--limit-s", type=float, default=1800.0)
    ap.add_argument("--modes", default="debug,run")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra --set for both modes")
    ap.add_argument("--out", help="keep the runs here (default: a temporary directory)")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument(
        "--greedy",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="read the target on greedy evaluations of the snapshots (default) instead of training success",
    )
    ap.add_argument("--episodes", type=int, default=2500, help="with --greedy: the training budget of each mode")
    args = ap.parse_args(argv)
    try:
        targets = [float(t) for t in args.target.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--target: expected success levels in (0, 1], comma-separated, got {args.target!r}")
    if not targets or any(not 0 < t <= 1 for t in targets):
        ap.error(f"--target: expected success levels in (0, 1], comma-separated, got {args.target!r}")
    targets = sorted(set(targets))
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in ("debug", "run")]
    if bad:
        ap.error(f"--modes: expected debug and/or run, got {bad}")
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_learning_"))
    levels = ", ".join(f"{t:.0%}" for t in targets)
    results = []
    for m in modes:
        print(
            f"{m}: training {args.config} until {levels} success over {args.window} episodes "
            f"(at most {args.limit_s:.0f} s)",
            flush=True,
        )
        sets = [*args.sets, f"run.episodes={args.episodes}"] if args.greedy else args.sets
        results.append(
            train_until(m, args.config, base / m, targets, args.window, args.limit_s, sets, greedy=args.greedy)
        )
    how = (
        "greedy success of a snapshot (100 validation episodes)"
        if args.greedy
        else f"success over the last {args.window} training episodes"
    )
    print(f"\n{args.config}, target {levels}: {how}")
    head = "".join(f" {f'to {t:.0%}: wall s / episodes / world-steps':>44}" for t in targets)
    print(f"{'mode':6} {'world-steps/s':>14} {'training wall s':>16}{head}")
    for r in results:
        cut = " (stopped at --limit-s)" if r["stopped_at_limit"] else ""
        cells = "".join(f" {_hit_text(r['reached_at'][f'{t:g}']):>44}" for t in targets)
        print(f"{r['mode']:6} {r['world_steps_per_s'] or float('nan'):14.1f} {r['wall_s']:>16}{cells}{cut}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "config": args.config,
                    "target": targets[0],
                    "targets": targets,
                    "window": args.window,
                    "results": results,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

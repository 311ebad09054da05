"""Pick a federated run's global model on validation episodes, then test it (issue 14, Table 5).

    python docs/results/encircle/select_global.py RUN [--last 1000] [--stride 4] [--episodes 100]

A federated run keeps every round's global model (``checkpoints/round_NNNNNN``). From one
round to the next the greedy test success of a Table 5 run moves by 5-15 points, so the last
round is a draw from that spread. As ``fedmarl select`` does for learner snapshots
(Stable-Baselines3's ``EvalCallback``), this flies every ``--stride``-th round finished in the
last ``--last`` training episodes (and the last round) greedily on ``--episodes`` *validation*
episodes (seed = the run's seed + 2000, never the test seed 1000), takes the best on success
(ties: the higher return, then the later round), and flies that one on the 200 test episodes
(seed 1000). The choice uses no test episode, so its test figure is an honest one, within the
paper's 25,000 episodes.

Writes ``RUN/select_global/``: ``selection.csv`` (one row per candidate), ``selection.json``
(the choice), ``best/`` (the chosen global model, which ``fedmarl eval`` takes),
``test/eval.json`` and every candidate's evaluation (``round_NNNNNN/``).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))
sys.path.insert(0, str(HERE))

from fedmarl.coordinator.experiments import evaluate  # noqa: E402
from test_curve import TEST_SEED, done_episode_ticks, global_model, round_ticks  # noqa: E402

from fedmarl import streams  # noqa: E402

TEST_EPISODES = 200


def candidates(run: Path, last: int, stride: int) -> list[int]:
    """The rounds finished within the last ``last`` done episodes, every ``stride``-th counted
    back from the run's last round (so the last round is always one)."""
    ticks, rounds = done_episode_ticks(run), round_ticks(run)
    if not rounds:
        raise SystemExit(f"{run}: no federation rounds in rounds.csv (a federated run is needed)")
    if last < 1 or stride < 1:
        raise SystemExit(f"--last and --stride must be >= 1, got {last} and {stride}")
    start = ticks[-last - 1] if len(ticks) > last else -1
    inside = [r for t, r in rounds if t > start]
    return sorted(inside[::-1][::stride])


def metrics(out: Path) -> dict:
    return json.loads((out / "eval.json").read_text())["metrics"]


def select(run: Path, last: int, stride: int, episodes: int) -> dict:
    seed = int(tomllib.loads((run / "config.toml").read_text())["run"]["seed"])
    val_seed = seed + streams.VALIDATION_SEED_OFFSET
    out = run / "select_global"
    out.mkdir(exist_ok=True)
    rows = []
    for rnd in candidates(run, last, stride):
        dest = out / f"round_{rnd:06d}"
        if not (dest / "eval.json").is_file():  # a rerun reuses what is there
            evaluate.evaluate(str(global_model(run, rnd)), episodes=episodes, seed=val_seed, out=dest)
        m = metrics(dest)
        rows.append({"round": rnd, "success": 100.0 * m["success_rate"], "return": m["mean_return"]})
        print(f"{run.name} round {rnd}: validation success {rows[-1]['success']:.1f}", flush=True)
    best = max(rows, key=lambda r: (r["success"], r["return"], r["round"]))
    chosen = global_model(run, best["round"])
    shutil.rmtree(out / "best", ignore_errors=True)
    (out / "best").mkdir()
    shutil.copy2(chosen, out / "best" / chosen.name)  # the file's name is its group's
    evaluate.evaluate(str(out / "best"), episodes=TEST_EPISODES, seed=TEST_SEED, out=out / "test")
    t = metrics(out / "test")
    choice = {
        "run": run.name,
        "candidates": len(rows),
        "last_episodes": last,
        "stride": stride,
        "validation_episodes": episodes,
        "validation_seed": val_seed,
        "round": best["round"],
        "validation_success": best["success"],
        "test_seed": TEST_SEED,
        "test_episodes": TEST_EPISODES,
        "test_success": 100.0 * t["success_rate"],
        "test_collision": 100.0 * t["collision_rate"],
        "test_intrusion": 100.0 * t["intrusion_rate"],
        "test_return": t["mean_return"],
    }
    with open(out / "selection.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=("round", "success", "return"), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    (out / "selection.json").write_text(json.dumps(choice, indent=2) + "\n")
    return choice


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--last", type=int, default=1000, help="training episodes back from the end (default 1000)")
    ap.add_argument("--stride", type=int, default=4, help="every K-th round of those (default 4)")
    ap.add_argument("--episodes", type=int, default=100, help="validation episodes per candidate (default 100)")
    args = ap.parse_args(argv)
    for run in args.runs:
        c = select(run, args.last, args.stride, args.episodes)
        print(
            f"{c['run']}: round {c['round']} of {c['candidates']} candidates, validation {c['validation_success']:.1f} %,"
            f" test {c['test_success']:.1f} % (collision {c['test_collision']:.1f}, intrusion {c['test_intrusion']:.1f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

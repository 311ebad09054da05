"""The federation's global models along a training run: a test curve, and one chosen on validation.

    python scripts/encircle/test_curve.py RUN [RUN ...] [--every 2500] [--episodes 200]
    python scripts/encircle/test_curve.py plot                      # test_curves.png, .md
    python scripts/encircle/test_curve.py select RUN [RUN ...] [--last 1000] [--stride 4] [--episodes 100]

A federated run keeps every round's global model (``checkpoints/round_NNNNNN/<group>.safetensors``,
``run.checkpoint_every = 1``). For every ``--every`` episodes of ``episodes.csv`` (done episodes
in the order they ended) this takes the last round finished by then and flies it greedily on
the test episodes (seed 1000, ``fedmarl eval`` of that file, every defender the same actor).
The training success of ``episodes.csv`` is measured with exploration noise on and over every
world at once; this is the policy itself, at each point, on the same 200 episodes each time.
Each run's points land in ``docs/results/encircle/test_curves/<run name>.csv`` (its
evaluations in ``RUN/test_curve/e<N>/``, not kept); ``plot`` draws and tables every CSV there.

``select``: from one round to the next the greedy test success of a Table 5 run moves by 5-15
points, so the last round is a draw from that spread. As ``fedmarl select`` does for learner
snapshots (Stable-Baselines3's ``EvalCallback``), this flies every ``--stride``-th round
finished in the last ``--last`` training episodes (and the last round) greedily on
``--episodes`` *validation* episodes (seed = the run's seed + 2000, never the test seed 1000),
takes the best on success (ties: the higher return, then the later round), and flies that one
on the 200 test episodes (seed 1000). The choice uses no test episode, so its test figure is an
honest one. It writes ``RUN/select_global/``: ``selection.csv`` (one row per candidate),
``selection.json`` (the choice), ``best/`` (the chosen global model, which ``fedmarl eval``
takes), ``test/eval.json`` and every candidate's evaluation (``round_NNNNNN/``).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import tomllib
from pathlib import Path

from fedmarl.coordinator.experiments import evaluate

from fedmarl import streams

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "encircle"
OUT = RESULTS / "test_curves"
TEST_SEED = 1000
TEST_EPISODES = 200
FIELDS = ("episode", "round", "success", "collision", "intrusion", "return")


def done_episode_ticks(run: Path) -> list[int]:
    """The end tick of every done episode, in the order they ended."""
    with open(run / "episodes.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["status"] == "done"]
    return sorted(int(r["end_tick"]) for r in rows)


def round_ticks(run: Path) -> list[tuple[int, int]]:
    """(tick, round) of every federation round the run finished, in order."""
    with open(run / "rounds.csv") as fh:
        return [(int(r["tick"]), int(r["round"])) for r in csv.DictReader(fh)]


def global_model(run: Path, rnd: int) -> Path:
    """The (one) global model file of round ``rnd``."""
    files = sorted((run / "checkpoints" / f"round_{rnd:06d}").glob("*.safetensors"))
    if len(files) != 1:
        raise SystemExit(f"{run}: round {rnd} keeps {len(files)} global models (expected one; checkpoint_every = 1?)")
    return files[0]


def curve(run: Path, every: int, episodes: int) -> list[dict]:
    """One point per ``every`` done episodes: the last round by then, evaluated."""
    ticks, rounds = done_episode_ticks(run), round_ticks(run)
    if not rounds:
        raise SystemExit(f"{run}: no federation rounds in rounds.csv (a federated run is needed)")
    points = []
    for n in range(every, len(ticks) + 1, every):
        before = [r for t, r in rounds if t <= ticks[n - 1]]
        if not before:
            continue
        out = run / "test_curve" / f"e{n}"
        if not (out / "eval.json").is_file():
            evaluate.evaluate(str(global_model(run, before[-1])), episodes=episodes, seed=TEST_SEED, out=out)
        m = json.loads((out / "eval.json").read_text())["metrics"]
        points.append(
            {
                "episode": n,
                "round": before[-1],
                "success": 100.0 * m["success_rate"],
                "collision": 100.0 * m["collision_rate"],
                "intrusion": 100.0 * m["intrusion_rate"],
                "return": m["mean_return"],
            }
        )
        print(
            f"{run.name} episode {n:>6} round {before[-1]:>5}: "
            + ", ".join(f"{k} {points[-1][k]:.1f}" for k in ("success", "collision", "intrusion")),
            flush=True,
        )
    return points


def write(name: str, points: list[dict]) -> Path:
    OUT.mkdir(exist_ok=True)
    path = OUT / f"{name}.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, lineterminator="\n")
        w.writeheader()
        for p in points:
            w.writerow({k: (f"{v:.2f}" if isinstance(v, float) else v) for k, v in p.items()})
    return path


def read_all() -> dict[str, list[dict]]:
    out = {}
    for path in sorted(OUT.glob("*.csv")):
        with open(path) as fh:
            out[path.stem] = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return out


def plot() -> None:
    """test_curves.png (success and collision % against episodes, one line per run) and
    test_curves.md (the same numbers)."""
    from fedmarl.coordinator.experiments.plots import _figure, _save, color

    curves = read_all()
    if not curves:
        raise SystemExit(f"no curves in {OUT} (python {Path(__file__).name} RUN first)")
    fig = _figure((1100, 460))
    axes = [fig.add_subplot(1, 2, i + 1) for i in range(2)]
    for i, (name, pts) in enumerate(curves.items()):
        x = [p["episode"] for p in pts]
        for ax, key in zip(axes, ("success", "collision")):
            ax.plot(x, [p[key] for p in pts], color=color(i), marker="o", ms=3, lw=1.2, label=name)
    for ax, key in zip(axes, ("success", "collision")):
        ax.set_xlabel("training episode")
        ax.set_ylabel(f"test {key} % (global model, 200 episodes)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=7)
    _save(fig, RESULTS / "test_curves.png")
    lines = []
    for name, pts in curves.items():
        lines.append(
            f"- `{name}`: "
            + ", ".join(f"{int(p['episode']):,} → {p['success']:.1f} ({p['collision']:.0f})" for p in pts)
        )
    md = "Test success % (collision %) of the global model at each training episode:\n\n" + "\n".join(lines) + "\n"
    (RESULTS / "test_curves.md").write_text(md)
    print(md)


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


def select_main(argv) -> int:
    ap = argparse.ArgumentParser(description="pick a run's global model on validation episodes, then test it")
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


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["select"]:
        return select_main(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories, or the single word 'plot'")
    ap.add_argument("--every", type=int, default=2500, help="episodes between two points (default 2500)")
    ap.add_argument("--episodes", type=int, default=200, help="test episodes per point (default 200)")
    a = ap.parse_args(argv)
    if a.runs == ["plot"]:
        plot()
        return 0
    if a.every < 1 or a.episodes < 1:
        ap.error("--every and --episodes must be positive")
    for run in map(Path, a.runs):
        if not (run / "episodes.csv").is_file() or not (run / "rounds.csv").is_file():
            ap.error(f"{run}: not a run directory (no episodes.csv / rounds.csv)")
        print(write(run.name, curve(run, a.every, a.episodes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

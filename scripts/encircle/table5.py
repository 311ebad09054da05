"""Table 5 of 000: MATD3 against MADDPG on 3v1 and 2v1, 25,000 episodes, three seeds each.

    bash scripts/encircle/table5.sh CONFIG SEED                          # one run (resumable)
    python scripts/encircle/test_curve.py runs/table5/CONFIG_sSEED --every 1000
    python scripts/encircle/test_curve.py select runs/table5/CONFIG_sSEED
    python scripts/encircle/table5.py collect runs/table5/CONFIG_sSEED   # its artifacts in docs/results/encircle/table5
    python scripts/encircle/table5.py                                    # table5.md, results.csv, the curves

Per run (a config at a seed), from its ``episodes.csv`` (done episodes in the order they ended):
success, return, its std, collision and intrusion over the last 1,000 training episodes;
**episodes to convergence**: the first episode after which the success rate over the 1,000
episodes before it stays within 5 points of its final value (that of the last 1,000) to the
end, "not converged" when that is within the last 2,000 episodes (no flat stretch to speak of);
from ``eval_test/eval.json``, success, collision, intrusion and return of the last learners on
200 greedy test episodes (seed 1000), and from ``eval_global/eval.json`` the same of the
federation's last global model (every defender flies the averaged actor), and of the round's
global model that ``test_curve.py select`` chose on validation episodes; world-steps, and the
wall time summed over the run's sessions (``events.jsonl``: each start to its done). Each figure
is the mean over the seeds collected with the 95 % Student-t half-width (n/a below two seeds).
The table goes to ``table5.md`` and into docs/results/encircle.md between ``<!-- table5 -->``
markers, with a row of zoo ids (docs/results/zoo.toml) under each policy's test figures.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import shutil
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np
from fedmarl.agents.policy import export_policy
from fedmarl.coordinator.experiments.stats import mean_ci

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results" / "encircle"
HERE = RESULTS / "table5"
PAGE = ROOT / "docs" / "results" / "encircle.md"

LAST = 1000
BAND = 5.0  # points: "stays within" for episodes to convergence
EPISODE_COLUMNS = (
    "world",
    "episode",
    "status",
    "end_tick",
    "length",
    "success",
    "collision",
    "intrusion",
    "timeout",
    "mean_return",
)
CONFIGS = ("encircle_matd3_3v1", "encircle_maddpg_3v1", "encircle_matd3_2v1", "encircle_maddpg_2v1")
PAPER = {  # 000 Table 5, which we take to be 3v1 (docs/results/encircle.md); it prints no 2v1 figures
    "encircle_matd3_3v1": {"success": 92.4, "return": 145.6, "std": 18.2, "converge": "~18,500"},
    "encircle_maddpg_3v1": {"success": 84.7, "return": 128.3, "std": 31.7, "converge": "~21,500"},
}


def collect(run_dir: Path) -> Path:
    """Copy a finished, evaluated run's small artifacts (config, summary, events, the episodes
    gzipped, the last learners' actors, the test evaluation) into ``HERE/<run name>``."""
    if not (run_dir / "eval_test" / "eval.json").is_file():
        raise SystemExit(f"{run_dir}: no eval_test/eval.json (has scripts/encircle/table5.sh finished it?)")
    dest = HERE / run_dir.name
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    for f in ("config.toml", "summary.json"):
        shutil.copy2(run_dir / f, dest / f)
    lifecycle = [  # the sessions (for the wall time), not the rounds
        line
        for line in (run_dir / "events.jsonl").read_text().splitlines()
        if json.loads(line).get("event") in ("start", "resume", "stop", "done")
    ]
    (dest / "events.jsonl").write_text("\n".join(lifecycle) + "\n")
    with open(run_dir / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(EPISODE_COLUMNS)
    for r in rows:  # the columns the table reads, returns to 3 decimals: a quarter of the bytes
        w.writerow([f"{float(r[k]):.3f}" if k == "mean_return" and r[k] else r[k] for k in EPISODE_COLUMNS])
    with open(dest / "episodes.csv.gz", "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as out:
        out.write(text.getvalue().encode())  # (mtime 0: the same bytes every time)
    copy_policies_and_eval(run_dir, dest)
    chosen = run_dir / "select_global"  # test_curve.py select's choice, where it has run
    if (chosen / "selection.json").is_file():
        (dest / "select_global").mkdir()
        for f in ("selection.json", "selection.csv"):
            shutil.copy2(chosen / f, dest / "select_global" / f)
        shutil.copytree(chosen / "best", dest / "select_global" / "best")
        (dest / "select_global" / "test").mkdir()
        for f in ("eval.json", "eval.md"):
            shutil.copy2(chosen / "test" / f, dest / "select_global" / "test" / f)
    return dest


def copy_policies_and_eval(run_dir: Path, dest: Path) -> None:
    """The last learners' actors, the last global model (``checkpoints/latest.json`` and the
    file it names, so ``fedmarl eval DEST --policy global`` flies it) and the test evaluations
    of both (``eval_test``, ``eval_global``) of ``run_dir``, into ``dest``."""
    agents = run_dir / "checkpoints" / "agents"
    for uav in sorted(p for p in agents.iterdir() if p.is_dir()):
        # the actor alone (agents.policy.export_policy): what `fedmarl eval` flies, ~1/30 of the size
        export_policy(uav, dest / "checkpoints" / "agents" / uav.name)
    latest = run_dir / "checkpoints" / "latest.json"
    if latest.is_file():
        shutil.copy2(latest, dest / "checkpoints" / "latest.json")
        for entry in json.loads(latest.read_text()).values():
            (dest / entry["file"]).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run_dir / entry["file"], dest / entry["file"])
    for ev in ("eval_test", "eval_global"):
        (dest / ev).mkdir(exist_ok=True)
        for f in ("eval.json", "eval.md"):
            if (run_dir / ev / f).is_file():
                shutil.copy2(run_dir / ev / f, dest / ev / f)


def episodes(d: Path) -> dict[str, np.ndarray]:
    """The done episodes of a collected run, in the order they ended."""
    with gzip.open(d / "episodes.csv.gz", "rt") as fh:
        rows = [r for r in csv.DictReader(io.StringIO(fh.read())) if r["status"] == "done"]
    rows.sort(key=lambda r: (int(r["end_tick"]), int(r["world"])))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("success", "mean_return", "collision", "intrusion")}


def moving_success(success: np.ndarray, window: int = LAST) -> np.ndarray:
    """Success % over the ``window`` episodes ending at each episode (from the window-th on)."""
    c = np.concatenate(([0.0], np.cumsum(success)))
    return 100.0 * (c[window:] - c[:-window]) / window


def converged_at(success: np.ndarray) -> int | None:
    """Episodes to convergence (see the module docstring), or None when not converged."""
    if len(success) < 2 * LAST:
        return None
    ma = moving_success(success)
    out = np.nonzero(np.abs(ma - ma[-1]) > BAND)[0]
    first = int(out[-1]) + 1 if len(out) else 0  # first window index that stays in the band
    at = first + LAST  # the episode that window ends at
    return None if at > len(success) - 2 * LAST else at


def wall_seconds(d: Path) -> float:
    """Seconds the run ran, summed over its sessions (each ``start`` event to its ``done``)."""
    total, start = 0.0, None
    for line in (d / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e.get("event") == "start":
            start = e["time"]
        elif e.get("event") == "done" and start is not None:
            total, start = total + e["time"] - start, None
    return total


def run_figures(d: Path) -> dict[str, float]:
    ep = episodes(d)
    last = {k: v[-LAST:] for k, v in ep.items()}
    ev = json.loads((d / "eval_test" / "eval.json").read_text())["metrics"]
    glob = d / "eval_global" / "eval.json"  # the last global model
    gl = json.loads(glob.read_text())["metrics"] if glob.is_file() else {}
    sm = json.loads((d / "summary.json").read_text())
    sel = d / "select_global" / "selection.json"  # the global model chosen on validation episodes
    chosen = json.loads(sel.read_text()) if sel.is_file() else {}
    conv = converged_at(ep["success"])
    return {
        "episodes": float(len(ep["success"])),
        "success": 100.0 * last["success"].mean(),
        "return": float(last["mean_return"].mean()),
        "std": float(last["mean_return"].std(ddof=1)),
        "converge": float("nan") if conv is None else float(conv),
        "collision": 100.0 * last["collision"].mean(),
        "intrusion": 100.0 * last["intrusion"].mean(),
        "eval_success": 100.0 * ev["success_rate"],
        "eval_collision": 100.0 * ev.get("collision_rate", float("nan")),
        "eval_intrusion": 100.0 * ev.get("intrusion_rate", float("nan")),
        "eval_return": float(ev["mean_return"]),
        "global_success": 100.0 * gl.get("success_rate", float("nan")),
        "global_collision": 100.0 * gl.get("collision_rate", float("nan")),
        "global_intrusion": 100.0 * gl.get("intrusion_rate", float("nan")),
        "chosen_success": chosen.get("test_success", float("nan")),
        "world_steps": float(sm["world_steps"]) / 1e6,
        "wall_h": wall_seconds(d) / 3600.0,
    }


def _fmt(values: list[float], digits: int = 1, why: str = "not measured") -> str:
    """Mean ± 95 % half-width of the seeds' figures; a seed without one (NaN: ``why``) is said,
    not silently left out of the mean; "–" when no seed has one."""
    kept = [v for v in values if v == v]
    if not kept:
        return why if why == "not converged" else "–"
    ci = mean_ci(kept)
    hw = "n/a" if ci.n < 2 else f"{ci.half_width:,.{digits}f}"
    left_out = "" if len(kept) == len(values) else f" ({len(values) - len(kept)} of {len(values)} {why})"
    return f"{ci.mean:,.{digits}f} ± {hw}{left_out}"


# The zoo rows (docs/results/zoo.toml) of each config's policies, under the rows their test
# figures are on: ``zoo:<id>/<seed>`` re-flies one seed's policy (``fedmarl eval``).
ZOO = {
    "test return": ("zoo: own actors", "-own"),
    "test collision % / intrusion %, global model": ("zoo: global model", ""),
    "test success %, global model chosen on validation (test_curve.py select)": ("zoo: chosen on validation", "-val"),
}


def zoo_id(config: str, suffix: str) -> str:
    """``encircle_matd3_3v1`` -> ``encircle-matd3-3v1`` (+ suffix)."""
    return config.replace("_", "-") + suffix


ROWS = [  # (label, figure key, digits, paper key)
    ("seeds", None, 0, None),
    ("episodes run", "episodes", 0, None),
    ("success %, last 1,000", "success", 1, "success"),
    ("mean return, last 1,000", "return", 1, "return"),
    ("std of the last 1,000 returns", "std", 1, "std"),
    ("episodes to convergence", "converge", 0, "converge"),
    ("collision % / intrusion %, last 1,000", ("collision", "intrusion"), 1, None),
    ("test success % (200 episodes)", "eval_success", 1, None),
    ("test collision % / intrusion %", ("eval_collision", "eval_intrusion"), 1, None),
    ("test return", "eval_return", 1, None),
    ("test success %, global model (200 episodes)", "global_success", 1, None),
    ("test collision % / intrusion %, global model", ("global_collision", "global_intrusion"), 1, None),
    ("test success %, global model chosen on validation (test_curve.py select)", "chosen_success", 1, None),
    ("world-steps (M)", "world_steps", 2, None),
    ("wall time (h, 2 runs side by side on 2 cores)", "wall_h", 1, None),
]


def levels_file(run_dirs) -> Path:
    """The no-learning levels of the rules the runs trained under: levels.csv where a collision
    ends the episode, levels_collision_goes_on.csv where it does not (`scenario.collision_ends`)."""
    ends = {tomllib.loads((d / "config.toml").read_text())["scenario"].get("collision_ends", True) for d in run_dirs}
    if len(ends) > 1:
        raise SystemExit(f"{HERE}: runs under both collision rules; keep one rule per table")
    return RESULTS / ("levels.csv" if ends.pop() else "levels_collision_goes_on.csv")


def levels(path: Path) -> dict[str, dict[str, float]]:
    """No-learning success % per team size (idle and random defenders) from a levels file."""
    out: dict[str, dict[str, float]] = defaultdict(dict)
    with open(path) as fh:
        for r in csv.DictReader(fh):
            out[r["team"]][r["policy"]] = 100.0 * float(r["success"])
    return out


def table() -> str:
    runs = defaultdict(list)
    for d in sorted(HERE.glob("*_s[0-9]*")):
        runs[d.name.rsplit("_s", 1)[0]].append(d)
    cfgs = [c for c in CONFIGS if c in runs]
    if not cfgs:
        raise SystemExit(f"no collected runs in {HERE} (python {Path(__file__).name} collect RUN)")
    figs = {c: [run_figures(d) for d in runs[c]] for c in cfgs}
    seeds = {c: " ".join(d.name.rsplit("_s", 1)[1] for d in runs[c]) for c in cfgs}
    head = (
        ["metric"]
        + [f"paper {c.split('_', 1)[1].replace('_', ' ')}" for c in PAPER]
        + [f"ours {c.split('_', 1)[1].replace('_', ' ')}" for c in cfgs]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    csv_rows = []
    for label, key, digits, pkey in ROWS:
        cells = [str(PAPER[c].get(pkey, "–")) if pkey else "–" for c in PAPER]
        for c in cfgs:
            if key is None:
                cells.append(seeds[c])
            elif isinstance(key, tuple):
                cells.append(" / ".join(_fmt([f[k] for f in figs[c]], digits) for k in key))
            else:
                why = "not converged" if key == "converge" else "not measured"
                cells.append(_fmt([f[key] for f in figs[c]], digits, why))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
        csv_rows.append([label, *cells])
        if label in ZOO:
            name, suffix = ZOO[label]
            lines.append(
                f"| {name} | " + " | ".join(["–"] * len(PAPER) + [f"`{zoo_id(c, suffix)}`" for c in cfgs]) + " |"
            )
    lv_path = levels_file([d for c in cfgs for d in runs[c]])
    lv = levels(lv_path)
    idle = " / ".join(
        f"{t}: idle {lv[t].get('idle', float('nan')):.1f} %, random {lv[t].get('random', float('nan')):.1f} %"
        for t in ("3v1", "2v1")
    )
    note = f"\nNo-learning test success (200 episodes, docs/results/encircle/{lv_path.name}): {idle}.\n"
    with open(HERE / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(csv_rows)
    md = "\n".join(lines) + "\n" + note
    (HERE / "table5.md").write_text(md)
    _into_results(md)
    _curves(runs, cfgs)
    return md


def _into_results(md: str) -> None:
    """Put the table into the encircle page between ``<!-- table5 -->`` and ``<!-- /table5 -->``."""
    text = PAGE.read_text() if PAGE.is_file() else ""
    start, end = "<!-- table5 -->", "<!-- /table5 -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        print(f"{PAGE} has no {start} … {end}: table5.md only", file=sys.stderr)
        return
    PAGE.write_text(text[: i + len(start)] + "\n" + md.strip() + "\n" + text[j:])


def test_curve(d: Path) -> np.ndarray | None:
    """``[n, 2]`` (episode, test success %) of run folder `d` from ``test_curve.py``'s CSV
    (``test_curves/<run>.csv``), or None."""
    path = RESULTS / "test_curves" / f"{d.name}.csv"
    if not path.exists():
        return None
    with open(path, newline="") as fh:
        rows = [(float(r["episode"]), float(r["success"])) for r in csv.DictReader(fh)]
    return np.array(rows) if rows else None


def _curves(runs, cfgs) -> None:
    """table5_curves.png: training success over 1,000-episode windows (exploration noise on)
    and, where ``test_curve.py`` has traced the run, the global model's greedy success on the
    200 test episodes every 1,000 episodes; each seed a thin line."""
    from fedmarl.coordinator.experiments.plots import _figure, _save, color

    traced = {d.name: test_curve(d) for c in cfgs for d in runs[c]}
    panels = 2 if any(t is not None for t in traced.values()) else 1
    fig = _figure((900 if panels == 1 else 1400, 500))
    axes = [fig.add_subplot(1, panels, k + 1) for k in range(panels)]
    for c in cfgs:
        i = 0 if "_matd3_" in c else 1
        for k, d in enumerate(runs[c]):
            label = c.split("_", 1)[1] if k == 0 else None
            ls = "--" if c.endswith("2v1") else "-"  # the team size by line style, the learner by colour
            ma = moving_success(episodes(d)["success"])
            x = np.arange(LAST, LAST + len(ma))
            step = max(1, len(ma) // 500)
            axes[0].plot(x[::step], ma[::step], color=color(i), ls=ls, lw=1.0, label=label)
            if panels == 2 and traced[d.name] is not None:
                t = traced[d.name]
                axes[1].plot(t[:, 0], t[:, 1], color=color(i), ls=ls, lw=1.0, marker=".", label=label)
    axes[0].set_ylabel("training success % (last 1,000 episodes, noise on)")
    if panels == 2:
        axes[1].set_ylabel("test success %, global model (200 greedy episodes)")
    for ax in axes:
        ax.set_xlabel("episode")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left")
    _save(fig, HERE / "table5_curves.png")


def main() -> int:
    if sys.argv[1:2] == ["collect"]:
        if len(sys.argv) < 3:
            raise SystemExit("collect: name the run directories to collect (runs/table5/CONFIG_sSEED ...)")
        for run in sys.argv[2:]:
            print(collect(Path(run)))
        return 0
    if len(sys.argv) > 1:
        raise SystemExit(f"usage: python {sys.argv[0]} [collect RUN ...]")
    print(table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

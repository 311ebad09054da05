"""Write docs/results/zoo.toml, the model zoo, from the committed evaluations of every published row.

    python scripts/zoo_manifest.py            # docs/results/zoo.toml

One entry per published policy and training seed (``fedmarl.coordinator.zoo`` reads it): its
path, the ``eval.json`` its figure is on the page from, that file's metrics as the figure, and
the evaluation arguments that file records (episodes, seed, greedy or sampled actions, the
``--set`` items given, without the worlds `fedmarl eval` picks by itself), so that
``fedmarl eval zoo:<row>/<seed>`` flies the same evaluation again. Nothing here is typed in:
every figure and argument is read from the evaluation files, and a row whose files are missing
stops the script.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
OUT = RESULTS / "zoo.toml"
SEEDS = (0, 1, 2)
# What `fedmarl eval` appends to the user's --set items (fedmarl.coordinator.experiments.evaluate).
AUTO = ("fed.enabled=false",)

ENCIRCLE = ("encircle_matd3_3v1", "encircle_maddpg_3v1", "encircle_matd3_2v1", "encircle_maddpg_2v1")
# suffix -> (path under the run folder, its eval file, --policy, what it is)
ENCIRCLE_POLICIES = {
    "": ("", "eval_global/eval.json", "global", "the federation's last global model"),
    "-own": ("", "eval_test/eval.json", "uav", "each defender's own last actor"),
    "-val": ("select_global/best", "select_global/test/eval.json", "uav", "the global model chosen on validation"),
}
ENCIRCLE_FIGURE = ("success_rate", "collision_rate", "intrusion_rate", "mean_return")

AVOID = {  # config -> table
    "avoid_mad3qn_n2": "Table 2",
    "avoid_mad3qn_n3": "Table 2",
    "avoid_mad3qn_n4": "Table 2",
    "avoid_mad3qn_n5": "Table 2",
    "avoid_mad3qn_n6": "Tables 2 and 3",
    "avoid_d3qn_n6": "Table 3",
    "avoid_madqn_n6": "Table 3",
    "avoid_idqn_n6": "Table 3",
    "avoid_random_n6": "Table 3",
}
AVOID_FIGURE = ("success_rate", "collisions_uav", "collisions_obstacle", "path_length", "flight_time")

DOGFIGHT_TABLES = {  # cell -> table (scripts/dogfight/tables.py: TABLE4, TABLE5, TABLE6)
    "vs_self": "Tables 4 and 5",
    "vs_hard": "Table 4",
    "vs_medium": "Tables 4 and 6",
    "vs_easy": "Table 4",
    "vs_random": "Table 4",
    "size_1v1": "Table 5",
    "size_2v2": "Table 5",
    "size_7v7": "Table 5",
    "size_10v10": "Table 5",
    "t6_delay": "Table 6",
    "t6_partial": "Table 6",
}
DOGFIGHT_FIGURE = ("success_rate",)  # blue's win rate


def given_sets(doc: dict, config: Path) -> list[str]:
    """The --set items an eval.json's evaluation was given: its overrides before those `fedmarl
    eval` adds, less the ``scenario.worlds`` it appends itself when none was given."""
    over = doc["overrides"]
    user = over[: over.index(AUTO[0])]
    worlds = tomllib.loads(config.read_text())["scenario"]["worlds"]
    auto = f"scenario.worlds={min(worlds, int(doc['episodes']))}"
    if user and user[-1] == auto and not any(x.startswith("scenario.worlds=") for x in user[:-1]):
        user = user[:-1]
    return user


def entry(row, seed, page, table, scenario, config, path: Path, eval_file: Path, figure_keys, policy) -> dict:
    if not path.exists() or not eval_file.is_file():
        raise SystemExit(f"{row}/{seed}: {path if not path.exists() else eval_file} is missing")
    doc = json.loads(eval_file.read_text())
    if Path(doc["source"]).name not in (path.name, path.name.removeprefix("avoid_")):
        raise SystemExit(f"{row}/{seed}: {eval_file} evaluated {doc['source']}, not {path}")
    run_dir = next(d for d in [path, *path.parents] if (d / "config.toml").is_file())
    m = doc["metrics"]
    figure = {}
    for k in figure_keys:  # a 0/1 outcome is `<key>_rate`, a count `<key>`
        name = k if k in m else f"{k}_rate"
        if m.get(name) is None:
            raise SystemExit(f"{row}/{seed}: {eval_file} has no {k}")
        figure[name] = m[name]
    return {
        "row": row,
        "seed": seed,
        "page": page,
        "table": table,
        "scenario": scenario,
        "config": config,
        "path": path.relative_to(RESULTS).as_posix(),
        "eval": eval_file.relative_to(RESULTS).as_posix(),
        "figure": figure,
        "args": {
            "episodes": int(doc["episodes"]),
            "seed": int(doc["seed"]),
            "policy": policy,
            "sample": doc.get("actions") == "sampled",
            "set": given_sets(doc, run_dir / "config.toml"),
        },
    }


def entries() -> list[dict]:
    out = []
    for config in ENCIRCLE:
        for suffix, (sub, ev, policy, _what) in ENCIRCLE_POLICIES.items():
            for s in SEEDS:
                run = RESULTS / "encircle" / "table5" / f"{config}_s{s}"
                row = config.replace("_", "-") + suffix
                out.append(
                    entry(
                        row,
                        s,
                        "encircle.md",
                        "Table 5",
                        "encircle_v0",
                        config,
                        run / sub if sub else run,
                        run / ev,
                        ENCIRCLE_FIGURE,
                        policy,
                    )  # fmt: skip
                )
    for config, table in AVOID.items():
        for run in sorted((RESULTS / "avoid").glob(f"{config}_s[0-9]")):
            s = int(run.name.rsplit("_s", 1)[1])
            learned = (run / "checkpoints" / "best").is_dir()
            path, ev = (run / "checkpoints" / "best", "eval_test_best") if learned else (run, "eval_test_final")
            out.append(
                entry(
                    config.replace("_", "-"),
                    s,
                    "avoid.md",
                    table,
                    "avoid_v0",
                    config,
                    path,
                    run / ev / "eval.json",
                    AVOID_FIGURE,
                    "uav",
                )  # fmt: skip
            )
    for cell, table in DOGFIGHT_TABLES.items():
        for sample in (False, True):
            for s in SEEDS:
                run = RESULTS / "dogfight" / "mix2" / f"cont_mix2_s{s}"
                ev = run / (f"eval_sampled_{cell}" if sample else f"eval_{cell}") / "eval.json"
                row = "dogfight-" + cell.replace("_", "-") + ("-sampled" if sample else "")
                out.append(
                    entry(
                        row, s, "dogfight.md", table, "dogfight_v0", "dogfight_5v5", run, ev, DOGFIGHT_FIGURE, "uav"
                    )  # fmt: skip
                )
    return out


HEADER = """\
# The model zoo: every published policy of docs/results/{encircle,avoid,dogfight}.md, one entry
# per table row and training seed. `fedmarl eval zoo:<row>/<seed>` flies one with the evaluation
# arguments of its figure (`args`: as if given on the command line; your own --episodes, --seed,
# --policy and --set override them), e.g.
#
#     fedmarl eval zoo:avoid-mad3qn-n6/0 --seed 7          # the selected 6-UAV policy, your seed
#
# Paths are relative to this folder; `eval` is the committed evaluation the `figure` (its
# metrics; for dogfight, success_rate is blue's win rate) was read from. Written by
# `python scripts/zoo_manifest.py` from those files; tests/coordinator/test_zoo.py checks that
# every entry loads, that its figure and arguments are its eval file's, and that every table row
# of the three pages has its entries.
"""


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return json.dumps(v, ensure_ascii=False)  # a TOML basic string is a JSON string


def render(items: list[dict]) -> str:
    lines = [HEADER]
    for e in items:
        lines.append("[[entry]]")
        for k, v in e.items():
            if isinstance(v, dict):
                lines.append(f"{k} = {{ " + ", ".join(f"{a} = {_value(b)}" for a, b in v.items()) + " }")
            else:
                lines.append(f"{k} = {_value(v)}")
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    items = entries()
    text = render(items)
    assert tomllib.loads(text)["entry"] == items  # what is written reads back as it was
    OUT.write_text(text)
    print(f"{OUT}: {len(items)} entries, {len({e['row'] for e in items})} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

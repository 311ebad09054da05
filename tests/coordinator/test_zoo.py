"""The model zoo (docs/results/zoo.toml, fedmarl.coordinator.zoo) against the results pages.

The pages' convention: a published table has a ``zoo`` column (its header) or ``zoo`` rows (a
first cell starting with "zoo", under the figures they reproduce, one cell per column of ours);
each such cell names zoo rows in backticks, and where the table lists its ``seeds`` the row's
entries are exactly those seeds. Every entry must load, carry its eval file's figure and
arguments, and be cited on its page. The avoid entries' configs predate ``fed.mode`` (their
``staleness = "drop"``), so they also keep old configs and checkpoints loading.
"""

import json
import re
from pathlib import Path

import pytest
from fedmarl.coordinator import zoo
from fedmarl.coordinator.experiments import evaluate

from fedmarl.cli import main

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
PAGES = ("encircle.md", "avoid.md", "dogfight.md")
ID = re.compile(r"`([a-z0-9][a-z0-9._-]*)`")


@pytest.fixture(scope="module")
def entries():
    return zoo.load(RESULTS / "zoo.toml")


def tables(text: str) -> list[list[list[str]]]:
    """Every markdown table of a page: rows of cells (the header first, the rule dropped)."""
    out, cur = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                cur.append(cells)
        elif cur:
            out.append(cur)
            cur = []
    return out


def cited(page: str) -> list[tuple[str, list[str] | None]]:
    """(zoo id, the seeds its table lists for it or None) of every published table row on a page."""
    out = []
    for t in tables((RESULTS / page).read_text()):
        head, body = t[0], t[1:]
        if "zoo" in head:  # column form: one row per table row
            z, s = head.index("zoo"), head.index("seeds") if "seeds" in head else None
            for r in body:
                ids = ID.findall(r[z])
                assert ids, f"{page}: row {r[0]!r} has no zoo id"
                out += [(i, r[s].split() if s is not None else None) for i in ids]
        zoo_rows = [r for r in body if r[0].startswith("zoo")]
        if zoo_rows:  # row form: a column per policy of ours
            seeds = next((r for r in body if r[0] == "seeds"), None)
            ours = [j for j, h in enumerate(head) if j > 0 and not h.startswith("paper")]
            for r in zoo_rows:
                for j in ours:
                    ids = ID.findall(r[j])
                    assert ids, f"{page}: {r[0]!r} has no zoo id under {head[j]!r}"
                    out += [(i, seeds[j].split() if seeds else None) for i in ids]
    return out


def test_the_manifest_reads_and_every_entry_is_on_disk(entries):
    assert len(entries) >= 100 and len({(e.row, e.seed) for e in entries}) == len(entries)
    for e in entries:
        assert e.path.exists(), e.ref
        assert e.eval_file.is_file(), e.ref
        assert e.page in PAGES, e.ref


def test_every_figure_and_argument_is_its_eval_files(entries):
    for e in entries:
        doc = json.loads(e.eval_file.read_text())
        for k, v in e.figure.items():
            assert doc["metrics"][k] == v, f"{e.ref}: {k}"
        assert (doc["episodes"], doc["seed"]) == (e.episodes, e.eval_seed), e.ref
        assert (doc.get("actions") == "sampled") == e.sample, e.ref
        given = doc["overrides"][: doc["overrides"].index("fed.enabled=false")]
        assert [s for s in given if not s.startswith("scenario.worlds=")] == [
            s for s in e.sets if not s.startswith("scenario.worlds=")
        ], e.ref
        # the evaluated source is the entry's policy
        assert Path(doc["source"]).name in (e.path.name, e.path.name.removeprefix("avoid_")), e.ref


def test_every_entry_loads_with_its_arguments(entries, tmp_path, monkeypatch):
    """Each entry's evaluation is prepared as `fedmarl eval zoo:...` would run it: its config
    with its --set items validated and its policies loaded by the project's loader (each
    checkpoint read once: entries share them)."""
    import torch
    from fedmarl.agents.policy import Policy

    torch.set_num_threads(1)
    seen, load = {}, Policy.load.__func__

    def once(cls, directory):
        key = str(directory)
        if key not in seen:
            seen[key] = load(cls, directory)
        return seen[key]

    monkeypatch.setattr(Policy, "load", classmethod(once))
    kinds = set()
    for i, e in enumerate(entries):
        a = e.eval_args(episodes=1)
        ep = evaluate.prepare(a["source"], a["sets"], 1, a["seed"], tmp_path / str(i), a["policy"], a["sample"])
        kinds.add(ep.source.kind)
        learned = ep.plan.config.learner.algo != "random"
        assert bool(ep.policies) == learned, e.ref
        if e.policy == "global":
            assert all(lp.origin.endswith(".safetensors") for lp in ep.policies.values()), e.ref
    assert kinds == {"run", "agents", "global"}


def test_every_published_table_row_has_its_entries_and_every_entry_its_row(entries):
    by_row: dict[str, list] = {}
    for e in entries:
        by_row.setdefault(e.row, []).append(e)
    cited_rows = set()
    for page in PAGES:
        got = cited(page)
        assert got, f"{page}: no table carries zoo ids"
        for row, seeds in got:
            assert row in by_row, f"{page}: {row} is not in zoo.toml"
            assert {e.page for e in by_row[row]} == {page}, row
            if seeds is not None:
                assert sorted(e.seed for e in by_row[row]) == sorted(map(int, seeds)), f"{page}: {row} seeds"
            cited_rows.add(row)
    assert cited_rows == set(by_row), f"entries no page cites: {sorted(set(by_row) - cited_rows)}"


def test_fedmarl_eval_flies_a_zoo_entry_with_its_arguments_and_the_users(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["eval", "zoo:avoid-mad3qn-n2/0", "--episodes", "2", "--out", str(out)]) == 0
    doc = json.loads((out / "eval.json").read_text())
    assert doc["episodes"] == 2 and doc["seed"] == 1000  # the entry's test seed
    assert doc["source"].endswith("avoid/avoid_mad3qn_n2_s0/checkpoints/best")
    assert "zoo:avoid-mad3qn-n2/0 is" in capsys.readouterr().err
    # the user's own seed and --set go after the entry's and win
    out2 = tmp_path / "f"
    args = ["eval", "zoo:dogfight-vs-hard/1", "--episodes", "2", "--seed", "7", "--out", str(out2)]
    assert main([*args, "--set", "scenario.worlds=2", "--set", "scenario.red_policy=easy"]) == 0
    doc = json.loads((out2 / "eval.json").read_text())
    assert doc["seed"] == 7 and doc["worlds"] == 2
    over = doc["overrides"]
    assert over.index("scenario.red_policy=hard") < over.index("scenario.red_policy=easy")


def test_a_zoo_entry_reproduces_its_published_figure(entries, tmp_path):
    e = next(x for x in entries if x.ref == "zoo:encircle-matd3-2v1/0")
    assert main(["eval", e.ref, "--out", str(tmp_path / "e")]) == 0
    m = json.loads((tmp_path / "e" / "eval.json").read_text())["metrics"]
    assert {k: m[k] for k in e.figure} == e.figure


def test_a_zoo_entry_writes_outside_the_docs_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["eval", "zoo:avoid-mad3qn-n2/1", "--episodes", "1", "--set", "scenario.worlds=1"]) == 0
    (got,) = (tmp_path / "runs" / "zoo" / "avoid-mad3qn-n2_s1").iterdir()
    assert (got / "eval.json").is_file()


@pytest.mark.parametrize(
    "ref, says",
    [
        ("zoo:avoid-mad3qn-n9/0", "no zoo row 'avoid-mad3qn-n9'; rows: avoid-"),
        ("zoo:avoid-mad3qn-n2", "give the training seed after the row: zoo:avoid-mad3qn-n2/0"),
        ("zoo:avoid-mad3qn-n2/7", "row 'avoid-mad3qn-n2' has no seed 7; it has zoo:avoid-mad3qn-n2/0"),
    ],
)
def test_a_bad_zoo_name_exits_2_naming_it(ref, says, capsys):
    assert main(["eval", ref, "--episodes", "1"]) == 2
    assert says in capsys.readouterr().err


def test_a_bad_manifest_field_is_named_with_its_entry(tmp_path, capsys):
    text = (RESULTS / "zoo.toml").read_text()
    first = text.index("[[entry]]")
    bad = tmp_path / "zoo.toml"
    bad.write_text(text[:first] + text[first:].replace("episodes = 200", "episodes = 0", 1))
    assert main(["eval", "zoo:encircle-matd3-3v1/0", "--zoo", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "entry 1 (encircle-matd3-3v1/0)" in err and "args.episodes: expected an integer ≥ 1, got 0" in err
    bad.write_text(text[:first] + text[first:].replace('path = "', 'path = "../../', 1))
    assert main(["eval", "zoo:encircle-matd3-3v1/0", "--zoo", str(bad)]) == 2
    assert "leaves the manifest's folder" in capsys.readouterr().err
    bad.write_text(text + '\n[[entry]]\nrow = "x"\n')
    with pytest.raises(zoo.ConfigError, match="missing fields"):
        zoo.load(bad)


def test_the_manifest_is_found_from_the_environment_and_the_source_tree(tmp_path, monkeypatch):
    monkeypatch.delenv(zoo.ENV, raising=False)
    assert zoo.manifest_path() == ROOT / "docs" / "results" / "zoo.toml"
    monkeypatch.setenv(zoo.ENV, str(tmp_path / "none.toml"))
    with pytest.raises(FileNotFoundError, match="FEDMARL_ZOO="):
        zoo.manifest_path()


def test_a_sweep_refuses_a_zoo_name_and_says_what_to_give(capsys):
    assert main(["sweep", "--eval", "zoo:dogfight-vs-medium-sampled/0", "--grid", "faults.team.latency_ms=0,100"]) == 2
    err = capsys.readouterr().err
    assert "--episodes 100 --seeds 1000 --sample --set scenario.red_policy=medium" in err

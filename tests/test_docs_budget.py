"""docs/ stays small enough to clone: at most 40 MB (10^6 bytes) of files, none over 3 MB.

Only the policies behind published rows are kept there (docs/results/zoo.toml lists them); an
ablation keeps its config, summary, evaluations and tables, not its weights. The figures are
the tracked files' sizes, what a fresh clone writes (git history still holds older blobs). The
links of README.md and of every page under docs/ must lead to files that exist.
"""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUDGET = 40_000_000
FILE_CAP = 3_000_000
LINK = re.compile(r"\]\(([^)\s]+)\)")


def tracked(under: str) -> list[Path]:
    """The files git tracks under ``under`` (every file there when this is no git checkout)."""
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z", under], capture_output=True, check=True, text=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return [p for p in (ROOT / under).rglob("*") if p.is_file()]
    return [ROOT / f for f in out.split("\0") if f and (ROOT / f).is_file()]


def test_docs_stay_under_their_size_budget():
    files = tracked("docs")
    assert files, "no docs/ files found"
    sizes = {p: p.stat().st_size for p in files}
    total = sum(sizes.values())
    big = sorted((s, str(p.relative_to(ROOT))) for p, s in sizes.items() if s > FILE_CAP)
    assert not big, f"files over {FILE_CAP / 1e6:.0f} MB in docs/: {big}"
    assert total <= BUDGET, (
        f"docs/ holds {total / 1e6:.1f} MB in {len(files)} files, over its {BUDGET / 1e6:.0f} MB budget; "
        "keep weights of policies behind published rows only (docs/results/zoo.toml)"
    )


def test_every_link_of_the_docs_leads_to_a_file():
    pages = [ROOT / "README.md"] + [p for p in tracked("docs") if p.suffix == ".md"]
    broken = []
    for page in pages:
        text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)  # not in code blocks
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            if not (page.parent / target.split("#", 1)[0]).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken

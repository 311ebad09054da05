"""Progress: a tqdm bar on a terminal (ETA, episodes/s, the success moving average), plain
lines elsewhere, nothing with --quiet."""

from __future__ import annotations

import io
import re

from fedmarl.coordinator.progress import Bar, Progress

from tests.coordinator.conftest import TINY, sets


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _p(n: int, budget: int = 12, **kw) -> dict:
    d = {
        "episodes": n,
        "episodes_this_session": n,
        "budget": budget,
        "success_rate": n / 24,
        "mean_return": -1.0,
        "rounds": n // 2,
        "wall_s": n * 0.5,
        "members": 3,
    }
    d.update(kw)
    return d


def test_a_terminal_gets_a_bar_with_eta_rate_and_success():
    t = Terminal()
    p = Progress(stream=t, every_s=0)
    for n in range(1, 13):
        p(_p(n))
    p.close(_p(12))
    last = t.getvalue().split("\r")[-1]
    assert "12/12" in last and "100%" in last
    assert re.search(r"\d+(\.\d+)?ep/s", last)  # episodes per second
    assert "success 50.0% (last 100)" in last and "rounds 6" in last
    mid = t.getvalue().split("\r")[3]
    assert re.search(r"<\d\d:\d\d", mid)  # the ETA while it runs
    assert t.getvalue().endswith("\n")  # the terminal's line is left as it is


def test_plain_lines_say_the_rate_and_the_eta_and_parse_as_before():
    buf = io.StringIO()
    p = Progress(stream=buf, every_episodes=5)
    for n in range(1, 13):
        p(_p(n))
    p.close(_p(12))
    lines = buf.getvalue().splitlines()
    assert [ln.split("]")[1].split(" episodes")[0].strip() for ln in lines] == ["5/12", "10/12", "12/12"]
    assert "2.00 episodes/s" in lines[0] and lines[0].endswith("ETA 0:04")
    assert "ETA" not in lines[-1]  # done
    assert "\r" not in buf.getvalue()


def test_a_resumed_run_counts_its_rate_from_this_session():
    buf = io.StringIO()
    Progress(stream=buf)(_p(60, budget=100, episodes_this_session=10, wall_s=5.0), force=True)
    assert "60/100 episodes" in buf.getvalue() and "2.00 episodes/s" in buf.getvalue()
    t = Terminal()
    p = Progress(stream=t, every_s=0)
    p(_p(60, budget=100, episodes_this_session=10, wall_s=5.0))
    p.close()
    assert "60/100" in t.getvalue()


def test_eval_counts_its_own_episodes():
    buf = io.StringIO()
    p = Progress(stream=buf, total=5)
    p.close(_p(8, budget=16))  # other worlds flew on past the evaluated ones
    assert "5/5 episodes" in buf.getvalue()


def test_quiet_writes_nothing():
    for stream in (io.StringIO(), Terminal()):
        p = Progress(stream=stream, enabled=False, every_episodes=1)
        for n in range(1, 5):
            p(_p(n))
        p.close(_p(4))
        b = Bar(3, "cell", stream=stream, enabled=False)
        b.say("sweep: start a")
        b.update()
        b.close()
        assert stream.getvalue() == ""
        b = Bar(3, "cell", stream=stream, enabled=False)
        b.say("sweep: a failed", always=True)
        assert "a failed" in stream.getvalue()


def test_a_bar_of_steps_on_a_terminal_and_its_lines_elsewhere():
    t = Terminal()
    b = Bar(3, "cell", desc="sweep", stream=t)
    b.say("sweep: [1/3] a: completed")
    b.update(1)
    b.update(2, postfix="1 failed")
    b.close()
    out = t.getvalue()
    assert "sweep: [1/3] a: completed" in out and "3/3" in out and "1 failed" in out
    said = []
    b = Bar(3, "cell", stream=io.StringIO(), say=said.append)
    b.say("sweep: [1/3] a: completed")
    b.update(1)
    b.close()
    assert said == ["sweep: [1/3] a: completed"]


def test_the_verbs_say_plain_lines_off_a_terminal_and_nothing_with_quiet(tmp_path, capsys):
    from fedmarl.coordinator.experiments import selection

    from fedmarl import cli

    q = tmp_path / "q"
    assert cli.main(["debug", "--quiet", "--out", str(q), *sets(TINY, ["run.snapshot_every=4"])]) == 0
    err = capsys.readouterr().err
    assert [ln for ln in err.splitlines() if ln.strip()] == [f"run directory: {q}"]
    # eval: a line at its end (its own episodes), none with --quiet; the table either way
    assert cli.main(["eval", str(q), "--episodes", "4", "--out", str(tmp_path / "e1")]) == 0
    out = capsys.readouterr()
    assert "4/4 episodes" in out.err and "episodes/s" in out.err and "| success_rate |" in out.out
    assert cli.main(["eval", str(q), "--episodes", "4", "--out", str(tmp_path / "e2"), "--quiet"]) == 0
    out = capsys.readouterr()
    assert "episodes |" not in out.err and "| success_rate |" in out.out
    # select: a line per candidate, none when quiet
    said: list[str] = []
    selection.select(q, episodes=2, say=said.append)
    assert [ln.split(" ")[1] for ln in said] == ["1/3", "2/3", "3/3"]
    said.clear()
    res = selection.select(q, episodes=2, say=said.append, quiet=True)
    assert said == [] and res["chosen"]

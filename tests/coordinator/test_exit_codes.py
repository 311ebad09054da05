"""A job that did not finish says so by its exit code, with one line naming the cause (issue 16, item 6).

0: the job finished; 1: it failed; 2: bad usage, config or input; 130: stopped before its end
(resumable). `fedmarl run`'s own cases are in test_run_processes.py.
"""

from __future__ import annotations

import json
import time

import pytest
from fedmarl.coordinator import runners
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.plan import plan_from_config

from fedmarl import cli
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import TINY


def _swarm(tmp_path, mode="debug"):
    plan = plan_from_config(load_config(None, TINY), tmp_path / "run", mode)
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    return plan, coord, agents


def test_a_run_whose_every_uav_left_fails_naming_them(tmp_path, capsys):
    plan, coord, agents = _swarm(tmp_path)
    deadline = time.monotonic() + 120
    passes = 0
    while coord.phase != coord.DONE:
        assert time.monotonic() < deadline, f"coordinator stuck in {coord.phase}"
        coord.step()
        if passes == 100:
            assert coord.phase == coord.RUNNING
            for a in agents:  # every process dies (its token vanishes with its session)
                a.bus.close()
        if passes < 100:
            for a in agents:
                while a.step():
                    pass
        else:
            time.sleep(0.001)
        passes += 1
    assert coord.status == "failed"
    assert runners.exit_status(plan, coord) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run failed: every UAV is gone" in err[0] and "defender_0" in err[0], err
    events = [json.loads(x) for x in (plan.run_dir / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "failed" for e in events)


def test_a_stopped_run_exits_130_with_the_resume_command(tmp_path, capsys):
    plan, coord, agents = _swarm(tmp_path)
    coord.request_stop("interrupted")
    assert runners.exit_status(plan, coord) == 130
    err = capsys.readouterr().err
    assert f"fedmarl debug --resume {plan.run_dir}" in err and "interrupted" in err
    coord.status = "completed"
    assert runners.exit_status(plan, coord) == 0
    assert capsys.readouterr().err == ""


class _Agent:
    def __init__(self, reason):
        self.stop_reason = reason


@pytest.mark.parametrize(
    "status, reason, code",
    [
        ("completed", None, 0),
        ("stopped", "interrupted", 130),  # the coordinator stopped the run: resumable
        ("coordinator_lost", "coordinator gone", 1),
        ("stopped", "no coordinator of run 'x' within 600 s", 1),
    ],
)
def test_an_agent_exits_by_how_its_uav_ended(monkeypatch, capsys, status, reason, code):
    class Bus:
        def close(self):
            pass

    monkeypatch.setattr(runners, "open_bus", lambda *a, **k: Bus())
    monkeypatch.setattr(runners, "build_agent", lambda plan, uav, bus: _Agent(reason))
    monkeypatch.setattr(runners, "serve", lambda agent: status)
    plan = plan_from_config(load_config(None, TINY), None, "agent", uav="intruder_0")
    assert runners.run_agent(plan, "intruder_0", [], []) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"intruder_0: {status}")
    if code:
        assert reason in err[0]


@pytest.mark.parametrize(
    "exc, code, words",
    [
        (RuntimeError("evaluation ended with 3 of 10 episodes (status stopped)"), 1, "eval did not finish"),
        (TimeoutError("agents never came up: defender_1"), 1, "defender_1"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (FileNotFoundError("runs/x is not a run directory"), 2, "not a run directory"),
    ],
)
def test_every_verb_turns_what_stopped_it_into_one_line_and_a_code(monkeypatch, capsys, exc, code, words):
    def verb(args):
        raise exc

    monkeypatch.setitem(cli.VERBS, "eval", verb)
    assert cli.main(["eval", "runs/x"]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_eval_of_a_missing_run_fails_before_anything_runs(tmp_path, capsys):
    assert cli.main(["eval", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fedmarl: error" in err[0]

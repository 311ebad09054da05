"""A UAV takes its gradient step after its next state message is out (`UavAgent.LEARN_AFTER_PUBLISH`).

The peers get the state while the learner works; nothing may change in what is learned. Whole
debug runs with federation (rounds read the learner), with centralized parameter sharing (one
learner fed by every member) and with a member dying mid-run (a step left pending across a
halt) must write the same rows and end with the same learner tensors as learning before
publishing, and the step must really come after the message.
"""

from __future__ import annotations

import pytest
from fedmarl.agents.uav import UavAgent
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.plan import plan_from_config, plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import TINY


def _tensors(run_dir):
    """Every checkpoint file's bytes (global models per round, each learner's state)."""
    return {
        str(p.relative_to(run_dir)): p.read_bytes() for p in sorted((run_dir / "checkpoints").rglob("*.safetensors"))
    }


def _run(tmp_path, name, sets, after: bool, monkeypatch):
    monkeypatch.setattr(UavAgent, "LEARN_AFTER_PUBLISH", after)
    plan = plan_new(None, sets, str(tmp_path / f"{name}_{int(after)}"), mode="debug")
    assert run_debug(plan, show_progress=False) == 0
    files = {f: (plan.run_dir / f).read_bytes() for f in ("episodes.csv", "rounds.csv") if (plan.run_dir / f).exists()}
    return files, _tensors(plan.run_dir)


CASES = {
    "federated": [*TINY, "run.episodes=12"],
    "shared": [*TINY, "run.episodes=12", "learner.shared=true", "fed.enabled=false"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_learning_after_publishing_learns_the_same(tmp_path, monkeypatch, case):
    after = _run(tmp_path, case, CASES[case], True, monkeypatch)
    before = _run(tmp_path, case, CASES[case], False, monkeypatch)
    assert after == before
    assert after[0]["episodes.csv"].count(b"\n") > 8 and len(after[1]) >= 1


def _drive_killing_right_after_a_tick(coord, agents, a, victim, after_ticks: int) -> None:
    """Like `drive_with_a_death`, but the victim dies just after ``a`` ran a tick and before it
    sent its next state: ``a``'s gradient step is still pending when it halts."""
    killed = False
    while coord.phase != coord.DONE:
        coord.step()
        for x in agents:
            if x is victim and killed:
                continue
            if x is a and not killed and a.ticks_run >= after_ticks:
                n = a.ticks_run
                while a.step():
                    if a.ticks_run > n:
                        victim.bus.close()
                        killed = True
                        break
            while x.step():
                pass
    assert killed


def test_a_step_pending_when_a_member_dies_is_taken_before_the_restart(tmp_path, monkeypatch):
    def run(after):
        monkeypatch.setattr(UavAgent, "LEARN_AFTER_PUBLISH", after)
        cfg = load_config(None, [*TINY, "run.episodes=16"])
        plan = plan_from_config(cfg, tmp_path / f"dies_{int(after)}", "debug")
        hub = MemoryHub()
        coord = build_coordinator(plan, MemoryBus(hub))
        agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
        # defender_2 dies after defender_0's 100th tick: learning and rounds are under way, so
        # the restart hands defender_0 a global model right after its pending step.
        _drive_killing_right_after_a_tick(coord, agents, agents[0], agents[2], after_ticks=100)
        return (plan.run_dir / "episodes.csv").read_bytes(), _tensors(plan.run_dir)

    after, before = run(True), run(False)
    assert after == before and b"aborted" in after[0]


class _Spy:
    """Wraps a learner and the bus: the order of gradient steps and state messages."""

    def __init__(self, learner, log):
        self._l, self._log = learner, log

    def update(self):
        self._log.append("update")
        return self._l.update()

    def __getattr__(self, name):
        return getattr(self._l, name)


def test_the_gradient_step_comes_after_the_state_message(tmp_path, monkeypatch):
    cfg = load_config(None, [*TINY, "fed.enabled=false"])
    plan = plan_from_config(cfg, tmp_path / "order", "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    a = agents[0]
    log: list[str] = []
    a.learner = _Spy(a.learner, log)
    publish, advance = a.bus.publish, a._tick
    a.bus.publish = lambda key, data, echo=True: (
        log.append("state" if "/state/" in key else "other"),
        publish(key, data, echo=echo),
    )[1]
    a._tick = lambda t, got: (log.append("tick("), advance(t, got), log.append(")"))[1]
    while coord.phase != coord.DONE and log.count("update") < 20:
        coord.step()
        for x in agents:
            while x.step():
                pass
    seq = [e for e in log if e != "other"]
    assert seq.count("update") >= 20
    # Each gradient step comes between ticks, right after the state message of the next tick.
    assert all(seq[i - 1] == "state" and seq[i - 2] == ")" for i, e in enumerate(seq) if e == "update")

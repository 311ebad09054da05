import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# A run small enough for a test: 2 worlds, short episodes, learning from the first batch; three
# defenders (the default run flies two), so a run has a member whose link, fault or attack can be
# singled out while the others go on.
TINY = [
    "scenario.n_defenders=3",
    "scenario.worlds=2",
    "scenario.max_steps=40",
    "run.episodes=8",
    "learner.batch_size=32",
    "learner.learning_starts=64",
    "learner.buffer_size=4096",
    "fed.round_every=1",
    "fed.deadline_ms=100",
    "run.checkpoint_every=1",
]

# Faults on every class the determinism promise covers: team latency, loss and blackouts, fed loss.
FAULTY = [
    "faults.team.latency_ms=60",
    "faults.team.jitter_ms=30",
    "faults.team.loss_p=0.2",
    "faults.team.blackout_every_s=1.0",
    "faults.team.blackout_duration_s=0.2",
    "faults.fed.loss_p=0.3",
]


def sets(*groups):
    out = []
    for g in groups:
        for s in g:
            out += ["--set", s]
    return out


def fedmarl(*args, timeout=240, check=True, **kw):
    """Run the CLI as a subprocess (the way a user does), from the repo root."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.run(
        [sys.executable, "-m", "fedmarl", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        **kw,
    )
    if check and p.returncode != 0:
        raise AssertionError(f"fedmarl {' '.join(args)} exited {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


def drive_with_a_death(coord, agents, victim, at_pass: int) -> None:
    """Step a one-process swarm until the coordinator is done; at pass ``at_pass`` the victim's
    bus closes (its token vanishes, as when the process is killed) and it is stepped no more."""
    passes = 0
    while coord.phase != coord.DONE:
        coord.step()
        for a in agents:
            if a is victim and passes == at_pass:
                a.bus.close()
            if a is victim and passes >= at_pass:
                continue
            while a.step():
                pass
        passes += 1


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def tiny():
    return list(TINY)


def untrained_success(config: str, out: Path, episodes: int) -> float:
    """Greedy test success of ``config``'s initial networks (one episode, no gradient step):
    the no-learning level a slow learning test checks before it trains."""
    from fedmarl.coordinator.experiments import evaluate
    from fedmarl.coordinator.plan import plan_new
    from fedmarl.coordinator.runners import run_debug

    plan = plan_new(config, ["run.episodes=1", "learner.learning_starts=1000000"], out / "untrained", "debug")
    assert run_debug(plan, show_progress=False) == 0
    return evaluate.evaluate(plan.run_dir, episodes=episodes, out=out / "e0")["metrics"]["success_rate"]

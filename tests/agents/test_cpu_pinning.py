"""Placing UAV processes on CPUs (`run.pin_cpus`, `fedmarl agent --cpus`)."""

import json
import os
import subprocess
import sys

import pytest
from fedmarl.agents.process import cpu_sets
from hypothesis import given
from hypothesis import strategies as st

from fedmarl.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
linux_only = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")


def test_round_robin_over_single_cpus():
    assert cpu_sets(4, 1, [0, 1]) == [(0,), (1,), (0,), (1,)]
    assert cpu_sets(3, 2, [0, 1, 2, 3, 4]) == [(0, 1), (2, 3), (0, 1)]
    assert cpu_sets(2, 8, [3, 1]) == [(1, 3), (1, 3)]  # more threads than CPUs: all of them


@given(n=st.integers(0, 40), per=st.integers(1, 6), cpus=st.sets(st.integers(0, 63), min_size=1, max_size=16))
def test_every_process_gets_its_share_of_the_available_cpus(n, per, cpus):
    got = cpu_sets(n, per, sorted(cpus))
    assert len(got) == n
    for block in got:
        assert set(block) <= cpus and len(block) == min(per, len(cpus))
    if per < len(cpus):
        blocks = sorted(set(got))
        # Distinct blocks never overlap, and no block is used twice before every block is used once.
        assert sum(len(b) for b in blocks) == len(set().union(*blocks))
        uses = [got.count(b) for b in blocks]
        assert max(uses, default=0) - min(uses, default=0) <= 1
        if n * per <= len(cpus):
            assert len(set(got)) == n


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError):
        cpu_sets(2, 0, [0])
    with pytest.raises(ValueError):
        cpu_sets(2, 1, [])


PROBE = r"""
import json, os, sys, threading
from fedmarl.agents.process import pin_to_cpus
pin_to_cpus([int(sys.argv[1])])
seen = {}
t = threading.Thread(target=lambda: seen.update(thread=sorted(os.sched_getaffinity(0))))
t.start(); t.join()
print(json.dumps({"process": sorted(os.sched_getaffinity(0)), **seen}))
"""


@linux_only
def test_a_pinned_process_and_the_threads_it_starts_run_on_those_cpus():
    cpu = max(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-c", PROBE, str(cpu)], cwd=ROOT, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == {"process": [cpu], "thread": [cpu]}


@linux_only
def test_agent_refuses_cpus_it_may_not_use(capsys):
    before = os.sched_getaffinity(0)
    bad = max(before) + 1000
    assert main(["agent", "--uav", "defender_0", "--cpus", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"--cpus: [{bad}] not available" in err and str(sorted(before)) in err
    assert main(["agent", "--uav", "defender_0", "--cpus", "0,x"]) == 2
    assert "'0,x' is not a comma-separated list" in capsys.readouterr().err
    assert os.sched_getaffinity(0) == before  # nothing was pinned


@linux_only
def test_run_mode_sweep_cells_side_by_side_get_cpus_of_their_own(monkeypatch):
    from types import SimpleNamespace

    from fedmarl.coordinator.experiments.sweep import cpu_slots

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)))
    slots = cpu_slots(SimpleNamespace(mode="run", jobs=3, procs_per_cell=4))
    assert slots == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11)]
    assert cpu_slots(SimpleNamespace(mode="run", jobs=1, procs_per_cell=4)) is None  # one at a time: all CPUs
    assert cpu_slots(SimpleNamespace(mode="debug", jobs=4, procs_per_cell=1)) is None  # torch threads stay free


@linux_only
@pytest.mark.parametrize(
    "cpus, mode, threads, want",
    [
        (2, "auto", 1, [(0,), (1,), (0,), (1,)]),  # 4 UAVs fill 2 CPUs: pinned
        (4, "auto", 1, [(0,), (1,), (2,), (3,)]),  # exactly full
        (16, "auto", 1, [None] * 4),  # room to spare: the OS places them, other runs keep their CPUs
        (16, "auto", 4, [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11), (12, 13, 14, 15)]),  # 4 x 4 threads fill 16
        (16, "always", 1, [(0,), (1,), (2,), (3,)]),
        (2, "never", 1, [None] * 4),
    ],
)
def test_the_launcher_pins_once_the_processes_fill_the_cpus(monkeypatch, cpus, mode, threads, want):
    from types import SimpleNamespace

    from fedmarl.coordinator.launcher import Launcher

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cpus)))
    plan = SimpleNamespace(
        entities=["defender_0", "defender_1", "defender_2", "intruder_0"],
        config=SimpleNamespace(run=SimpleNamespace(pin_cpus=mode, threads=threads, log_every=10)),
    )
    assert Launcher(plan, show_progress=False).placement() == want


def test_pin_cpus_takes_auto_always_or_never():
    from fedmarl.config import ConfigError, load_config

    assert load_config(None, []).run.pin_cpus == "auto"
    with pytest.raises(ConfigError) as e:
        load_config(None, ["run.pin_cpus=sometimes"])
    assert "pin_cpus" in str(e.value) and "auto, always, never" in str(e.value)

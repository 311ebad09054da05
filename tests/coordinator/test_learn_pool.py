"""`fedmarl debug` takes the gradient steps of learners nobody else reads in a thread pool
(``run.learn_workers``, issue 19): the same bytes as one thread, and only those learners."""

import threading
from types import SimpleNamespace

import numpy as np
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.debug import _learn_pool, _learns_alone, drive
from fedmarl.coordinator.plan import plan_from_config
from fedmarl.coordinator.runners import learn_workers, run_debug

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import FAULTY, TINY


def _run(tmp_path, name, workers, extra=()):
    cfg = load_config(None, [*TINY, *FAULTY, *extra])
    plan = plan_from_config(cfg, tmp_path / name, "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    threads: list[str] = []
    for a in agents:
        if a.learner is not None:
            update = a.learner.update

            def recorded(update=update):
                out = update()
                if out:  # a step was taken: where?
                    threads.append(threading.current_thread().name)
                return out

            a.learner.update = recorded
    drive(coord, agents, learn_workers=workers)
    params = [a.learner.get_params() for a in agents if a.learner is not None]
    files = tuple((plan.run_dir / f).read_bytes() for f in ("episodes.csv", "rounds.csv", "comm.csv"))
    return files, params, threads, agents


def test_side_by_side_steps_write_the_same_bytes_and_learn_the_same_bits(tmp_path):
    one, p1, t1, _ = _run(tmp_path, "one", 1)
    three, p3, t3, agents = _run(tmp_path, "three", 3)
    assert t1 and set(t1) == {threading.main_thread().name}
    # with the pool nearly every step runs in it (a round's or a save's pending step, inline)
    assert sum(t.startswith("learn") for t in t3) > 0.8 * len(t3) > 0
    assert one == three
    for a, b in zip(p1, p3):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert all(a.learn_pool is None and a._pending_update is None for a in agents)  # handed back


def test_the_pool_takes_only_learners_that_one_agent_alone_reads(tmp_path):
    shared = load_config(None, [*TINY, "learner.shared=true"])
    plan = plan_from_config(shared, tmp_path / "s", "debug")
    hub = MemoryHub()
    agents, team = [], None  # as `run_debug` builds a team on one learner
    for u in plan.entities:
        agents.append(build_agent(plan, u, MemoryBus(hub), shared_learner=team))
        team = team or agents[-1].learner
    assert sum(a.learner is team for a in agents) == 3
    assert not any(_learns_alone(a, agents) for a in agents)  # the team acts with one learner
    assert _learn_pool(agents, 4) is None

    # a self-play opponent reads its source's policy at its own tick: that learner stays inline
    learner = SimpleNamespace(policy=object())
    spec = SimpleNamespace(updates=True)
    a = SimpleNamespace(spec=spec, learner=learner, policy=None)
    b = SimpleNamespace(spec=spec, learner=SimpleNamespace(policy=object()), policy=None)
    opponent = SimpleNamespace(
        spec=SimpleNamespace(updates=False), learner=None, policy=SimpleNamespace(source=learner.policy)
    )
    assert _learns_alone(a, [a, b]) and _learns_alone(b, [a, b])
    assert not _learns_alone(a, [a, b, opponent]) and _learns_alone(b, [a, b, opponent])
    # one worker, or one agent that learns alone: no pool
    assert _learn_pool([a, b], 1) is None and _learn_pool([a, opponent], 4) is None


def test_learn_workers_resolves_to_the_cpus_and_refuses_a_negative():
    import os

    import pytest

    from fedmarl.config import ConfigError

    assert learn_workers(load_config(None, ["run.learn_workers=3"])) == 3
    assert learn_workers(load_config(None, [])) == len(os.sched_getaffinity(0))
    with pytest.raises(ConfigError, match="learn_workers"):
        load_config(None, ["run.learn_workers=-1"])


def test_fedmarl_debug_hands_its_learn_workers_to_the_scheduler(tmp_path, monkeypatch):
    import fedmarl.coordinator.runners as runners

    got = []
    real = runners.drive

    def spy(*a, **kw):
        got.append(kw.get("learn_workers"))
        return real(*a, **kw)

    monkeypatch.setattr(runners, "drive", spy)
    plan = plan_from_config(load_config(None, [*TINY, "run.learn_workers=3"]), tmp_path / "r", "debug")
    assert run_debug(plan, show_progress=False) == 0
    assert got == [3]

"""`fedmarl debug`: the whole swarm and its coordinator in one process, on the in-memory bus.

Same objects, same code paths, same seeds as `fedmarl run`: the agents and the coordinator
are non-blocking state machines, and this scheduler simply steps them in turn. Because every
decision (referee, faults, federation) is made in simulated time, the rows it writes are the
same bytes `run` writes. A breakpoint anywhere stops the whole swarm.

What every process would compute from the same inputs (the referee, the resets, the
observations of the truth, the forward pass of a shared learner) is computed once per tick
and shared (`fedmarl.agents.share.TickShare`). For that the scheduler runs the swarm in lockstep:
in each pass every agent first publishes what is due (and takes the gradient step that
follows it), then every agent runs at most one tick. So all agents act on tick t before
anyone starts t + 1, and a learner the team shares (`learner.shared`) steps once all its
members have acted on tick t with the same parameters, in one batched forward pass: its
trainer (the member that updates it) runs its tick last, so it makes no difference whether
the step comes before or after its state message (`UavAgent.LEARN_AFTER_PUBLISH`).

With ``learn_workers`` > 1 the gradient steps of the learners that one agent alone uses (its
own, neither shared nor copied by a self-play opponent) are taken in a thread pool: handed
over when the agent publishes, awaited before it next reads its learner (`UavAgent.learn_pool`).
While the scheduler's thread runs the other agents' ticks, the learners train on the other
CPUs (torch releases the GIL in its kernels); each learner's steps are its own, in its own
order, on its own generators, so the rows are the same bytes as with one thread.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

from fedmarl.agents.share import TickShare
from fedmarl.coordinator.coordinator import Coordinator

SHARE = True  # share the per-tick work of the in-process agents (tests switch it off to compare)


def _trains_a_shared_learner(agent, agents) -> bool:
    spec, learner = getattr(agent, "spec", None), getattr(agent, "learner", None)
    if learner is None or spec is None or not spec.updates:
        return False
    return sum(getattr(b, "learner", None) is learner for b in agents) > 1


def _learns_alone(agent, agents) -> bool:
    """Whether ``agent`` trains a learner that nobody else reads (no teammate acts with it, no
    self-play opponent copies its policy): its steps may run beside the others' ticks."""
    spec, learner = getattr(agent, "spec", None), getattr(agent, "learner", None)
    if learner is None or spec is None or not spec.updates:
        return False
    others = [b for b in agents if b is not agent]
    return not any(getattr(b, "learner", None) is learner for b in others) and not any(
        getattr(getattr(b, "policy", None), "source", None) is learner.policy for b in others
    )


def _learn_pool(agents: list, workers: int) -> ThreadPoolExecutor | None:
    """A pool for the steps of the agents that learn alone (``_learns_alone``), or None when
    fewer than two do or ``workers`` < 2."""
    alone = [a for a in agents if _learns_alone(a, agents)]
    if workers < 2 or len(alone) < 2:
        return None
    import torch  # lazy: torch, which a swarm of scripted or evaluated UAVs never loads

    pool = ThreadPoolExecutor(
        max_workers=min(workers, len(alone)),
        thread_name_prefix="learn",
        initializer=torch.set_num_threads,  # as many torch threads as the scheduler's (run.threads)
        initargs=(torch.get_num_threads(),),
    )
    for a in alone:
        a.learn_pool = pool
    return pool


def drive(
    coordinator: Coordinator,
    agents: list,
    stop_check=None,
    idle_sleep_s: float = 0.001,
    share: bool | None = None,
    learn_workers: int = 1,
) -> None:
    """Step everyone until the coordinator is done.

    ``stop_check()`` returning True asks for an orderly stop (Ctrl-C in the CLI). A pass in
    which nobody progresses only waits for the coordinator's handshake timers. ``share``
    (default: ``SHARE``) hands the agents one ``TickShare``; ``learn_workers`` threads take the
    gradient steps of the agents that learn alone (``run.learn_workers``, see above).
    """
    for a in agents:  # their I/O starts here (subscriptions before the coordinator's first poll)
        opener = getattr(a, "open", None)
        if opener is not None:
            opener()
    if SHARE if share is None else share:
        TickShare(agents).attach()
    pool = _learn_pool(agents, learn_workers)
    # Ticks in list order, except that the agents whose steps are in the pool come after those
    # that have none to wait for (the pool runs meanwhile), and a shared learner's trainer
    # comes after its members.
    order = sorted(
        agents, key=lambda a: (getattr(a, "learn_pool", None) is not None, _trains_a_shared_learner(a, agents))
    )

    def tick_everyone(busy: bool) -> bool:
        for a in agents:  # publish what is due, run no tick
            a.hold = True
            while a.step():
                busy = True
        for a in order:  # one tick each
            a.hold = False
            ticks = getattr(a, "ticks_run", None)
            while a.step():
                busy = True
                if ticks is not None and a.ticks_run != ticks:
                    break
        return busy

    try:
        coordinator.serve(stop_check, each_pass=tick_everyone, idle=lambda: time.sleep(idle_sleep_s))
    finally:
        for a in agents:
            a.hold = False
        if pool is not None:
            pool.shutdown(wait=True)  # (a step it finished is still awaited at its agent's next read)
            for a in agents:
                if getattr(a, "learn_pool", None) is pool:
                    a.learn_pool = None

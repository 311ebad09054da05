"""`fedmarl debug`: the whole swarm and its coordinator in one process, on the in-memory bus.

Same objects, same code paths, same seeds as `fedmarl run`: the agents and the coordinator
are non-blocking state machines, and this scheduler simply steps them in turn. Because every
decision (referee, faults, federation) is made in simulated time, the rows it writes are the
same bytes `run` writes. A breakpoint anywhere stops the whole swarm.

What every process would compute from the same inputs (the referee, the resets, the
observations of the truth, the forward pass of a shared learner) is computed once per tick
and shared (`agents.share.TickShare`). For that the scheduler runs the swarm in lockstep:
in each pass every agent first publishes what is due (and takes the gradient step that
follows it), then every agent runs at most one tick. So all agents act on tick t before
anyone starts t + 1, and a learner the team shares (`learner.shared`) steps once all its
members have acted on tick t with the same parameters, in one batched forward pass: its
trainer (the member that updates it) runs its tick last, so it makes no difference whether
the step comes before or after its state message (`UavAgent.LEARN_AFTER_PUBLISH`).
"""

from __future__ import annotations

import time

from coordinator.coordinator import Coordinator

SHARE = True  # share the per-tick work of the in-process agents (tests switch it off to compare)


def _trains_a_shared_learner(agent, agents) -> bool:
    spec, learner = getattr(agent, "spec", None), getattr(agent, "learner", None)
    if learner is None or spec is None or not spec.updates:
        return False
    return sum(getattr(b, "learner", None) is learner for b in agents) > 1


def drive(
    coordinator: Coordinator, agents: list, stop_check=None, idle_sleep_s: float = 0.001, share: bool | None = None
) -> None:
    """Step everyone until the coordinator is done.

    ``stop_check()`` returning True asks for an orderly stop (Ctrl-C in the CLI). A pass in
    which nobody progresses only waits for the coordinator's handshake timers. ``share``
    (default: ``SHARE``) hands the agents one ``TickShare``.
    """
    for a in agents:  # their I/O starts here (subscriptions before the coordinator's first poll)
        opener = getattr(a, "open", None)
        if opener is not None:
            opener()
    if SHARE if share is None else share:
        from agents.share import TickShare

        TickShare(agents).attach()
    # Ticks in list order, except that a shared learner's trainer comes after its members.
    order = sorted(agents, key=lambda a: _trains_a_shared_learner(a, agents))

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

"""`fedmarl debug`: the whole swarm and its coordinator in one process, on the in-memory bus.

Same objects, same code paths, same seeds as `fedmarl run`: the agents and the coordinator
are non-blocking state machines, and this scheduler simply steps them in turn. Because every
decision (referee, faults, federation) is made in simulated time, the rows it writes are the
same bytes `run` writes. A breakpoint anywhere stops the whole swarm.
"""

from __future__ import annotations

import time

from coordinator.coordinator import Coordinator


def drive(coordinator: Coordinator, agents: list, stop_check=None, idle_sleep_s: float = 0.001) -> None:
    """Step everyone until the coordinator is done.

    ``stop_check()`` returning True asks for an orderly stop (Ctrl-C in the CLI). A pass in
    which nobody progresses only waits for the coordinator's handshake timers.
    """
    while coordinator.phase != coordinator.DONE:
        if stop_check is not None and stop_check():
            coordinator.request_stop("interrupted")
            stop_check = None
        busy = coordinator.step()
        for a in agents:
            while a.step():
                busy = True
        if not busy:
            time.sleep(idle_sleep_s)

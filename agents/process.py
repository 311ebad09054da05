"""The blocking loop of one agent OS process: step the state machine, wait on the inbox.

The wait blocks in the bus (releasing the GIL, so Zenoh's callback thread is not delayed by
the switch interval) and wakes on the first message; token changes are checked on every wake
and at least every ``poll_s``.
"""

from __future__ import annotations

import signal
import time

from agents.uav import UavAgent


def serve(agent: UavAgent, poll_s: float = 0.05, should_stop=None, linger_s: float = 10.0,
          find_coordinator_s: float = 600.0) -> str:
    """Run ``agent`` until it is done; returns its final status.

    A UAV that never hears of its coordinator (its token) within ``find_coordinator_s`` gives
    up, rather than wait for ever (e.g. started after its run had finished). After the last
    tick the session stays open until the coordinator says ``bye`` (or ``linger_s`` passes),
    so the final report is not lost in a closing session.
    """
    started = time.monotonic()
    while agent.phase != agent.DONE:
        if should_stop is not None and should_stop():
            agent.abort("interrupted")
            break
        if not agent.seen_coordinator and time.monotonic() - started > find_coordinator_s:
            agent.abort(f"no coordinator of run {agent.spec.run_id!r} within {find_coordinator_s:.0f} s")
            break
        if not agent.step():
            agent.wait(poll_s)
    deadline = time.monotonic() + linger_s
    while not agent.bye and time.monotonic() < deadline and not agent.coordinator_gone:
        agent.step()
        agent.wait(poll_s)
    return getattr(agent, "status", "done")


def ignore_sigint_when_supervised(supervised: bool) -> None:
    """A child of `fedmarl run` leaves Ctrl-C to its launcher, which stops the swarm in order."""
    if supervised:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

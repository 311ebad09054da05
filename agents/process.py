"""The blocking loop of one agent OS process: step the state machine, wait on the inbox.

The wait blocks in the bus (releasing the GIL, so Zenoh's callback thread is not delayed by
the switch interval) and wakes on the first message; token changes are checked on every wake
and at least every ``poll_s``.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterable, Sequence

from fedmarl.agents.uav import UavAgent


def serve(
    agent: UavAgent, poll_s: float = 0.05, should_stop=None, linger_s: float = 10.0, find_coordinator_s: float = 600.0
) -> str:
    """Run ``agent`` until it is done; returns its final status.

    A UAV that never hears of its coordinator (its token) within ``find_coordinator_s`` gives
    up, rather than wait for ever (e.g. started after its run had finished). After the last
    tick the session stays open until the coordinator says ``bye`` (or ``linger_s`` passes),
    so the final report is not lost in a closing session.
    """
    agent.open()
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


def cpu_sets(n: int, per: int, available: Sequence[int]) -> list[tuple[int, ...]]:
    """CPUs for ``n`` processes of ``per`` threads each: consecutive blocks of ``available``,
    round-robin, so the processes spread evenly when they outnumber the cores (process k
    gets block k mod the number of blocks). A process needing more CPUs than there are gets
    them all."""
    cpus = sorted(set(int(c) for c in available))
    if n < 0 or per < 1 or not cpus:
        raise ValueError(f"cpu_sets needs n >= 0, per >= 1 and some CPUs, got n={n}, per={per}, {cpus}")
    if per >= len(cpus):
        return [tuple(cpus)] * n
    blocks = [tuple(cpus[i : i + per]) for i in range(0, len(cpus) - per + 1, per)]
    return [blocks[k % len(blocks)] for k in range(n)]


def cores() -> int:
    """The CPUs this process may run on (its affinity; where the OS has none, every CPU)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def can_pin() -> bool:
    """Whether this OS lets a process choose its CPUs (Linux does; macOS and Windows do not here)."""
    return hasattr(os, "sched_setaffinity")


def pin_to_cpus(cpus: Iterable[int]) -> set[int]:
    """Run this process (and every thread it starts from now on) on ``cpus`` only.

    Call it before the Zenoh session and torch start their threads: those inherit it.
    Raises ``ValueError`` naming the CPUs this process may use when ``cpus`` is not among them.
    """
    want = {int(c) for c in cpus}
    if not can_pin():
        raise ValueError("--cpus: this OS cannot pin a process to CPUs")
    allowed = os.sched_getaffinity(0)
    if not want or not want <= allowed:
        raise ValueError(
            f"--cpus: {sorted(want - allowed) or 'none given'} not available to this process "
            f"(it may use CPUs {sorted(allowed)})"
        )
    os.sched_setaffinity(0, want)
    return want

"""A member's side of the federation: when its rounds are, the updates it sends, the global
models it adopts.

Every decision is a function of simulated time, so ``run`` and ``debug`` agree byte for byte:
a round is due at a tick (``fed.round_every_ticks``), right after every N-th update of an
on-policy learner (``fed.round_every_updates``: each rollout's policy is averaged before the
next rollout is collected), or once the swarm's completed episodes pass a multiple of
``fed.round_every`` per world. In ``sync`` mode its result is waited for at the
round's tick plus ``fed.deadline_ms`` (the tick does not run before it is here), then adopted
after the downlink's simulated delay, or never when the ``fed`` fault model drops it. In
``async`` and ``buffered`` modes the result (the group's newest version, and the simulated time
it was made) is waited for at the next tick; the member adopts that version when the downlink
delivers it (made + delay), never going back to an older one, and trains on meanwhile.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from fedmarl.agents.attack import poison

from fedmarl import keys, wire


class FederationClient:
    """The rounds of one UAV's learner (nothing to do for a UAV outside every group).

    Args:
        spec: the agent's ``AgentSpec`` (group, round schedule, deadline, parameters, Byzantine role).
        e: the UAV's entity index (a Byzantine member's noise stream).
        learner: the UAV's learner, or ``None``.
        faults: the run's ``fedmarl.faults.FaultModel`` (its ``fed`` downlink), or ``None``.
        dt: the scenario's tick length (s).
        publish: ``publish(key, message)`` onto the bus.
        settle: takes the learner's pending gradient step (before its parameters are read).
        saved: keeps the learner's state (after each round's update is out).
        samples: transitions learned from since the last call (an update's weight).
    """

    def __init__(
        self,
        spec,
        e: int,
        learner,
        faults,
        dt: float,
        publish: Callable[[str, Any], None],
        settle: Callable[[], None],
        saved: Callable[[], None],
        samples: Callable[[], int],
    ):
        self.spec, self.e, self.learner, self.faults, self.dt = spec, e, learner, faults, dt
        self._publish, self._settle, self._saved, self._samples = publish, settle, saved, samples
        self.active = spec.group is not None and learner is not None and spec.learn
        self.base_round = -1  # round of the last global model adopted (LocalUpdate.base_round)
        self.last_global: dict | None = None  # the global model adopted last (a Byzantine member's reference)
        self._globals: dict[int, Any] = {}  # round -> GlobalModel
        self._round_wait: list[tuple[int, int]] = []  # (round, tick at which its global is due)
        self._adopt: dict[int, Any] = {}  # tick -> (round or version, params) to adopt
        self._latest: wire.GlobalModel | None = None  # async / buffered: the group's latest model, re-sent at a start
        self.asynchronous = spec.fed_mode != "sync"

    def on_global(self, msg: wire.GlobalModel) -> None:
        if msg.group != self.spec.group:
            return
        if self.asynchronous and msg.version >= 0 and msg.time_s < 0:
            self._latest = msg  # (only the newest is ever started from)
        else:
            self._globals[msg.round] = msg

    def waiting(self, t: int) -> bool:
        """Whether tick ``t`` must wait: a round's result is due then and not here yet."""
        return any(due == t and rnd not in self._globals for rnd, due in self._round_wait)

    def restart(self, global_round: int | None) -> None:
        """An epoch begins: no round in flight; start from the global model of ``global_round``
        when it is here (the coordinator's latest, re-sent before every start)."""
        self._round_wait.clear()
        self._adopt.clear()
        if global_round is not None and self.learner is not None:
            # (async: the group's latest version, re-sent before the start; the start names one
            # group's version only, and groups count their versions apart)
            g = self._latest if self.asynchronous else self._globals.get(int(global_round))
            if g is not None:
                self.learner.set_params(dict(g.params))
                self.base_round = g.version if self.asynchronous else int(global_round)

    def round(self, t: int, prog) -> None:
        """After tick ``t``: send this member's update if a round is due (``prog``: the swarm's
        counters, ``next_round`` advanced here)."""
        if not self.active:
            return
        spec = self.spec
        if spec.round_every_ticks > 0:  # on the tick clock: t + 1 ticks have run
            due = t + 1 >= prog.next_round * spec.round_every_ticks
        elif spec.round_every_updates > 0:
            # The update this tick's transition made due runs now rather than after the next
            # publish: the same update, before the same next action, so the same bits.
            self._settle()
            due = self.learner.updates >= prog.next_round * spec.round_every_updates
        else:
            due = prog.e_done >= prog.next_round * spec.round_every * spec.worlds
        if not due:
            return
        rnd = prog.next_round
        prog.next_round += 1
        self._settle()
        params = self.learner.get_params(spec.fed_params)
        if spec.byzantine is not None:
            params = poison(spec.byzantine, params, self.last_global, spec.byzantine_scale, spec.seed, self.e, rnd)
        self._publish(
            keys.fed_up(spec.run_id, spec.group, spec.uav),
            wire.LocalUpdate(
                run=spec.run_id,
                sender=spec.uav,
                group=spec.group,
                round=rnd,
                tick=t,
                samples=int(self._samples()),
                params=params,
                base_round=self.base_round,
            ),
        )
        self._saved()
        # sync: the round's result is adopted at its deadline; async: it says when it was made
        self._round_wait.append((rnd, t + (1 if self.asynchronous else max(spec.deadline_ticks, 1))))

    def adopt_due(self, t: int) -> None:
        """At a round's due tick its result is here (the tick waited for it): schedule adoption
        after the downlink's simulated delay, or drop it as the fault model says; then adopt
        whatever is due now, before acting."""
        for rnd, due in list(self._round_wait):
            if due != t:
                continue
            self._round_wait.remove((rnd, due))
            g = self._globals.pop(rnd)
            if not g.params:
                continue  # sync: quorum not met; async: no new version; keep the local model
            if self.asynchronous:
                self._schedule_version(g, due)
                continue
            lag = 0
            if self.faults is not None:
                d = self.faults.link(keys.COORDINATOR, self.spec.uav, "fed").send(
                    rnd, due * self.dt, sum(a.nbytes for a in g.params.values())
                )
                if d.dropped is not None or d.corrupt:  # corrupted: lost, like a failed decode
                    continue
                lag = math.ceil(d.delay_s / self.dt - 1e-9) if d.delay_s > 0 else 0
            self._adopt[due + lag] = (rnd, dict(g.params))
        got = self._adopt.pop(t, None)
        if got is not None and self.learner is not None:
            if self.asynchronous and got[0] <= self.base_round:
                return  # a newer version got here first (its downlink was faster)
            self.base_round, params = got
            self.learner.set_params(params)
            self.last_global = params

    def _schedule_version(self, g: wire.GlobalModel, due: int) -> None:
        """async / buffered: version ``g`` reaches us ``g.time_s`` + the downlink's delay (its
        message index: the version), adopted at the first tick at or after that, and no earlier
        than ``due``; never, when the link drops it."""
        arrive = g.time_s
        if self.faults is not None:
            d = self.faults.link(keys.COORDINATOR, self.spec.uav, "fed").send(
                g.version, g.time_s, sum(a.nbytes for a in g.params.values())
            )
            if d.dropped is not None or d.corrupt:
                return
            arrive += d.delay_s
        tick = max(math.ceil(arrive / self.dt - 1e-9), due)
        have = self._adopt.get(tick)
        if have is None or have[0] < g.version:
            self._adopt[tick] = (g.version, dict(g.params))

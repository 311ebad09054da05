"""The UAV agent: one entity of the swarm in W worlds, as a non-blocking state machine.

The same object runs in its own OS process (``fedmarl.agents.process``, over Zenoh) and, beside its
peers, in the single-process debug mode (``fedmarl.coordinator.debug``, on the in-memory bus): the
caller calls :meth:`UavAgent.step` until it returns ``False`` (nothing more to do without new
messages), then waits on the inbox. Nothing here blocks, so a scheduler can drive a whole swarm
in one thread and get exactly what separate processes get.

Its parts, one idea each: the tick engine is this class (:meth:`UavAgent._tick` decides a
tick's order), the scenario's side of a tick is its stepper (``fedmarl.agents.stepper``), the learner's
transitions come from ``fedmarl.agents.transitions``, the federation's rounds and globals from
``fedmarl.agents.federation_client``, and what it receives from its mailbox (``fedmarl.mailbox``).
Building an agent touches no network; :meth:`UavAgent.open` subscribes and declares its token.

One tick ``t`` (docs/internals.md, §1, "One tick of the runtime"):
1. publish the state message of tick t: own truth ``s_i(t)``, the action ``a_i(t-1)`` that led
   there, and the arrival observation ``ô_i(t-1)`` (what the critics' targets need of us);
2. wait until every member's message of tick t is here (the physical barrier);
3. referee: ``judge(S(t-1), S(t), A(t-1))`` on the joint truth — every process gets the same
   rewards, ends and resets without asking anyone (with the team-link mask of tick t where the
   scenario has team terms that need it: ``fedmarl.agents.team_link``, a pure function of the faults);
4. episode bookkeeping, resets of ended worlds (next episode number, same seed rule everywhere);
5. view of the others through the fault models, observation, action (a learning entity's
   decided at its world's decision ticks and held in between, ``learner.decision_interval``:
   ``fedmarl.agents.decisions``), own dynamics;
6. the learner gets the transition of tick t-2 (complete now that the peers' arrival
   observations of t-1 are in); federation rounds at deterministic ticks;
7. the state message of t+1 goes out, and only then does the learner take its gradient step
   of tick t: the peers get our state while we learn, so the message's trip overlaps the
   update instead of adding to it. Nothing reads the learner between the two (a round,
   a restart or a save first takes a step still pending; the next tick runs only after
   it), so the numbers are those of learning before publishing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fedmarl.agents.decisions import DecisionClock, make_assembler
from fedmarl.agents.federation_client import FederationClient
from fedmarl.agents.stepper import process_stepper
from fedmarl.agents.team_link import TeamLinks
from fedmarl.agents.view import ViewTracker
from fedmarl.sim.core import World

from fedmarl import keys, streams, wire
from fedmarl.mailbox import Mailbox
from fedmarl.screen import Screen

# How long a stalled barrier waits before re-sending our last two state messages (wall
# seconds). Messages published before a peer's subscription was known are lost by Zenoh;
# this is what makes start-up and rejoin robust without a handshake per tick.
RETRANSMIT_S = 0.25


@dataclass
class AgentSpec:
    """What one agent process needs to know, all derived from the resolved config."""

    run_id: str
    uav: str  # entity name, e.g. "defender_0"
    seed: int
    worlds: int
    episodes_budget: int  # stop once this many world-episodes completed (0 = no limit)
    max_ticks: int  # stop at this tick (0 = no limit)
    group: str | None  # federation group, None when not federated / scripted
    round_every: float  # episodes per world between rounds
    deadline_ticks: int  # a round's updates count if they arrive within this many ticks
    fed_params: tuple[str, ...]  # which parameter groups take part in FedAvg
    critic_input: str  # "truth" (CTDE default) or "view"
    learn: bool  # False: act with a frozen policy or a scripted one
    explore: bool = True
    updates: bool = True  # False: feed a learner another UAV trains (centralized parameter sharing)
    save_buffers: str = "interrupted"  # when the last save keeps the replay buffer (run.save_buffers)
    round_every_ticks: int = 0  # > 0: a round every this many ticks instead of by episodes (fed.round_every_ticks)
    round_every_updates: int = 0  # > 0: a round after every this many learner updates (fed.round_every_updates)
    snapshot_every: int = 0  # world-episodes between snapshots of the learner (run.snapshot_every; 0 = none)
    byzantine: str | None = None  # a poisoned update in place of ours (fed.byzantine_attack; agents.attack)
    byzantine_scale: float = 100.0  # the factor of the "scale" attack (fed.byzantine_scale)
    coordinator_grace_s: float = 3.0  # wait this long for a vanished coordinator (transport.coordinator_grace_ms)
    fed_mode: str = "sync"  # sync rounds, or async / buffered folding (fed.mode; agents.federation_client)
    opponents: tuple[str, ...] = ()  # UAVs flown by a self-play copy: their returns stay out of mean_return
    decision_interval: int = 1  # physics ticks per decision of a learning entity (learner.decision_interval)
    learner_every: int = 0  # world-episodes between learner summaries to the coordinator (log.learner_every; 0 = none)


@dataclass
class EpisodeTally:
    """Per-world running returns and lengths of the episodes in flight, and the largest value
    so far of each outcome the scenario reports over the whole episode (`episode_peak_keys`)."""

    returns: np.ndarray  # [W, E]
    lengths: np.ndarray  # [W]
    peaks: dict[str, np.ndarray] = field(default_factory=dict)  # key -> [W]

    @classmethod
    def zeros(cls, w: int, e: int, peak_keys=()) -> EpisodeTally:
        return cls(np.zeros((w, e)), np.zeros(w, dtype=np.int64), {k: np.full(w, -np.inf) for k in peak_keys})

    def add(self, judgement) -> None:
        """One tick's rewards, and its outcomes into the peaks."""
        self.returns += judgement.rewards
        self.lengths += 1
        if self.peaks:
            outcome = judgement.outcome
            for k, peak in self.peaks.items():
                np.fmax(peak, outcome[k], out=peak)

    def outcome(self, judgement, key: str, w: int) -> float:
        """The episode's value of outcome ``key`` in world ``w``, as it ends this tick."""
        peak = self.peaks.get(key)
        return float(judgement.outcome[key][w] if peak is None else peak[w])

    def clear(self, mask: np.ndarray) -> None:
        self.returns[mask] = 0.0
        self.lengths[mask] = 0
        for peak in self.peaks.values():
            peak[mask] = -np.inf


@dataclass
class Progress:
    """Swarm-wide counters every member agrees on (restored on resume)."""

    tick: int = 0
    epoch: int = 0
    e_done: int = 0  # completed world-episodes
    next_round: int = 1
    next_episode: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _with(world: World, **fields) -> World:
    """``world.replace(**fields)`` without ``dataclasses.replace`` (every tick builds a few):
    the other fields shared, the cached all-active check kept while the activity is."""
    w = object.__new__(World)
    d = w.__dict__
    src = world.__dict__
    d.update(ent=src["ent"], t=src["t"], static=src["static"], active=src["active"])
    d.update(fields)
    if "active" not in fields and "all_active" in src:
        d["all_active"] = src["all_active"]
    return w


def process_entities(scenario) -> list[int]:
    """Entity indices that are processes (UAVs); a scenario with missiles lists its fighters only."""
    return list(scenario.process_entities)


class UavAgent:
    """One UAV (learning or scripted) as a state machine over a :class:`fedmarl.bus.Bus`.

    Args:
        spec: the agent's settings.
        scenario: a ``sim`` Scenario object.
        bus: an open bus (Zenoh or in-memory); nothing is sent or subscribed before :meth:`open`.
        learner: a learner (``fedmarl.agents.learners``) or ``None`` for a scripted UAV.
        policy: ``policy(obs) -> actions`` used when there is no learner and the entity is not
            scripted (evaluation of a checkpoint), else ``None``.
        fault_model: ``fedmarl.faults.FaultModel`` or ``None`` for perfect links.
        saver: ``saver(learner, with_buffer=...)`` keeps the learner's full state (at each round
            and at the end), so a stopped run resumes where it was; the last save keeps the
            replay buffer as ``spec.save_buffers`` says.
        snapshot: ``snapshot(learner, e_done)`` keeps a copy of the learner each time the
            completed world-episodes pass a multiple of ``spec.snapshot_every``.
        clock: wall clock (injectable for tests).
    """

    WAIT_START, RUN, HALTED, DONE = "wait_start", "run", "halted", "done"
    USE_ONE_WORLD = True  # the scenario's one-world fast path at W = 1 (tests switch it off to compare)
    LEARN_AFTER_PUBLISH = True  # step 7 of the module docstring (tests switch it off to compare)
    hold = False  # set by the debug scheduler: publish, but run no tick yet (coordinator.debug)
    # Set by the debug scheduler for an agent whose learner no other agent uses: an executor
    # that takes step 7's gradient step in a worker thread, so the learners of a swarm in one
    # process train side by side (torch releases the GIL in its kernels). The step is awaited
    # before anything reads the learner (`_learn_now`), so the bits are those of taking it inline.
    learn_pool = None

    def __init__(
        self,
        spec: AgentSpec,
        scenario,
        bus,
        learner=None,
        policy=None,
        fault_model=None,
        saver: Callable[[Any], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        snapshot: Callable[[Any, int], None] | None = None,
    ):
        self.spec, self.sc, self.bus = spec, scenario, bus
        self.learner, self.policy, self.faults = learner, policy, fault_model
        self.saver, self.snapshot, self.clock = saver, snapshot, clock
        self.ents: list[str] = list(scenario.entities)
        if spec.uav not in self.ents:
            raise ValueError(f"unknown UAV {spec.uav!r}; this scenario has {self.ents}")
        self.e = self.ents.index(spec.uav)
        self.team = scenario.teams[self.e]
        self.obs_dim = scenario.observation_space(self.e).shape[0]
        self.scripted = self.e not in scenario.learning and learner is None and policy is None
        self.learning = learner is not None and spec.learn
        # Peers of the critic: the learning entities of our team, ego first.
        team_learners = [j for j in scenario.learning if scenario.teams[j] == self.team]
        self.peers = [self.e] + [j for j in team_learners if j != self.e] if self.e in team_learners else [self.e]
        W = spec.worlds
        self.rng = streams.generator(spec.seed, streams.SCRIPTED, self.e)
        # The rows each process steps and sends: its UAV, plus what it owns (a fighter's missiles).
        self.rows_of = {j: np.asarray(scenario.owned_rows(j), dtype=np.intp) for j in process_entities(scenario)}
        if self.e not in self.rows_of:
            raise ValueError(
                f"{spec.uav!r} is not a process of {type(scenario).__name__} "
                f"(processes: {[self.ents[j] for j in self.rows_of]})"
            )
        self.rows = self.rows_of[self.e]
        self._row_of = {j: int(r[0]) if len(r) == 1 else None for j, r in self.rows_of.items()}
        # Constant masks "every world" / "no world" (read-only: they are shared).
        self._all_w, self._no_end = np.ones(W, dtype=bool), np.zeros(W, dtype=bool)
        self._all_w.flags.writeable = self._no_end.flags.writeable = False
        self._index = {name: j for j, name in enumerate(self.ents)}
        link_class = [
            None if j == self.e else ("team" if scenario.teams[j] == self.team else "sense")
            for j in range(len(self.ents))
        ]
        self.tracker = ViewTracker(self.ents, self.e, link_class, fault_model, scenario.dt, rows_of=self.rows_of)
        self.team_links = TeamLinks(scenario, fault_model, scenario.dt)  # the referee's team-link mask
        # The parts: the scenario's side of a tick, the transitions, the rounds, the mailbox.
        self.stepper = process_stepper(scenario, self.e, self.rows, W, one_world=self.USE_ONE_WORLD)
        # A learning entity (learner or policy) decides every k ticks and holds its action in
        # between (agents.decisions); a scripted one acts every tick.
        self.decisions = DecisionClock(1 if self.scripted else spec.decision_interval, W, scenario.act_dim)
        self.transitions = make_assembler(scenario, self.e, self.peers, self.obs_dim, W, self.decisions.k)
        self.fed = FederationClient(
            spec,
            self.e,
            learner,
            fault_model,
            scenario.dt,
            publish=self._publish,
            settle=self._learn_now,
            saved=self._save,
            samples=self.transitions.take_samples,
        )
        # Only what a UAV acts on: the others' traffic to the coordinator never reaches it, and
        # only the keys of the run's processes (one subscriber each), so a flood on any other key
        # is dropped by Zenoh before it costs this process anything.
        # (In secure mode the access control lets a UAV subscribe to just these: its group's global.)
        self.mailbox = Mailbox(
            bus,
            spec.run_id,
            spec.uav,
            [keys.state(spec.run_id, e) for e in self.ents if e != spec.uav]
            + [keys.ctl_from(spec.run_id, keys.COORDINATOR)]
            + ([keys.fed_global(spec.run_id, spec.group)] if spec.group else []),
            Screen.for_agent(spec.run_id, spec.uav, scenario, W),
        )  # what it admits (issue 15)
        self.screen = self.mailbox.screen
        self._own_state_key = keys.state(spec.run_id, spec.uav)
        # Membership and the swarm's counters.
        self.phase = self.WAIT_START
        self.members: list[int] = []
        self._need: list[int] = []  # whose state messages each tick waits for
        self.reporter = spec.uav
        self.prog = Progress(next_episode=np.zeros(W, dtype=np.int64))
        self._epoch_start_tick = 0
        self.active = np.ones(len(self.ents), dtype=bool)
        # The worlds: the truth of the last tick, its actions, the episodes in flight.
        self.world = None  # World | None (a property: see there)
        self.prev_world: World | None = None
        self.prev_actions = np.zeros((W, len(self.ents), scenario.act_dim), dtype=np.float32)
        self.own_arrival_obs = np.zeros((W, self.obs_dim), dtype=np.float32)
        self.episode_start = np.zeros(W, dtype=np.int64)
        self.episode_index = np.zeros(W, dtype=np.int64)
        self.tally = EpisodeTally.zeros(W, len(self.ents), scenario.episode_peak_keys)
        # The barrier: the peers' state messages by tick, ours as sent.
        self._states: dict[int, dict[int, Any]] = {}  # tick -> sender index -> StateMsg
        self._sizes: dict[int, dict[int, int]] = {}
        self._sent: dict[int, bytes] = {}  # our last two encoded state messages
        self._published_tick = -1
        self._last_progress = clock()
        self._update_due = False  # this tick's gradient step, taken after the next state message is out
        self._pending_update = None  # that step when `learn_pool` is taking it: a Future of its stats
        # How it ended, and what it reports.
        self._alive: set[str] = set()
        self.status: str | None = None
        self.stop_reason: str | None = None
        self.bye = False  # the coordinator has what we reported; safe to close the session
        self.coordinator_gone = False
        self.seen_coordinator = False
        self._coordinator_lost_at: float | None = None  # when its token went, while we wait for it
        self._t_first: float | None = None  # wall time of our first tick (steady-state speed)
        self.ticks_run = 0
        self.compute_s = 0.0  # wall time inside our own tick work (publish + advance), for the sync-cost figure
        self.bad_messages = 0
        self.stats: dict[str, float] = {}  # the latest gradient step's statistics
        self._stat_sums: dict[str, list] = {}  # name -> [sum, count] since the last learner summary
        self._stat_updates = 0
        self._last_summary: int | None = None  # the world-episodes of the last one sent

    @property
    def world(self) -> World | None:
        """The truth of our last tick, our own rows stepped (computed here on first read when
        the debug share defers our own dynamics to step every in-process agent's at once)."""
        if self._world_later is not None:
            now, later = self._world_later
            self._world, self._world_later = _with(now, ent=later()), None
        return self._world

    @world.setter
    def world(self, world: World | None) -> None:
        self._world, self._world_later = world, None

    def open(self) -> UavAgent:
        """Start the I/O: subscribe, watch the run's tokens, declare ours (once)."""
        self.mailbox.open()
        return self

    @property
    def share(self):
        """In `fedmarl debug`: the agents.share.TickShare of the in-process swarm (else None)."""
        return self.stepper.share

    @share.setter
    def share(self, share) -> None:
        self.stepper.share = share

    # ------------------------------------------------------------------ plumbing
    def _publish(self, key: str, msg, echo: bool = True) -> bytes:
        data = wire.encode(msg)
        self.bus.publish(key, data, echo=echo)
        return data

    def _tell(self, record: wire.ControlRecord) -> None:
        self._publish(
            keys.ctl(self.spec.run_id, self.spec.uav, record.KIND),
            wire.Control.of(self.spec.run_id, self.spec.uav, record),
        )

    def wait(self, timeout: float) -> None:
        """Block until a message arrives or ``timeout`` passes (used by the process loop).

        At the barrier it sleeps until as many messages are queued as peers' states are still
        missing for this tick (any message counts, so it never sleeps past what it needs): one
        wake-up per tick instead of one per peer.
        """
        missing = 1
        if self.phase == self.RUN and self._published_tick == self.prog.tick:
            got = self._states.get(self.prog.tick, {})
            missing = max(sum(1 for j in self._need if j not in got), 1)
        self.mailbox.wait(timeout, min_items=missing)

    def abort(self, reason: str) -> None:
        """Leave the swarm on our own (the process was told to stop)."""
        self.stop_reason = reason
        self._finish("stopped")

    def _drain(self) -> None:
        controls = []
        for size, msg in self.mailbox.messages():  # decoded, this run's, from whom its key names
            if isinstance(msg, wire.StateMsg):
                j = self._index.get(msg.sender)
                if self.screen.state(
                    msg, j, self.prog.epoch, self.prog.tick, self.phase == self.RUN, self._states.get(msg.tick)
                ):
                    self._states.setdefault(msg.tick, {})[j] = msg
                    self._sizes.setdefault(msg.tick, {})[j] = size
            elif isinstance(msg, wire.GlobalModel):
                self.fed.on_global(msg)
            elif isinstance(msg, wire.Control):
                controls.append(msg.record())
        for name, alive in self.mailbox.liveliness():
            self._on_liveliness(name, alive)
        if (
            self._coordinator_lost_at is not None
            and self.phase != self.DONE
            and self.clock() - self._coordinator_lost_at >= self.spec.coordinator_grace_s
        ):
            self.coordinator_gone = True
            self.stop_reason = "coordinator gone"
            self._finish("coordinator_lost")
        for rec in controls:
            self._on_control(rec)

    def _on_liveliness(self, name: str, alive: bool) -> None:
        (self._alive.add if alive else self._alive.discard)(name)
        if not alive and self.phase == self.RUN and name in {self.ents[j] for j in self.members}:
            self._halt(f"lost {name}")
        if name != keys.COORDINATOR:
            return
        if alive:
            self.seen_coordinator = True
            self._coordinator_lost_at = None  # back (our links were down): it takes us back in
        elif self.phase == self.DONE:
            self.coordinator_gone = True  # nobody left to say bye
        else:  # a frozen process or a flapping link comes back within about a lease
            self._coordinator_lost_at = self.clock()

    def _on_control(self, rec: wire.ControlRecord) -> None:
        if isinstance(rec, wire.Start):
            if self.spec.uav not in rec.members:
                return
            fresh = self.phase == self.WAIT_START or rec.epoch > self.prog.epoch
            if self.phase in (self.WAIT_START, self.HALTED) and fresh:
                self._begin_epoch(rec)
            if self.phase == self.RUN and rec.epoch == self.prog.epoch:
                self._tell(wire.Started(uav=self.spec.uav, epoch=self.prog.epoch))  # (re-)acknowledge
        elif isinstance(rec, wire.Pause) and self.phase == self.RUN:
            self._halt("pause" if rec.reason is None else rec.reason)
        elif isinstance(rec, wire.Stop) and self.phase != self.DONE:
            self.stop_reason = "stop" if rec.reason is None else rec.reason
            self._finish("stopped")
        elif isinstance(rec, wire.Bye):
            self.bye = True
        elif isinstance(rec, wire.Poll) and self.phase in (self.WAIT_START, self.HALTED):
            # The coordinator asks who is here and where they stand (start and resume handshake).
            self._tell(wire.Ready(**self._where()) if self.phase == self.WAIT_START else wire.Halted(**self._where()))

    def _where(self) -> dict:
        return {
            "uav": self.spec.uav,
            "epoch": self.prog.epoch,
            "tick": self.prog.tick,
            "e_done": self.prog.e_done,
            "next_round": self.prog.next_round,
            "next_episode": self.prog.next_episode.tolist(),
        }

    # ------------------------------------------------------------------ epochs
    def _begin_epoch(self, start: wire.Start) -> None:
        """Start (or restart after a membership change) every world from fresh episodes."""
        W = self.spec.worlds
        self.prog = Progress(
            tick=start.tick,
            epoch=start.epoch,
            e_done=start.e_done,
            next_round=start.next_round,
            next_episode=np.asarray(start.next_episode, dtype=np.int64).copy(),
        )
        self.members = sorted(self.ents.index(m) for m in start.members)
        self._need = [j for j in self.members if j != self.e]
        self.reporter = (
            self.ents[min(j for j in self.members if j in self.sc.learning)]
            if any(j in self.sc.learning for j in self.members)
            else self.ents[self.members[0]]
        )
        self.active = np.zeros(len(self.ents), dtype=bool)
        for j in self.members:  # a departed process takes the rows it owns with it
            self.active[self.rows_of[j]] = True
        self.world = self._members_only(self.sc.reset(self.spec.seed, np.arange(W), self.prog.next_episode.copy()))
        self.prog.next_episode += 1
        self.episode_start = np.full(W, self.prog.tick, dtype=np.int64)
        self.episode_index = self.prog.next_episode - 1
        self.tally = EpisodeTally.zeros(W, len(self.ents), self.sc.episode_peak_keys)
        self.prev_world = None
        self.prev_actions = np.zeros((W, len(self.ents), self.sc.act_dim), dtype=np.float32)
        self.own_arrival_obs = np.zeros((W, self.obs_dim), dtype=np.float32)
        self.transitions.reset()
        self.decisions.reset()
        self.tracker.reset_links()
        self._states = {k: v for k, v in self._states.items() if k >= self.prog.tick}
        self._sizes = {k: v for k, v in self._sizes.items() if k >= self.prog.tick}
        self._epoch_start_tick = self.prog.tick
        self._learn_now()
        self.fed.restart(start.global_round)
        self.phase = self.RUN
        self._published_tick = -1

    def _members_only(self, world):
        """Entities whose process is not in the swarm stay inactive (judge and observe skip them)."""
        if self.active.all():
            return world
        return world.replace(active=np.broadcast_to(self.active, world.ent.shape[:2]).copy())

    def _halt(self, reason: str) -> None:
        self.phase = self.HALTED
        self._tell(wire.Halted(reason=reason, **self._where()))

    def _finish(self, status: str) -> None:
        if self.phase == self.DONE:
            return
        self.phase = self.DONE
        self.status = status
        self._save(
            with_buffer=self.spec.save_buffers == "always"
            or (self.spec.save_buffers == "interrupted" and status != "completed")
        )
        rows = self.tracker.comm_rows()
        if self.faults is not None and self.spec.group is not None:
            rows += [r for r in self.faults.counter_rows() if r["class"] == "fed"]  # our downlink
        busy_s = self.clock() - self._t_first if self._t_first is not None else 0.0
        self._tell(
            wire.Done(
                status=status,
                comm=rows,
                bad_messages=self.bad_messages + self.screen.dropped,
                dropped=dict(self.screen.drops),
                ticks_run=self.ticks_run,
                run_wall_s=busy_s,
                compute_s=self.compute_s,
                last_summary=self._last_summary,
                **self._where(),
            )
        )

    def _learn_now(self) -> None:
        """Take the gradient step still pending (see step 7 of the module docstring), or wait
        for `learn_pool` to finish it."""
        if self._pending_update is not None:
            pending, self._pending_update = self._pending_update, None
            self._took(pending.result())
        if self._update_due:
            self._update_due = False
            self._took(self.learner.update())

    def _took(self, stats: dict | None) -> None:
        """A gradient step's statistics (``{}``: none was due): the latest, and into the sums
        of the next learner summary (finite values only: the wire carries no NaN)."""
        if not stats:
            return
        self.stats = stats
        if not self.spec.learner_every:
            return
        self._stat_updates += 1
        sums = self._stat_sums
        for k, v in stats.items():
            v = float(v)
            if math.isfinite(v):
                acc = sums.get(k)
                if acc is None:
                    sums[k] = [v, 1]
                else:
                    acc[0] += v
                    acc[1] += 1

    def _learner_summary(self, t: int, before: int) -> dict | None:
        """What goes to the coordinator once the world-episodes pass a multiple of
        ``spec.learner_every`` (``before``: the count before this tick's episodes), if a
        gradient step was taken since the last: the mean of each statistic over those steps."""
        every = self.spec.learner_every
        if not every or not self._stat_updates or self.prog.e_done // every <= before // every:
            return None
        names = sorted(self._stat_sums)[: wire.MAX_LEARNER_VALUES]
        out = {
            "episodes": int(self.prog.e_done),
            "tick": int(t),
            "updates": self._stat_updates,
            "values": {k: self._stat_sums[k][0] / self._stat_sums[k][1] for k in names},
        }
        self._stat_sums, self._stat_updates = {}, 0
        self._last_summary = out["episodes"]
        return out

    def _learn_soon(self) -> None:
        """Step 7: the pending gradient step now, or handed to `learn_pool`."""
        if self._update_due and self.learn_pool is not None:
            self._update_due = False
            self._pending_update = self.learn_pool.submit(self.learner.update)
        else:
            self._learn_now()

    def _save(self, with_buffer: bool = False) -> None:
        self._learn_now()
        if self.learner is not None and self.saver is not None:
            self.saver(self.learner, with_buffer=with_buffer)

    # ------------------------------------------------------------------ the tick
    def step(self) -> bool:
        """Do whatever can be done now; ``False`` when waiting for messages (or done)."""
        self._drain()
        if self.phase != self.RUN:
            return False
        t = self.prog.tick
        if self._published_tick < t:
            t0 = time.perf_counter()
            self._publish_state(t)
            self._learn_soon()
            self.compute_s += time.perf_counter() - t0
            return True
        got = self._states.get(t, {})
        if any(j not in got for j in self._need):
            if self.clock() - self._last_progress > RETRANSMIT_S:
                for data in self._sent.values():
                    self.bus.publish(self._own_state_key, data, echo=False)
                self._last_progress = self.clock()
            return False
        if self.fed.waiting(t) or self.hold:  # a round's result must be here before this tick runs
            return False
        t0 = time.perf_counter()
        self._learn_now()  # (a step `learn_pool` took: the learner is read from here on)
        self._tick(t, got)
        self.compute_s += time.perf_counter() - t0
        self._last_progress = self.clock()
        return True

    def _publish_state(self, t: int) -> None:
        # [W, D] for one owned row, [W, k·D] for k (the receivers know k from the scenario).
        r = self._row_of[self.e]
        own = self.world.ent[:, r] if r is not None else self.world.ent[:, self.rows].reshape(self.spec.worlds, -1)
        msg = wire.StateMsg(
            run=self.spec.run_id,
            sender=self.spec.uav,
            tick=t,
            epoch=self.prog.epoch,
            state=np.ascontiguousarray(own, dtype=np.float64),
            action=np.ascontiguousarray(self.prev_actions[:, self.e]),
            obs=self.own_arrival_obs,
        )
        data = self._publish(self._own_state_key, msg, echo=False)  # we would drop our own echo
        self._sent[t] = data
        self._sent.pop(t - 2, None)
        self._published_tick = t

    def _tick(self, t: int, got: dict) -> None:
        """Tick ``t`` once every member's state message of it is here: the order of a tick.

        No gradient step is pending here: a tick runs only after our state message of it went
        out, and the step pending then was taken right after it (or by _begin_epoch).
        """
        if self._t_first is None:
            self._t_first = self.clock()
        self.ticks_run += 1
        self._states.pop(t, None)
        sizes = self._sizes.pop(t, {})
        first = t == self._epoch_start_tick
        now, actions, peer_arrival = self._joint_truth(got, first)  # S(t) and A(t-1) that led to it
        judgement, ended, any_ended = None, self._no_end, False
        if not first:  # the referee, then the episodes it ended
            judgement = self.stepper.judge(self.prev_world, now, actions, self.team_links.cut_off(t, now))
            now = judgement.world
            ended, any_ended = self.stepper.ended(judgement)
            self.tally.add(judgement)
            if any_ended:
                self._close_episodes(t, judgement, ended)
        self._learn_from(self.transitions.take(peer_arrival, self.active))  # tick t-2's, complete now
        # What we see of the others, before and after the resets of ended worlds.
        self.tracker.record(
            t, now.ent, list(got), [sizes.get(j, 0) for j in got], started=self._all_w if first else self._no_end
        )
        arrival_view, age = self._view(t, now)
        arrival_obs = self.stepper.observe(arrival_view, age)
        next_state = self._global_state(now, arrival_view) if self.learning else None
        if any_ended:
            now = self._reset_worlds(t, now, ended)
            view_world, age = self._view(t, now)
            obs, state_now = self.stepper.observe(view_world, age), None
        else:  # nothing reset: the view, and so the observation and the state, are the ones above
            view_world, obs, state_now = arrival_view, arrival_obs, next_state
        self.fed.adopt_due(t)
        decide = self.decisions.due(now.t)  # the worlds that decide now (None: all, k = 1)
        act = self.decisions.act(decide, lambda: self._act(obs, view_world, decide))
        if self.learning:
            if not first:
                self.transitions.close(judgement, actions, arrival_obs, next_state, self.prev_world, decide)
            if state_now is None:
                state_now = self._global_state(now, view_world)
            self.transitions.open(obs, state_now, act, decide)
            self._update_due = self.spec.updates
            if not self.LEARN_AFTER_PUBLISH:
                self._learn_now()
        self.own_arrival_obs = arrival_obs
        ent = self.stepper.step_own(now, act, judged=not first and not any_ended)  # our rows only
        self.prev_world = now
        self.prev_actions = np.zeros_like(actions)
        self.prev_actions[:, self.e] = act
        if callable(ent):  # debug: stepped with the other agents' rows when first read (`world`)
            self._world, self._world_later = None, (now, ent)
        else:
            self.world = _with(now, ent=ent)
        self.fed.round(t, self.prog)
        self._end_tick(t)

    def _joint_truth(self, got: dict, first: bool):
        """The World of the joint truth S(t) (the peers' rows from their messages), the joint
        action A(t-1) that led there, and every member's arrival observation of t-1."""
        W = self.spec.worlds
        ent = self.world.ent.copy()
        actions = self.prev_actions
        peer_arrival = {self.e: self.own_arrival_obs}
        for j, m in got.items():
            r = self._row_of[j]
            if r is not None:  # one row: the [W, D] state as it is
                ent[:, r] = m.state
            else:
                ent[:, self.rows_of[j]] = m.state.reshape(W, len(self.rows_of[j]), -1)
            actions[:, j] = m.action
            peer_arrival[j] = m.obs
        if first:
            return _with(self.world, ent=ent), actions, peer_arrival
        now = _with(self.world, ent=ent, t=self.prev_world.t + 1)
        return now, actions, peer_arrival

    def _view(self, t: int, now):
        """The World this UAV sees at ``t`` (``now`` itself when the view is the truth, bit for
        bit: perfect links, so the geometry the referee worked out serves the observation
        too), and each entity's age."""
        view, age = self.tracker.view(t, now.ent, self.episode_start)
        return (now if view.tobytes() == now.ent.tobytes() else _with(now, ent=view)), age

    def _reset_worlds(self, t: int, now, ended: np.ndarray):
        """``now`` with the ended worlds at their next episodes (the same seed rule everywhere)."""
        idx = np.nonzero(ended)[0]
        now = self.stepper.reset(self.spec.seed, now, idx, self.prog.next_episode[idx], self.active, self._members_only)
        self.episode_index[idx] = self.prog.next_episode[idx]
        self.prog.next_episode[idx] += 1
        self.episode_start[idx] = t
        self.tally.clear(ended)
        self.tracker.record(t, now.ent, [], [], started=ended)
        return now

    def _end_tick(self, t: int) -> None:
        done = (self.spec.episodes_budget and self.prog.e_done >= self.spec.episodes_budget) or (
            self.spec.max_ticks and t + 1 >= self.spec.max_ticks
        )
        self.prog.tick = t + 1
        if done:
            self._finish("completed")

    def _global_state(self, truth, view_world) -> np.ndarray:
        """The critic's input: the joint truth (CTDE, default) or this UAV's view."""
        return self.stepper.global_state(view_world if self.spec.critic_input == "view" else truth)

    def _act(self, obs: np.ndarray, view_world, decide=None) -> np.ndarray:
        """Actions in every world; ``decide``: the worlds whose are used (None: all), where a
        learner's exploration noise advances."""
        if self.learner is not None:
            explore = self.spec.explore and self.spec.learn
            kw = {} if decide is None else {"decide": decide}
            a = self.share.act(self, obs, explore, **kw) if self.share is not None else None
            if a is None:
                a = self.learner.act(obs, explore=explore, stream=self.e, **kw)
            return np.asarray(a, dtype=np.float32)
        if self.policy is not None:
            return np.asarray(self.policy(obs), dtype=np.float32)
        return self.stepper.scripted(view_world, self.rng)

    def _learn_from(self, transition) -> None:
        if transition is not None and self.learning:
            self.learner.observe(transition)

    def _close_episodes(self, t: int, j_, ended: np.ndarray) -> None:
        if not ended.any():
            return
        before = self.prog.e_done
        self.prog.e_done += int(ended.sum())
        self._take_snapshot(before)
        learner = self._learner_summary(t, before)
        if self.spec.uav != self.reporter:
            if learner is not None:  # a learner's summary without rows
                self._publish(
                    keys.episodes(self.spec.run_id, self.spec.uav),
                    wire.EpisodeReport(run=self.spec.run_id, sender=self.spec.uav, rows=[], learner=learner),
                )
            return
        rows = []
        learners = [j for j in self.sc.learning if self.active[j] and self.ents[j] not in self.spec.opponents]
        for w in np.nonzero(ended)[0]:
            row = {
                "world": int(w),
                "episode": int(self.episode_index[w]),
                "status": "done",
                "end_tick": t,
                "length": int(self.tally.lengths[w]),
                "terminated": bool(j_.terminated[w]),
                "truncated": bool(j_.truncated[w]),
                "mean_return": float(np.mean(self.tally.returns[w, learners])) if learners else 0.0,
            }
            for k in self.sc.outcome_keys:
                row[k] = self.tally.outcome(j_, k, w)
            for j in self.sc.learning:
                row[f"return_{self.ents[j]}"] = float(self.tally.returns[w, j])
            rows.append(row)
        self._publish(
            keys.episodes(self.spec.run_id, self.spec.uav),
            wire.EpisodeReport(run=self.spec.run_id, sender=self.spec.uav, rows=rows, learner=learner),
        )

    def _take_snapshot(self, before: int) -> None:
        """A copy of the learner as it is now (a pending gradient step stays pending, so
        what is learned does not change), once per multiple of ``snapshot_every`` passed."""
        every = self.spec.snapshot_every
        if self.snapshot is None or not every or not self.learning:
            return
        mark = self.prog.e_done // every
        if mark > before // every:
            self.snapshot(self.learner, mark * every)

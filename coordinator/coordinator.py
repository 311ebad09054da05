"""The coordinator: membership, the run's schedule and stop, federation rounds, the run directory.

It never steps UAV dynamics and is not part of the per-tick barrier: the UAVs referee
themselves (every process runs the same ``judge`` on the same joint truth). The coordinator
starts and restarts epochs (fresh episodes for every world after a membership change),
aggregates the federation rounds, and writes what the UAVs report. Like the agent, it is a
non-blocking state machine (:meth:`Coordinator.step`) so the debug mode can drive it in the
same thread as the swarm.

Everything written to ``episodes.csv`` and ``rounds.csv`` is a simulation fact decided in
simulated time (fault decisions included), so ``fedmarl run`` and ``fedmarl debug`` write the
same bytes; wall-clock figures go to ``events.jsonl`` and ``summary.json``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from fedmarl.coordinator.federation import FederationServer, RoundState
from fedmarl.coordinator.runfiles import EPISODE_KEY
from fedmarl.sim.core import success_outcome

from fedmarl import keys, strategies, wire
from fedmarl.mailbox import Mailbox
from fedmarl.screen import Screen, episode_row_problem

POLL_S = 0.2  # how often start / resume handshakes are repeated (wall seconds)
JOIN_WAIT_S = 5.0  # how long a restart waits for a UAV that is back (token seen) but not ready yet
EMPTY_WAIT_S = 3.0  # how long a swarm with every member gone waits for one to come back before it fails

ROUND_KEY = ("group", "round")
LEARNER_CSV = "learner.csv"  # the learners' summaries: one row per (UAV, world-episodes, statistic)
LEARNER_KEY = ("uav", "episodes", "stat")
EPISODES_AHEAD = 8  # how many episodes per world a member's counters may be past the rows held
ROUNDS_AHEAD = 64  # how far past the rounds it has seen an update's round may be (a bound on what is held)


@dataclass
class CoordinatorSpec:
    run_id: str
    expected: list[str]  # every entity that has a process
    groups: dict[str, list[str]]  # federation group -> member UAVs
    worlds: int
    episodes_budget: int
    dt: float
    strategy: str
    strategy_kwargs: dict
    quorum: float
    deadline_s: float
    checkpoint_every: int
    start_timeout_s: float = 120.0  # generous: on a loaded machine a UAV process can take a minute to import torch
    success: Callable[[dict], float] | None = None
    """Whether an episode row is a success: the scenario's ``episode_success`` (``None``: its
    ``success`` column, the ``fedmarl.sim.core.Scenario`` default)."""
    fed: object | None = None
    """The ``[fed]`` config (``fedmarl.config.FedConfig``): its update screen (``max_update_norm``,
    ``update_norm``, ``norm_action``); ``None``: no norm bound."""
    learners: tuple[str, ...] = ()
    """The UAVs whose learner summaries (``EpisodeReport.learner``) are taken: the learning ones."""


class Coordinator:
    """Drives one run. ``step()`` returns False when it has nothing to do until messages arrive."""

    GATHER, STARTING, RUNNING, PAUSING, FINISHING, DONE = (
        "gather",
        "starting",
        "running",
        "pausing",
        "finishing",
        "done",
    )

    def __init__(
        self,
        spec: CoordinatorSpec,
        bus,
        rundir,
        fault_model=None,
        resume: dict | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_progress: Callable[[dict], None] | None = None,
        loggers=None,
    ):
        self.spec = spec
        self.loggers = loggers  # fedmarl.coordinator.loggers.Loggers, or None: the CSV files only
        self.bus = bus
        self.rd = rundir
        self.faults = fault_model
        self.clock = clock
        self.on_progress = on_progress
        self.success = spec.success or success_outcome
        # Not the per-tick state traffic: a coordinator never reads it, so it is never sent here.
        # Only the keys of the run's processes (one subscriber each): a flood on any other key is
        # dropped by Zenoh before it reaches this process's queue.
        # The screen decodes and admits what comes in: this run's, from whom its key names, in the protocol.
        self.mailbox = Mailbox(
            bus,
            spec.run_id,
            keys.COORDINATOR,
            [keys.episodes(spec.run_id, u) for u in spec.expected]
            + [keys.fed_up(spec.run_id, g, u) for g, us in spec.groups.items() for u in us]
            + [keys.ctl_from(spec.run_id, u) for u in spec.expected],
            Screen(spec.run_id, keys.COORDINATOR, spec.expected, spec.worlds),
        ).open()
        self.screen = self.mailbox.screen
        self._refusals_told: dict[str, int] = {}
        self.screen_counts: Counter = Counter()  # updates capped, clipped, rejected by the screen
        self.alive: set[str] = set()
        self.phase = self.GATHER
        self.members: list[str] = []
        self.epoch = -1
        self.t0 = clock()
        self._last_poll = -1e9
        self._acks: dict[str, wire.Ready | wire.Halted] = {}
        self._started: set[str] = set()
        self._done: dict[str, dict] = {}  # member -> its Done record's data (or {"status": "lost"})
        self.rounds: dict[tuple[str, int], RoundState] = {}
        self._checkpointed: dict[str, tuple] = {}  # group -> (key, server counters) last saved
        self.stop_reason: str | None = None
        self.fail_reason: str | None = None
        self._paused_at: float | None = None  # wall time the swarm was paused (until the next epoch)
        self._paused_members: list[str] = []
        self.status = "running"
        W = spec.worlds
        # What the rows on disk say: the next episode index per world and episodes done.
        self.next_episode = np.zeros(W, dtype=np.int64)
        self.e_done = 0
        self.successes: list[float] = []
        self.returns: list[float] = []
        self.rounds_done = 0
        self.next_round = 1
        self.last_tick = 0
        self.start_tick = 0
        # The federation: every group's global model and server state (restored with the rows).
        self.fed = FederationServer.for_spec(spec, fault_model)
        self._last_summary: dict[str, int] = {}  # UAV -> the world-episodes of its latest learner summary
        self._summary_seen: dict[str, int] = {}  # UAV -> the most world-episodes of any summary that came
        self._restore(resume)
        self._e_done_start = self.e_done
        self.fed.start_tick = self.start_tick
        self.rd.event("start", members_expected=spec.expected, resume=resume is not None)

    @property
    def globals(self) -> dict[str, tuple[int, dict]]:
        """group -> (its round in sync, its version in async / buffered; the global model)."""
        return self.fed.globals

    @property
    def server_state(self) -> dict[str, dict]:
        """group -> FedAvgM's velocity."""
        return self.fed.server_state

    # ------------------------------------------------------------------ resume
    def _restore(self, resume: dict | None) -> None:
        """Continue from what the run directory holds: rows on disk decide the counters."""
        for row in self.rd.read_csv("episodes.csv"):
            w, k = int(row["world"]), int(row["episode"])
            self.next_episode[w] = max(self.next_episode[w], k + 1)
            if row["status"] == "done":
                self.e_done += 1
                self.successes.append(self.success(row))
                self.returns.append(float(row["mean_return"]))
                self.last_tick = max(self.last_tick, int(row["end_tick"]))
        for row in self.rd.read_csv(LEARNER_CSV):
            u, e = row["uav"], int(row["episodes"])
            self._last_summary[u] = max(self._last_summary.get(u, -1), e)
        old = self.rd.read_csv("rounds.csv")
        for row in old:
            self.next_round = max(self.next_round, int(row["round"]) + 1)
            self.rounds_done += 1
        # A run directory from before the update screen (or the federation modes) keeps its
        # columns (a resume appends to it).
        self._screen_columns = not old or "screened" in old[0]
        self._mode_columns = not old or "version" in old[0]
        if resume:
            self.start_tick = int(resume.get("tick", self.last_tick + 1))
            server = resume.get("server", {})
            for g, (rnd, params) in resume.get("globals", {}).items():
                arrays, meta = server.get(g, (None, None))
                self.fed.restore(g, rnd, params, arrays, meta)
        elif self.e_done or self.rounds_done:
            self.start_tick = self.last_tick + 1

    # ------------------------------------------------------------------ plumbing
    def _tell(self, record: wire.ControlRecord) -> None:
        self.bus.publish(
            keys.ctl(self.spec.run_id, keys.COORDINATOR, record.KIND),
            wire.encode(wire.Control.of(self.spec.run_id, keys.COORDINATOR, record)),
        )

    def request_stop(self, reason: str = "interrupted") -> None:
        """Ask the swarm to stop at its next tick (Ctrl-C); the run directory stays resumable."""
        if self.phase in (self.FINISHING, self.DONE):
            return
        self.stop_reason = reason
        self.status = "stopped"
        self._tell(wire.Stop(reason=reason))
        self.rd.event("stop", reason=reason)
        self._enter_finishing()

    def _enter_finishing(self) -> None:
        self.phase = self.FINISHING
        self._finish_deadline = self.clock() + 30.0

    def wait(self, timeout: float) -> None:
        """Block until a message arrives or ``timeout`` passes (the process loop's idle wait)."""
        self.mailbox.wait(timeout)

    def _drain(self) -> bool:
        refused, busy = self.mailbox.dropped, False
        for _, msg in self.mailbox.messages():
            busy = True
            if isinstance(msg, wire.EpisodeReport):
                if msg.rows:
                    self._on_episodes(msg.rows)
                if msg.learner is not None:
                    self._on_learner(msg.sender, msg.learner)
            elif isinstance(msg, wire.LocalUpdate):
                self._on_update(msg)
            elif isinstance(msg, wire.Control):
                self._on_control(msg.sender, msg.record())
            self._tell_refusals()
        busy |= self.mailbox.dropped != refused  # a refused message was work too
        self._tell_refusals()
        for name, is_alive in self.mailbox.liveliness():
            busy = True
            if name == keys.COORDINATOR:
                continue
            if is_alive:
                self.alive.add(name)
                self.rd.event("join", uav=name)
                if self.phase == self.RUNNING and name in self.spec.expected and name not in self.members:
                    self.rd.event("rejoin", uav=name, tick=self.last_tick)
                    self._pause(f"rejoin {name}")
            else:
                self.alive.discard(name)
                # when (wall time, and the newest tick the rows hold) and in which phase
                self.rd.event("loss", uav=name, tick=self.last_tick, phase=self.phase, member=name in self.members)
                if name in self.members and self.phase in (self.RUNNING, self.PAUSING, self.STARTING):
                    self._pause(f"lost {name}")
                elif self.phase == self.FINISHING and name not in self._done:
                    self._done[name] = {"status": "lost"}
        return busy

    def _tell_refusals(self) -> None:
        """An event at the 1st, 10th, 100th, ... refusal of each reason: every refusal is
        visible, and a flood of them does not flood events.jsonl."""
        for reason, n in self.screen.drops.items():
            told = self._refusals_told.get(reason, 0)
            if n > told and (told == 0 or n >= 10 * told):
                self._refusals_told[reason] = n
                self.rd.event("refused", reason=reason, count=n, last=self.screen.last_reason)

    # ------------------------------------------------------------------ control
    def _on_control(self, sender: str, rec: wire.ControlRecord) -> None:
        if isinstance(rec, (wire.Ready, wire.Halted)):
            why = self._ack_problem(rec)
            if why is not None:
                self.screen.drop("protocol", f"{rec.KIND} of {sender}: {why}")
                return
            self._acks[sender] = rec
        elif isinstance(rec, wire.Started) and rec.epoch == self.epoch:
            self._started.add(sender)
        elif isinstance(rec, wire.Done):
            self._done[sender] = rec.to_data()
            if self.phase == self.RUNNING and rec.status == "completed":
                self._enter_finishing()

    def _ack_problem(self, ack: wire.Ready | wire.Halted) -> str | None:
        """Why an ack's counters cannot be where a member stands (the next epoch starts from
        their maximum), or ``None``. A member is at most a few episodes per world past the rows
        the coordinator holds (those of the last ticks may still be on their way), and its
        rounds no further than the coordinator's window."""
        nxt = np.asarray(ack.next_episode, dtype=np.int64)
        ahead = EPISODES_AHEAD * self.spec.worlds
        if (nxt > self.next_episode + EPISODES_AHEAD).any():
            return f"next_episode {nxt.tolist()} beyond {(self.next_episode + EPISODES_AHEAD).tolist()}"
        if ack.e_done > self.e_done + ahead:
            return f"e_done {ack.e_done} beyond {self.e_done + ahead}"
        if ack.next_round > self.next_round + ROUNDS_AHEAD:
            return f"next_round {ack.next_round} beyond {self.next_round + ROUNDS_AHEAD}"
        return None

    def _pause(self, reason: str) -> None:
        if self._paused_at is None:  # the first pause of this gap between epochs
            self._paused_at, self._paused_members = self.clock(), list(self.members)
        self.members = [m for m in self.members if m in self.alive]
        self.phase = self.PAUSING
        self._acks = {}
        self._pause_t: float | None = None  # set on the first PAUSING step (its clock)
        self._tell(wire.Pause(reason=reason))
        self.rd.event("pause", reason=reason)
        self._last_poll = -1e9

    def _begin(self, members: list[str], counters: dict) -> None:
        self.epoch += 1
        self.members = sorted(members)
        tick = int(counters["tick"])
        nxt = np.asarray(counters["next_episode"], dtype=np.int64)
        # Episodes that were in flight when the swarm halted are recorded, not lost.
        aborted = self._write_aborted(nxt)
        self.next_episode = np.maximum(self.next_episode, nxt)
        g = {grp: rnd for grp, (rnd, _) in self.globals.items()}
        for grp, (rnd, params) in self.globals.items():
            # (async / buffered: the latest version, marked as such by time_s = -1)
            self.bus.publish(
                keys.fed_global(self.spec.run_id, grp),
                wire.encode(
                    wire.GlobalModel(
                        run=self.spec.run_id,
                        sender="coordinator",
                        group=grp,
                        round=rnd,
                        params=params,
                        participants=[],
                        version=rnd if self.fed.mode != "sync" else -1,
                    )
                ),
            )
        self._start_msg = wire.Start(
            epoch=self.epoch,
            members=self.members,
            tick=tick,
            e_done=int(counters["e_done"]),
            next_round=int(counters["next_round"]),
            next_episode=self.next_episode.tolist(),
            global_round=next(iter(g.values())) if g else None,
        )
        self._started: set[str] = set()
        self.phase = self.STARTING
        self._last_poll = -1e9
        gap = {}
        if self._paused_at is not None:  # what the halt cost: who left or came back, how long, what was lost
            before = set(self._paused_members)
            gap = {
                "left": sorted(before - set(self.members)),
                "joined": sorted(set(self.members) - before),
                "paused_s": round(self.clock() - self._paused_at, 6),
                "aborted": len(aborted),
                "aborted_episodes": [[r["world"], r["episode"]] for r in aborted],
            }
            self._paused_at = None
        self.rd.event("epoch", epoch=self.epoch, members=self.members, tick=tick, **gap)

    def _write_aborted(self, nxt: np.ndarray) -> list[dict]:
        rows = []
        for w in range(self.spec.worlds):
            for k in range(int(self.next_episode[w]), int(nxt[w])):
                rows.append({"world": w, "episode": k, "status": "aborted"})
        if rows:
            self.rd.append_csv("episodes.csv", rows, key=EPISODE_KEY)
        return rows

    # ------------------------------------------------------------------ episodes and rounds
    def _on_episodes(self, rows: list[dict]) -> None:
        cols = self.rd.episode_columns
        for row in rows:
            why = episode_row_problem(row, cols, self.next_episode)
            if why is not None:
                self.screen.drop("row", why)
                continue
            if not self.rd.append_csv("episodes.csv", [row], key=EPISODE_KEY):
                continue  # a repeat
            w, k = int(row["world"]), int(row["episode"])
            self.next_episode[w] = max(self.next_episode[w], k + 1)
            if row.get("status") == "done":
                self.e_done += 1
                self.successes.append(self.success(row))
                self.returns.append(float(row["mean_return"]))
                self.last_tick = max(self.last_tick, int(row["end_tick"]))
                if self.loggers:
                    self._log_episode(row)
        self._progress()

    def _log_episode(self, row: dict) -> None:
        """One done row's numbers, at step = the world-episodes it completes, and the moving
        averages the progress line shows."""
        skip = {"world", "episode", "status", "end_tick", "mean_return"}
        scalars = {k: v for k, v in row.items() if k not in skip}  # length, ends, outcomes, returns
        scalars["return"] = row["mean_return"]
        scalars["success"] = self.successes[-1]  # the scenario's (dogfight: a blue win)
        scalars["success_ma100"] = float(np.mean(self.successes[-100:]))
        scalars["return_ma100"] = float(np.mean(self.returns[-100:]))
        self.loggers.log_scalars(self.e_done, scalars, "episode")

    def _on_learner(self, sender: str, summary: dict) -> None:
        """A learning UAV's learner summary: into learner.csv and the loggers. Only from a
        learning UAV, at world-episodes past its last and within reach of the rows held."""
        e = int(summary["episodes"])
        if sender not in self.spec.learners:
            self.screen.drop("learner", f"a learner summary from {sender}, which has no learner")
            return
        # (arrived, taken or not: the finish waits for no later one)
        self._summary_seen[sender] = max(self._summary_seen.get(sender, -1), e)
        if e <= self._last_summary.get(sender, -1) or e > self.e_done + EPISODES_AHEAD * self.spec.worlds:
            self.screen.drop("learner", f"summary of {sender} at {e} world-episodes (rows hold {self.e_done})")
            return
        self._last_summary[sender] = e
        head = {"uav": sender, "episodes": e, "tick": summary["tick"], "updates": summary["updates"]}
        rows = [{**head, "stat": k, "value": v} for k, v in summary["values"].items()]
        if rows:
            self.rd.append_csv(LEARNER_CSV, rows, key=LEARNER_KEY)
        if self.loggers:
            self.loggers.log_scalars(e, {"updates": summary["updates"], **summary["values"]}, f"learner/{sender}")

    def _on_update(self, msg) -> None:
        if msg.sender not in self.spec.groups.get(msg.group, ()):
            self.screen.drop("member", f"{msg.sender} is not in group {msg.group!r}")
            return
        if not self.next_round - ROUNDS_AHEAD <= msg.round <= self.next_round + ROUNDS_AHEAD or msg.round < 1:
            self.screen.drop("round", f"round {msg.round} from {msg.sender}; next is {self.next_round}")
            return
        latest = self.globals[msg.group][0] if msg.group in self.globals else -1
        # It cannot start from a model not made yet: in sync a member adopts a round's model only
        # after its round; in async a version counts the folds, not the member's rounds.
        if (self.fed.mode == "sync" and msg.base_round >= msg.round) or msg.base_round > latest:
            self.screen.drop(
                "base_round",
                f"update of {msg.sender} for round {msg.round} claims to start from "
                f"round {msg.base_round}; the latest global model is round {latest}",
            )
            return
        key = (msg.group, int(msg.round))
        rs = self.rounds.get(key)
        if rs is None:
            if len(self.rounds) >= 4 * ROUNDS_AHEAD * max(len(self.spec.groups), 1):
                self.screen.drop("round", f"too many open rounds (round {msg.round} from {msg.sender})")
                return
            rs = self.rounds[key] = RoundState(msg.group, int(msg.round))
        if msg.sender in rs.updates:
            self.screen.drop("conflict", f"a second update of {msg.sender} for round {msg.round}")
            return  # the first stays
        rs.tick = int(msg.tick)
        rs.updates[msg.sender] = msg

    def _try_rounds(self) -> bool:
        busy = False
        for key in sorted(self.rounds):
            rs = self.rounds[key]
            members = [m for m in self.spec.groups.get(rs.group, []) if m in self.members]
            if not members or any(m not in rs.updates for m in members):
                continue
            self._aggregate(rs, members)
            del self.rounds[key]
            busy = True
        return busy

    def _aggregate(self, rs: RoundState, members: list[str]) -> None:
        """Close a complete round (the federation server decides it in simulated time), publish
        its result, write its row, its screen entries and its checkpoint."""
        before = self.globals.get(rs.group) if self.loggers else None
        out = self.fed.close(rs, members)
        self.bus.publish(
            keys.fed_global(self.spec.run_id, rs.group),
            wire.encode(
                wire.GlobalModel(
                    run=self.spec.run_id,
                    sender="coordinator",
                    group=rs.group,
                    round=rs.round,
                    params=out.params,
                    participants=out.participants,
                    version=out.version,
                    time_s=out.time_s,
                )
            ),
        )
        row = dict(out.row)
        screened = out.screened
        if self._screen_columns:
            row.update(
                capped=sum(1 for s in screened if s[1] == "cap"),
                clipped=sum(1 for s in screened if s[1] == "clip"),
                screened=" ".join(f"{m}:{what}" for m, what, _ in sorted(screened)),
            )
        if not self._mode_columns:
            for k in ("mode", "version", "stale", "staleness", "retried", "recovered", "partial"):
                row.pop(k)
        self.rd.append_csv("rounds.csv", [row], key=ROUND_KEY)
        for m, what, detail in sorted(screened):
            self.screen_counts[what] += 1
            self.rd.event("screened", group=rs.group, round=rs.round, uav=m, action=what, detail=detail)
        self.rounds_done += 1
        self.next_round = max(self.next_round, rs.round + 1)
        if self.loggers:
            self._log_round(rs, out, row, before)
        if out.new_model and self.spec.checkpoint_every and rs.round % self.spec.checkpoint_every == 0:
            self._checkpoint(rs.group)
        self._progress()

    def _log_round(self, rs: RoundState, out, row: dict, before) -> None:
        """A round's counts (rounds.csv's numbers, the screen's caps and clips), how far each
        update and the new global model moved from the global before it (L2, over the averaged
        tensors), and the coordinator's refusals so far by reason."""
        scalars = {k: v for k, v in row.items() if isinstance(v, (int, float)) and k not in ("round", "tick")}
        taus = [int(x.rsplit(":", 1)[1]) for x in str(row.get("staleness", "")).split()]
        if taus:
            scalars["staleness_mean"] = float(np.mean(taus))
        if before is not None:
            ref = before[1]
            norms = [
                strategies.update_distance(u.params, ref) for u in rs.updates.values() if set(ref) <= set(u.params)
            ]
            if norms:
                scalars["update_norm_mean"] = float(np.mean(norms))
                scalars["update_norm_max"] = float(np.max(norms))
            if out.new_model and set(ref) <= set(out.params):
                scalars["global_step_norm"] = strategies.update_distance(out.params, ref)
        self.loggers.log_scalars(rs.round, scalars, f"round/{rs.group}")
        if self.screen.drops:
            self.loggers.log_scalars(self.e_done, dict(self.screen.drops), "refused")

    def _log_end(self, comm: list[dict]) -> None:
        """At the end: each link's counters (comm.csv's numbers) and every refusal by reason."""
        for r in comm:
            group = f"link/{r.get('class', 'link')}/{r.get('src', '?')}_to_{r.get('dst', '?')}"
            nums = {k: v for k, v in r.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
            self.loggers.log_scalars(self.e_done, nums, group)
        self.loggers.log_scalars(self.e_done, dict(self.screen.drops), "refused")
        for m, d in sorted(self._done.items()):
            if d.get("dropped"):
                self.loggers.log_scalars(self.e_done, d["dropped"], f"refused/{m}")

    def _checkpoint(self, group: str) -> None:
        """The group's global model and server state, unless this one is on disk already."""
        key, params = self.globals[group]
        arrays, meta = self.fed.state_of(group)
        if self._checkpointed.get(group) == (key, meta):
            return
        path = self.rd.save_checkpoint(key, group, params, server=arrays, server_meta=meta)
        self._checkpointed[group] = (key, meta)
        self.rd.event("checkpoint", group=group, round=key, path=str(path))

    def _progress(self) -> None:
        if self.on_progress is not None:
            self.on_progress(self.progress())

    def progress(self) -> dict:
        recent = self.successes[-100:]
        return {
            "episodes": self.e_done,
            "episodes_this_session": self.e_done - self._e_done_start,
            "budget": self.spec.episodes_budget,
            "success_rate": float(np.mean(recent)) if recent else 0.0,
            "mean_return": float(np.mean(self.returns[-100:])) if self.returns else 0.0,
            "rounds": self.rounds_done,
            "tick": self.last_tick,
            "members": len(self.members),
            "ticks_this_session": max(self.last_tick - self.start_tick + 1, 0),
            "wall_s": self.clock() - self.t0,
            "phase": self.phase,
            "refused": self.screen.dropped,
            "clipped": self.screen_counts["clip"] + self.screen_counts["cap"],
            "rejected": self.screen_counts["reject"],
        }

    # ------------------------------------------------------------------ the loop
    def serve(
        self,
        stop_check: Callable[[], bool] | None = None,
        each_pass: Callable[[bool], bool] | None = None,
        idle: Callable[[], None] | None = None,
    ) -> None:
        """Step until done: the one drive loop of `fedmarl debug`, `run` and `coordinator`.

        Each pass asks once for an orderly stop when ``stop_check()`` says so (Ctrl-C), steps the
        coordinator, then calls ``each_pass(busy) -> busy`` (the debug scheduler steps its agents
        there, the launcher watches its children; either may close the run); a pass in which
        nothing progressed ends in ``idle()`` (default: wait up to 50 ms for a message).
        """
        idle = idle or (lambda: self.wait(0.05))
        stopping = False
        while self.phase != self.DONE:
            if stop_check is not None and not stopping and stop_check():
                stopping = True
                self.request_stop("interrupted")
            busy = self.step()
            if each_pass is not None:
                busy = each_pass(busy)
            if not busy and self.phase != self.DONE:
                idle()

    def step(self) -> bool:
        busy = self._drain()
        now = self.clock()
        if self.phase == self.GATHER:
            if now - self._last_poll > POLL_S:
                self._tell(wire.Poll())
                self._last_poll = now
            ready = [m for m in self.spec.expected if m in self._acks]
            if len(ready) == len(self.spec.expected):
                self._begin(
                    ready,
                    {
                        "tick": self.start_tick,
                        "next_episode": self.next_episode.tolist(),
                        "e_done": self.e_done,
                        "next_round": self.next_round,
                    },
                )
                busy = True
            elif now - self.t0 > self.spec.start_timeout_s:
                missing = [m for m in self.spec.expected if m not in self._acks]
                raise TimeoutError(f"agents never came up: {', '.join(missing)}")
        elif self.phase == self.STARTING:
            if now - self._last_poll > POLL_S:
                self._tell(self._start_msg)
                self._last_poll = now
            if all(m in self._started for m in self.members):
                self.phase = self.RUNNING
                busy = True
        elif self.phase == self.PAUSING:
            if now - self._last_poll > POLL_S:
                self._tell(wire.Poll())
                self._last_poll = now
            if self._pause_t is None:
                self._pause_t = now
            here = [m for m in self.members if m in self._acks]
            back = [m for m in self.spec.expected if m in self.alive and m not in self.members]
            joiners = [m for m in back if m in self._acks]
            # A UAV that is back is waited for (briefly), so the next epoch includes it.
            joiners_ready = len(joiners) == len(back) or now - self._pause_t > JOIN_WAIT_S
            if not self.members and joiners and joiners_ready:
                pass  # every member was lost and some are back (their links flapped): start with them
            elif not self.members:
                # Every member gone: wait a little for one to come back before the run fails
                # (a flood or a stalled host can expire every link's lease at once).
                if now - self._pause_t > (JOIN_WAIT_S if back else EMPTY_WAIT_S):
                    self.status = "failed"
                    self.fail_reason = "every UAV is gone: " + ", ".join(self.spec.expected)
                    self.rd.event("failed", reason="every UAV is gone")
                    self._close()
                return busy
            if len(here) == len(self.members) and joiners_ready:
                acks = [self._acks[m] for m in here + joiners]
                counters = {
                    "tick": max(a.tick for a in acks) + 1,
                    "next_episode": np.max([a.next_episode for a in acks], axis=0).tolist(),
                    "e_done": max(a.e_done for a in acks),
                    "next_round": max(a.next_round for a in acks),
                }
                self.e_done = max(self.e_done, counters["e_done"])
                self._begin(self.members + joiners, counters)
                busy = True
        elif self.phase == self.RUNNING:
            busy |= self._try_rounds()
        elif self.phase == self.FINISHING:
            busy |= self._try_rounds()
            if (all(m in self._done for m in self.members) and self._rows_in()) or now > self._finish_deadline:
                self._close()
                busy = True
        return busy

    def finished_status(self, member: str) -> str | None:
        """How ``member`` ended the run by its own Done record ("completed", ...), "lost" when
        it vanished during the finish, ``None`` when it was not there at the end."""
        d = self._done.get(member)
        return None if d is None else d.get("status")

    def _rows_in(self) -> bool:
        """Every episode the members counted as done has its row here: the reporter's last rows
        travel on another key than its Done record, and under load they can come after it;
        and every learner summary a member says it sent."""
        counted = [int(d["e_done"]) for d in self._done.values() if "e_done" in d]
        if counted and self.e_done < max(counted):
            return False
        # and so does each learner's last summary (another key again)
        return all(
            max(self._last_summary.get(m, -1), self._summary_seen.get(m, -1)) >= int(d["last_summary"])
            for m, d in self._done.items()
            if d.get("last_summary") is not None
        )

    def _close(self) -> None:
        if self.status == "running":
            self.status = "completed"
        for group in sorted(self.globals):  # the end's state, whatever run.checkpoint_every says
            self._checkpoint(group)
        comm = []
        for m in sorted(self._done):
            comm.extend(self._done[m].get("comm", []))
        if self.faults is not None:
            comm.extend(self.faults.counter_rows())  # the uplinks of the federation
        if comm:
            self.rd.write_csv("comm.csv", comm)
        if self.loggers:
            self._log_end(comm)
        nxt = [d["next_episode"] for d in self._done.values() if "next_episode" in d]
        if self.status == "stopped" and nxt:
            self._write_aborted(np.max(nxt, axis=0))
        ticks = [int(d["tick"]) for d in self._done.values() if "tick" in d]
        self.final_tick = max(ticks) if ticks else self.last_tick
        refused = {m: d["dropped"] for m, d in sorted(self._done.items()) if d.get("dropped")}
        if self.screen.drops or refused:
            self.rd.event("refusals", coordinator=dict(self.screen.drops), uavs=refused)
        self.phase = self.DONE
        self._tell(wire.Bye(status=self.status))  # the agents may close their sessions now
        self.rd.event("done", status=self.status)

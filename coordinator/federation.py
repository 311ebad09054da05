"""The coordinator's federation server: every group's global model, closed round by round.

A round of a group is complete (in wall time) once every member's update of it is in; what
happens to it is then decided in simulated time, from the update's send tick and the ``fed``
uplink's fault decisions, so ``run`` and ``debug`` write the same rows:

- ``sync``: the updates that arrive within ``fed.deadline_ms`` are aggregated by
  ``fed.strategy`` if they reach the quorum (or, with ``fed.partial``, whatever arrived); the
  members adopt the result at the round's tick + the deadline (``fedmarl.agents.federation_client``).
- ``async`` (FedAsync): the arrivals are folded one by one, in order of their simulated arrival
  time, each mixed in by ``fed.async_alpha`` × s(staleness); each fold is a new version. The
  round's result carries the last version and when it was made (its last arrival); a member
  adopts it when the downlink delivers it.
- ``buffered`` (FedBuff): the arrivals' steps fill a buffer, applied every ``fed.buffer_size``
  arrivals whatever their round.

Rounds close in order, so arrivals are folded round by round: an update delayed past the next
round's sends is folded before that round's updates (its staleness counts the versions made
before it all the same). An update based on a version more than ``fed.max_staleness`` old is
rejected (``stale``). A lost update may be retransmitted (``fed.retries``), each try
``deadline_ms / 2`` after the last, through the same link.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from fedmarl import asynchronous, strategies
from fedmarl.config import FedConfig


@dataclass
class RoundState:
    """Updates of one federation round of one group, as they come in."""

    group: str
    round: int
    tick: int = -1
    updates: dict[str, object] = field(default_factory=dict)


def round_tick(rs: RoundState) -> int:
    """The tick of a round: the one most of its updates name (the members make a round at the
    same tick; one odd update cannot move the round's timing or the samples cap); ties: the
    earliest."""
    ticks = Counter(int(u.tick) for u in rs.updates.values())
    return min(ticks, key=lambda t: (-ticks[t], t)) if ticks else rs.tick


@dataclass
class Closed:
    """What closing a round decided: the rounds.csv row, the screen's entries, the result for
    the members (empty params: keep your own) and whether a new global model was made."""

    row: dict
    screened: list[tuple[str, str, str]]  # (member, action, detail)
    params: dict
    participants: list[str]
    version: int = -1  # async / buffered: the version the result carries
    time_s: float = -1.0  # async / buffered: the simulated time that version was made
    new_model: bool = False


@dataclass
class _Arrival:
    member: str
    time_s: float | None  # simulated arrival at the coordinator (None: every try lost)
    tries: int  # 1 = the first try arrived


class FederationServer:
    """The federation of one run (every group), as the coordinator feeds it complete rounds.

    Args:
        groups: group -> member UAVs.
        worlds: W (the samples cap: one transition per world per tick).
        dt: seconds per tick.
        strategy, strategy_kwargs, quorum, deadline_s: the sync round's rule.
        fed: the ``[fed]`` config (mode, staleness, screens, retries; ``None``: the defaults).
        faults: the run's ``FaultModel`` (its ``fed`` uplinks), or ``None`` for perfect links.
        start_tick: the first tick of this session (the samples cap's origin).
    """

    def __init__(
        self,
        groups: dict[str, list[str]],
        worlds: int,
        dt: float,
        strategy: str,
        strategy_kwargs: dict,
        quorum: float,
        deadline_s: float,
        fed: FedConfig | None,
        faults=None,
        start_tick: int = 0,
    ):
        self.groups, self.worlds, self.dt = groups, worlds, dt
        self.strategy, self.strategy_kwargs, self.quorum, self.deadline_s = (
            strategy,
            strategy_kwargs,
            quorum,
            deadline_s,
        )
        self.cfg = fed if fed is not None else FedConfig()
        self.faults = faults
        self.start_tick = start_tick
        self.globals: dict[str, tuple[int, dict]] = {}  # group -> (sync: round / else: version, params)
        self.versions: dict[str, int] = {}  # group -> global models made so far
        self.made_at: dict[str, float] = {}  # group -> simulated time of its latest version (async, buffered)
        self.server_state: dict[str, dict] = {}  # group -> FedAvgM velocity
        self.buffers: dict[str, asynchronous.StepBuffer] = {}  # group -> FedBuff's buffer
        self._history: dict[str, dict[int, dict]] = {}  # group -> recent versions (a buffered step's base)
        self._version_of_round: dict[str, dict[int, int]] = {}  # sync: group -> round -> version
        self._last_update_tick: dict[str, int] = {}  # member -> tick of its last update (the samples cap)

    @classmethod
    def for_spec(cls, spec, faults=None) -> FederationServer:
        """The server of a ``fedmarl.coordinator.coordinator.CoordinatorSpec``."""
        return cls(
            spec.groups,
            spec.worlds,
            spec.dt,
            spec.strategy,
            spec.strategy_kwargs,
            spec.quorum,
            spec.deadline_s,
            spec.fed,
            faults,
        )

    @property
    def mode(self) -> str:
        return self.cfg.mode

    # ------------------------------------------------------------------ shared steps
    def _uplink(self, m: str, rs: RoundState, send_time: float) -> _Arrival:
        """When member ``m``'s update reaches the coordinator (``time_s`` None: every try lost),
        and the tries made."""
        if self.faults is None:
            return _Arrival(m, send_time, 1)
        up = rs.updates[m]
        size = sum(a.nbytes for a in up.params.values())
        link = self.faults.link(m, "coordinator", "fed")
        k = self.cfg.retries + 1
        for attempt in range(k):
            t = send_time + attempt * self.deadline_s / 2
            # Without retries each round is one message (index = round, as before retries
            # existed); with them, each try is one of k consecutive indices of the round.
            d = link.send(rs.round if k == 1 else rs.round * k + attempt, t, size)
            if d.dropped is None and not d.corrupt:  # a corrupted update fails to decode: lost
                return _Arrival(m, t + d.delay_s, attempt + 1)
        return _Arrival(m, None, k)

    def _arrivals(self, rs: RoundState, members: list[str], send_time: float) -> tuple[list[_Arrival], dict]:
        """The updates of ``members`` that reached the coordinator (in member order), and the
        counts ``dropped`` (every try lost), ``retried`` (retransmissions) and ``recovered``."""
        got, counts = [], {"dropped": 0, "retried": 0, "recovered": 0}
        for m in sorted(members):
            a = self._uplink(m, rs, send_time)
            counts["retried"] += a.tries - 1
            if a.time_s is None:
                counts["dropped"] += 1
            else:
                counts["recovered"] += a.tries > 1
                got.append(a)
        return got, counts

    def _capped_weights(self, rs: RoundState) -> tuple[dict[str, float], list[tuple[str, str, str]]]:
        """Each update's FedAvg weight: its claimed ``samples``, capped at what the member could
        have learned from since its last update (one transition per world per tick), and
        the caps as ``(member, "cap", why)``."""
        weights, screened = {}, []
        for m in sorted(rs.updates):
            prev = self._last_update_tick.get(m, self.start_tick - 1)
            cap = self.worlds * max(rs.tick - prev, 0)
            claimed = int(rs.updates[m].samples)
            if claimed > cap:
                screened.append((m, "cap", f"samples {claimed} capped to {cap} (ticks {prev + 1}..{rs.tick})"))
            weights[m] = float(max(min(claimed, cap), 1))
            self._last_update_tick[m] = rs.tick
        return weights, screened

    def _screens(self, group: str, ups: list[strategies.Update], names: list[str], screened: list):
        """The norm and direction screens (``fed.max_update_norm``, ``fed.min_step_cosine``) on
        one round's updates: the kept ones, in order, and how many were left out."""
        prev = self.globals.get(group)
        cfg = self.cfg
        scr = strategies.screen_norms(
            ups, prev[1] if prev else None, cfg.max_update_norm, norm=cfg.update_norm, action=cfg.norm_action
        )
        screened += [(names[i], "reject", why) for i, why in scr.rejected]
        screened += [(names[i], "clip", f"distance {d:.4g} clipped to {scr.bound:.4g}") for i, d in scr.clipped]
        direction = strategies.screen_directions(scr.updates, prev[1] if prev else None, cfg.min_step_cosine)
        screened += [(names[scr.kept[i]], "reject", why) for i, why in direction.rejected]
        kept = [names[scr.kept[i]] for i in direction.kept]
        return direction.updates, kept, len(scr.rejected) + len(direction.rejected)

    def _staleness(self, group: str, base: int) -> int:
        """How many versions of ``group`` were made after the one an update started from
        (``base``: its ``base_round``; -1, none adopted yet, is version 0)."""
        return self.versions.get(group, 0) - max(base, 0)

    def close(self, rs: RoundState, members: list[str]) -> Closed:
        """Decide what round ``rs`` (complete: every one of ``members`` sent) does, in simulated time."""
        rs.tick = round_tick(rs)
        if self.mode == "sync":
            return self._close_sync(rs, members)
        return self._fold(rs, members)

    # ------------------------------------------------------------------ sync
    def _close_sync(self, rs: RoundState, members: list[str]) -> Closed:
        send_time = rs.tick * self.dt
        arrived, counts = self._arrivals(rs, members, send_time)
        accepted = [a.member for a in arrived if a.time_s - send_time <= self.deadline_s + 1e-12]
        late = len(arrived) - len(accepted)
        need = max(1, math.ceil(self.quorum * len(members) - 1e-9))
        partial = self.cfg.partial and 0 < len(accepted) < need
        params: dict = {}
        rejected = 0
        weights, screened = self._capped_weights(rs)
        stale = {
            m: self._staleness(rs.group, self._version_of_round.get(rs.group, {}).get(rs.updates[m].base_round, 0))
            for m in accepted
        }
        if len(accepted) >= need or partial:
            ups = [strategies.Update(params=dict(rs.updates[m].params), weight=weights[m], sender=m) for m in accepted]
            kept_ups, _, rejected = self._screens(rs.group, ups, accepted, screened)
            prev = self.globals.get(rs.group)
            result = strategies.aggregate(
                self.strategy,
                kept_ups,
                current=prev[1] if prev else None,
                state=self.server_state.get(rs.group),
                **self.strategy_kwargs,
            )
            params = result.params or {}
            rejected += len(result.rejected)
            if result.state is not None:
                self.server_state[rs.group] = result.state
            if params:
                self.globals[rs.group] = (rs.round, params)
                self.versions[rs.group] = self.versions.get(rs.group, 0) + 1
                self._version_of_round.setdefault(rs.group, {})[rs.round] = self.versions[rs.group]
        row = self._row(
            rs,
            members,
            accepted=len(accepted) - rejected,
            dropped=counts["dropped"],
            late=late,
            rejected=rejected,
            quorum_met=int(bool(params)),
            participants=accepted,
            stale=0,
            staleness=stale,
            retried=counts["retried"],
            recovered=counts["recovered"],
            partial=int(partial and bool(params)),
        )
        return Closed(row, screened, params, accepted, new_model=bool(params))

    # ------------------------------------------------------------------ async and buffered
    def _fold(self, rs: RoundState, members: list[str]) -> Closed:
        g, cfg = rs.group, self.cfg
        send_time = rs.tick * self.dt
        arrivals, counts = self._arrivals(rs, members, send_time)
        arrivals.sort(key=lambda a: (a.time_s, a.member))  # the order they reach the coordinator
        names = [a.member for a in arrivals]
        screened: list = []
        ups = [strategies.Update(params=dict(rs.updates[m].params), weight=1.0, sender=m) for m in names]
        kept_ups, kept, rejected = self._screens(g, ups, names, screened) if ups else ([], [], 0)
        when = {a.member: a.time_s for a in arrivals}
        staleness, folded, stale, new = {}, [], 0, False
        for m, up in zip(kept, kept_ups):
            tau = self._staleness(g, rs.updates[m].base_round)
            staleness[m] = tau
            if tau > cfg.max_staleness:
                stale += 1
                screened.append(
                    (
                        m,
                        "stale",
                        f"based on version {rs.updates[m].base_round}, {tau} behind version {self.versions.get(g, 0)}",
                    )
                )
                continue
            s = asynchronous.staleness_factor(tau, cfg.staleness, cfg.staleness_decay, cfg.staleness_hinge)
            made = self._fold_one(g, rs.updates[m], up.params, s)
            folded.append(m)
            if made is not None:
                self._new_version(g, made, max(when[m], self.made_at.get(g, -math.inf)))
                new = True
        version = self.versions.get(g, 0)
        folded.sort()  # (the order they were folded in is the staleness column's)
        row = self._row(
            rs,
            members,
            accepted=len(folded),
            dropped=counts["dropped"],
            late=0,
            rejected=rejected,
            quorum_met=int(new),
            participants=folded,
            stale=stale,
            staleness=staleness,
            retried=counts["retried"],
            recovered=counts["recovered"],
            partial=0,
        )
        params = self.globals[g][1] if new else {}
        return Closed(
            row,
            screened,
            params,
            folded,
            version=version if new else -1,
            time_s=self.made_at.get(g, -1.0) if new else -1.0,
            new_model=new,
        )

    def _fold_one(self, g: str, up, params: dict, s: float) -> dict | None:
        """One arrival into group ``g``: the new global model it makes, or None (a buffer not full)."""
        cur = self.globals.get(g)
        if self.mode == "async":
            return dict(params) if cur is None else asynchronous.mix(cur[1], params, self.cfg.async_alpha * s)
        base = None
        if cur is not None:
            # Its step from the version it started from. A member that never adopted one started
            # from a model of its own, and a resumed coordinator holds only its latest version:
            # then the step is taken from the current global model.
            base = self._history.get(g, {}).get(up.base_round, cur[1])
        buf = self.buffers.setdefault(g, asynchronous.StepBuffer())
        return asynchronous.buffer_arrival(
            buf, cur[1] if cur else None, params, base, s, self.cfg.buffer_size, server_lr=self.cfg.server_lr
        )

    def _new_version(self, g: str, params: dict, made_at: float) -> None:
        v = self.versions.get(g, 0) + 1
        self.versions[g], self.made_at[g] = v, made_at
        self.globals[g] = (v, params)
        hist = self._history.setdefault(g, {})
        hist[v] = params
        for old in [k for k in hist if k < v - self.cfg.max_staleness]:
            del hist[old]

    # ------------------------------------------------------------------ rows and state
    def _row(self, rs: RoundState, members, *, participants, staleness: dict, **counts) -> dict:
        return {
            "group": rs.group,
            "round": rs.round,
            "tick": rs.tick,
            "members": len(members),
            "accepted": counts["accepted"],
            "dropped": counts["dropped"],
            "late": counts["late"],
            "rejected": counts["rejected"],
            "quorum_met": counts["quorum_met"],
            "participants": " ".join(participants),
            "mode": self.mode,
            "version": self.versions.get(rs.group, 0),
            "stale": counts["stale"],
            "staleness": " ".join(f"{m}:{t}" for m, t in sorted(staleness.items())),
            "retried": counts["retried"],
            "recovered": counts["recovered"],
            "partial": counts["partial"],
        }

    def state_of(self, g: str) -> tuple[dict, dict]:
        """What a checkpoint keeps of group ``g`` besides its global model: arrays (FedAvgM's
        velocity, FedBuff's buffer) and counters (versions, buffer count and weight, when the
        latest version was made)."""
        arrays = {f"velocity/{k}": np.asarray(v, np.float32) for k, v in (self.server_state.get(g) or {}).items()}
        buf = self.buffers.get(g)
        if buf is not None:
            arrays.update({f"buffer/{k}": np.asarray(v, np.float64) for k, v in buf.sums.items()})
        meta = {
            "version": self.versions.get(g, 0),
            "made_at": self.made_at.get(g, -1.0),
            "buffer_count": buf.count if buf else 0,
            "buffer_weights": buf.weights if buf else 0.0,
        }
        return arrays, meta

    def restore(self, g: str, key: int, params: dict, arrays: dict | None, meta: dict | None) -> None:
        """Group ``g`` as a checkpoint left it (``key``: its round, or its version)."""
        self.globals[g] = (key, params)
        meta = meta or {}
        self.versions[g] = int(meta.get("version", key if self.mode != "sync" else 0))
        if meta.get("made_at", -1.0) >= 0:
            self.made_at[g] = float(meta["made_at"])
        self._history.setdefault(g, {})[self.versions[g]] = params
        arrays = arrays or {}
        vel = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("velocity/")}
        if vel:
            self.server_state[g] = vel
        sums = {k.split("/", 1)[1]: np.asarray(v, np.float64) for k, v in arrays.items() if k.startswith("buffer/")}
        if sums or meta.get("buffer_count"):
            self.buffers[g] = asynchronous.StepBuffer(
                sums=sums, weights=float(meta.get("buffer_weights", 0.0)), count=int(meta.get("buffer_count", 0))
            )

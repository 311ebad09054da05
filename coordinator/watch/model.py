"""What `fedmarl watch` shows, made from a run's messages: frames of world 0 and the curves.

Pure: :meth:`WatchModel.ingest` takes ``(key, payload)`` pairs as they come off the bus and
decodes them with the receivers' screen (``fedmarl.screen.Screen``: the wire's validating
decoder, then attribution to the process the key names); no Zenoh, no web server.

- a **frame** is every entity of world 0 as the newest state message of its process says
  (``x``, ``y``, heading, alive), numbered ``seq``;
- **episodes**: one point per finished episode (its mean return and success, and their moving
  averages over the last 100, the progress line's window);
- **rounds**: one point per federation round, from what the bus shows of it: the updates heard
  on ``fed/up`` (their bytes, the version each started from) and the coordinator's global model
  (its participants). ``accepted`` are the participants of a round that made a model,
  ``refused`` the updates heard that were not (lost on the simulated link, late, short of a
  quorum, stale or screened out), ``staleness`` the mean number of versions the accepted
  updates' base missed, counted over the versions this observer saw. ``rounds.csv`` is the
  record; this is the live view of it.

A watcher that comes to a run already going starts its curves from the run's files
(:meth:`WatchModel.backfill`) and goes on from the bus.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from fedmarl import keys, wire
from fedmarl.screen import Screen

WINDOW = 100
"""Episodes in the moving averages (the progress line's window)."""
MAX_POINTS = 20_000
"""Points a curve keeps (the oldest go first)."""
ROUND_GRACE_S = 0.5
"""How long a closed round waits for updates still on their way to this observer (a member's
update and the coordinator's global model travel on different links) before it is a point."""
OPEN_ROUNDS = 256  # rounds with updates heard and no global model yet, at most (the oldest go)


class Series:
    """An append-only list of points that keeps the newest ``cap``; readers hold a cursor."""

    def __init__(self, cap: int = MAX_POINTS):
        self.cap = cap
        self.points: list[dict] = []
        self.base = 0  # absolute index of points[0]

    def __len__(self) -> int:
        return self.base + len(self.points)

    def append(self, point: dict) -> None:
        self.points.append(point)
        if len(self.points) > self.cap:
            cut = len(self.points) - self.cap
            del self.points[:cut]
            self.base += cut

    def since(self, cursor: int) -> tuple[list[dict], int]:
        """The points from absolute index ``cursor`` on (those still kept) and the next cursor."""
        start = max(cursor - self.base, 0)
        return self.points[start:], len(self)


class WatchModel:
    """Frames and curves of one run, from its messages (``plan``: a ``fedmarl.coordinator.plan.Plan``)."""

    def __init__(self, plan: Any, clock: Callable[[], float] = time.monotonic, round_grace_s: float = ROUND_GRACE_S):
        sc = plan.scenario
        self.clock = clock
        self.round_grace_s = round_grace_s
        self.run = plan.run_id
        self.scenario = sc
        self.worlds = int(plan.config.scenario.worlds)
        self.mode = plan.config.fed.mode
        self.dim = int(sc.entity_dim)
        self.processes = list(plan.entities)
        self.entities = list(sc.entities)
        self.teams = list(sc.teams)
        self.rows = {u: [int(r) for r in sc.owned_rows(sc.entity_index(u))] for u in self.processes}
        self.owner = {self.entities[r]: u for u, rs in self.rows.items() for r in rs}
        # Decoded and attributed as a UAV would (the run's processes, their shapes and the
        # arena's bound); ``me`` is the observer, whom no key names.
        self.screen = Screen.for_agent(self.run, keys.OBSERVER, sc, self.worlds)
        self._shape = {u: (self.worlds, len(rs) * self.dim) for u, rs in self.rows.items()}
        world = sc.reset(int(plan.config.run.seed), np.arange(1), np.zeros(1, dtype=np.int64))
        self._world = world
        self._ent = np.array(world.ent[0], dtype=np.float64)
        self._heard = np.zeros(len(self.entities), dtype=bool)
        self._tick: dict[str, tuple[int, int]] = {}  # UAV -> (epoch, tick) of its newest state
        self.seq = 0
        extra, circles = _fixed_drawing(sc, int(plan.config.run.seed), world)
        arena = extra.get("arena")
        kinds = extra.get("entity_kind")
        self.info = {
            "run": self.run,
            "scenario": plan.config.scenario.name,
            "algo": plan.config.learner.algo,
            "worlds": self.worlds,
            "dt": float(sc.dt),
            "entities": self.entities,
            "teams": self.teams,
            "kinds": [str(k) for k in kinds] if kinds is not None else ["uav"] * len(self.entities),
            "processes": self.processes,
            "groups": {g: list(m) for g, m in plan.groups.items()},
            "arena": [float(a) for a in np.asarray(arena, dtype=np.float64)] if arena is not None else None,
            "circles": circles,
            "episodes_budget": int(plan.config.run.episodes),
            "fed_mode": self.mode,
            "window": WINDOW,
        }
        # episodes
        self.episodes = Series()
        self._seen_episodes: set[tuple[int, int]] = set()
        self._returns: deque[float] = deque(maxlen=WINDOW)
        self._successes: deque[float] = deque(maxlen=WINDOW)
        # rounds
        self.rounds = Series()
        self._open: dict[tuple[str, int], dict[str, tuple[int, int]]] = {}  # (group, round) -> member -> (bytes, base)
        self._pending: deque[tuple[float, tuple[str, int], dict, dict]] = deque()
        self._versions: dict[str, int] = {}  # group -> versions of its model seen made
        self._version_of: dict[str, dict[int, int]] = {}  # group -> round -> the version it made (sync)
        self._seen_rounds: set[tuple[str, int]] = set()
        self.bytes_heard = 0
        # the run's course
        self.alive: set[str] = set()
        self.coordinator_alive = False
        self.coordinator_seen = False
        self.bye: str | None = None
        self.summary: str | None = None
        self.phase = "waiting"
        self.epoch = -1
        self.members: list[str] = []
        self.opened_at = clock()
        self._rate: deque[tuple[float, int]] = deque(maxlen=64)

    # ------------------------------------------------------------------ input
    def ingest(self, key: str, data: bytes) -> bool:
        """One payload from the bus; False if it was refused (counted in ``screen.drops``) or
        carried nothing new."""
        msg = self.screen.admit(key, data)
        if msg is None:
            return False
        self.bytes_heard += len(data)
        if isinstance(msg, wire.StateMsg):
            return self._on_state(msg)
        if isinstance(msg, wire.EpisodeReport):
            return self._on_episodes(msg.rows)
        if isinstance(msg, wire.LocalUpdate):
            return self._on_update(msg, len(data))
        if isinstance(msg, wire.GlobalModel):
            return self._on_global(msg, len(data))
        if isinstance(msg, wire.Control):
            return self._on_control(msg.record())
        return False

    def on_token(self, name: str, alive: bool) -> None:
        """A liveliness token of the run appeared or vanished."""
        (self.alive.add if alive else self.alive.discard)(name)
        if name == keys.COORDINATOR:
            self.coordinator_alive = alive
            if alive:
                self.coordinator_seen = True
                self.bye = None  # (back: a resumed run in the same directory)

    def on_summary(self, status: str | None) -> None:
        """``summary.json`` was written while watching (its ``status``): the run has ended."""
        self.summary = status or "ended"

    def _on_state(self, msg: wire.StateMsg) -> bool:
        u = msg.sender
        s = msg.state
        if s.shape != self._shape.get(u) or not np.isfinite(s[0]).all():
            self.screen.drop("shape", f"{u}: state {s.shape}")
            return False
        at = (int(msg.epoch), int(msg.tick))
        if u in self._tick and at <= self._tick[u]:
            return False  # a retransmission, or older than what is shown
        self._tick[u] = at
        rows = self.rows[u]
        self._ent[rows] = s[0].reshape(len(rows), self.dim)
        self._heard[rows] = True
        self.seq += 1
        self._rate.append((self.clock(), at[1]))
        return True

    def _on_episodes(self, rows: list[dict]) -> bool:
        new = False
        for row in rows:
            if row.get("status") != "done":
                continue
            try:
                w, k, ret = int(row["world"]), int(row["episode"]), float(row["mean_return"])
                success = float(self.scenario.episode_success(row))
            except (KeyError, TypeError, ValueError):
                self.screen.drop("row", "an episode row without world, episode or mean_return")
                continue
            if (w, k) in self._seen_episodes:
                continue
            self._seen_episodes.add((w, k))
            self._returns.append(ret)
            self._successes.append(success)
            self.episodes.append(
                {
                    "n": len(self.episodes) + 1,
                    "world": w,
                    "episode": k,
                    "tick": _int_or_none(row.get("end_tick")),
                    "ret": _finite(ret),
                    "ret_avg": _finite(float(np.mean(self._returns))),
                    "success": success,
                    "success_avg": float(np.mean(self._successes)),
                }
            )
            new = True
        return new

    def _on_update(self, msg: wire.LocalUpdate, size: int) -> bool:
        key = (msg.group, int(msg.round))
        for _, k, point, heard in self._pending:  # its round closed already: still counted
            if k == key:
                if msg.sender in heard:
                    return False
                heard[msg.sender] = (size, int(msg.base_round))
                self._score(point, heard)
                return True
        heard = self._open.setdefault(key, {})
        if msg.sender in heard:
            return False
        heard[msg.sender] = (size, int(msg.base_round))
        while len(self._open) > OPEN_ROUNDS:
            del self._open[min(self._open, key=lambda k: k[1])]
        return True

    def _on_global(self, msg: wire.GlobalModel, size: int) -> bool:
        g, r = msg.group, int(msg.round)
        if msg.params and not msg.participants:
            # The latest model re-sent before an epoch starts, not a round.
            if msg.version >= 0:
                self._versions[g] = int(msg.version)
            return False
        heard = self._open.pop((g, r), {})
        made = bool(msg.params)
        point = {
            "group": g,
            "round": r,
            "participants": sorted(msg.participants) if made else [],
            "global_bytes": size,
            "new_model": made,
        }
        before = self._versions.get(g, 0)
        base_version = {}
        for m, (_, base) in heard.items():
            if self.mode == "sync":
                v = 0 if base < 0 else self._version_of.get(g, {}).get(base)
            else:  # async / buffered: an update's base is a version
                v = max(base, 0)
            if v is not None:
                base_version[m] = before - v
        point["_tau"] = base_version
        self._score(point, heard)
        if made:
            v = int(msg.version) if msg.version >= 0 else before + 1
            self._versions[g] = v
            self._version_of.setdefault(g, {})[r] = v
            if len(self._version_of[g]) > OPEN_ROUNDS:
                del self._version_of[g][min(self._version_of[g])]
        self._pending.append((self.clock(), (g, r), point, heard))
        return True

    @staticmethod
    def _score(point: dict, heard: dict) -> None:
        accepted = set(point["participants"])
        taus = [t for m, t in point["_tau"].items() if m in accepted]
        point["heard"] = len(heard)
        point["accepted"] = len(accepted)
        point["refused"] = sum(1 for m in heard if m not in accepted)
        point["staleness"] = float(np.mean(taus)) if taus else None
        point["bytes"] = point["global_bytes"] + sum(size for size, _ in heard.values())

    def _on_control(self, rec: wire.ControlRecord) -> bool:
        if isinstance(rec, wire.Start):
            self.epoch, self.members, self.phase = int(rec.epoch), list(rec.members), "running"
        elif isinstance(rec, wire.Pause):
            self.phase = "paused"
        elif isinstance(rec, wire.Stop):
            self.phase = "stopping"
        elif isinstance(rec, wire.Bye):
            self.bye = rec.status or "done"
            self.phase = "ended"
        else:
            return False
        return True

    def flush(self) -> None:
        """Rounds closed ``round_grace_s`` ago or more become points."""
        now = self.clock()
        while self._pending and now - self._pending[0][0] >= self.round_grace_s:
            _, key, point, _ = self._pending.popleft()
            point.pop("_tau", None)
            self._add_round(key, point)

    def _add_round(self, key: tuple[str, int], point: dict) -> None:
        if key in self._seen_rounds:
            return
        self._seen_rounds.add(key)
        point["n"] = len(self.rounds) + 1
        self.rounds.append(point)

    def backfill(self, episodes: list[dict], rounds: list[dict]) -> None:
        """What the run wrote before this observer came (rows of ``episodes.csv`` and
        ``rounds.csv``), so the curves start at the run's start; the bus's copies of the
        same episodes and rounds are not counted twice. A round from the file has its
        ``accepted`` and ``staleness`` columns; what the bus would add (bytes, the updates
        heard) it has not."""
        self._on_episodes(episodes)
        for row in rounds:
            try:
                key = (row["group"], int(row["round"]))
                accepted = int(row["accepted"])
                members = int(row["members"])
                taus = [int(x.rsplit(":", 1)[1]) for x in (row.get("staleness") or "").split()]
            except (KeyError, TypeError, ValueError):
                continue
            point = {
                "group": key[0],
                "round": key[1],
                "participants": (row.get("participants") or "").split(),
                "new_model": row.get("quorum_met") == "1",
                "heard": None,
                "accepted": accepted,
                "refused": max(members - accepted, 0),
                "staleness": float(np.mean(taus)) if taus else None,
                "bytes": None,
                "source": "rounds.csv",
            }
            self._add_round(key, point)

    # ------------------------------------------------------------------ output
    def frame(self) -> dict | None:
        """Every entity of world 0 whose process was heard, or None before the first state."""
        if not self._heard.any():
            return None
        ent = self._ent
        try:
            alive = self.scenario.alive(dataclasses.replace(self._world, ent=ent[None]))[0]
        except Exception:  # a scenario whose alive() needs more than the rows: draw them all
            alive = np.ones(len(self.entities), dtype=bool)
        agents = []
        for e, name in enumerate(self.entities):
            if not self._heard[e]:
                continue
            row = ent[e]
            agents.append(
                {
                    "name": name,
                    "team": self.teams[e],
                    "x": float(row[0]),
                    "y": float(row[1]),
                    "psi": float(row[3]) if self.dim > 3 else 0.0,
                    "alive": bool(alive[e]),
                    "kind": self.info["kinds"][e],
                }
            )
        ticks = [t for _, t in self._tick.values()]
        return {"seq": self.seq, "tick": max(ticks), "epoch": max(e for e, _ in self._tick.values()), "agents": agents}

    def status(self) -> str:
        """``live``, ``ended: <status>``, ``coordinator lost`` or ``waiting`` (for the run to show up)."""
        if self.bye is not None:
            return f"ended: {self.bye}"
        if self.summary is not None and not self.coordinator_alive:
            return f"ended: {self.summary}"
        if self.coordinator_alive:
            return "live"
        if self.coordinator_seen:
            return "coordinator lost"
        return "waiting"

    def ticks_per_s(self) -> float:
        """Ticks per second over the last few seconds of state messages."""
        now = self.clock()
        pts = [(t, k) for t, k in self._rate if now - t <= 5.0]
        if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
            return 0.0
        return max(pts[-1][1] - pts[0][1], 0) / (pts[-1][0] - pts[0][0])

    def snapshot(self) -> dict:
        """The run's course in figures (the page's header)."""
        status = self.status()
        tps = self.ticks_per_s() if status == "live" else 0.0
        return {
            "status": status,
            "ended": status.startswith("ended"),
            "phase": self.phase,
            "epoch": self.epoch,
            "members": self.members,
            "alive": sorted(self.alive),
            "frames": self.seq,
            "tick": max((t for _, t in self._tick.values()), default=None),
            "ticks_per_s": round(tps, 2),
            "world_steps_per_s": round(tps * self.worlds, 1),
            "episodes": len(self.episodes),
            "rounds": len(self.rounds),
            "success_avg": float(np.mean(self._successes)) if self._successes else None,
            "refused_messages": self.screen.dropped,
            "bytes_heard": self.bytes_heard,
        }


def _fixed_drawing(sc: Any, seed: int, world: Any) -> tuple[dict, list]:
    """The scenario's drawing facts of world 0 (``render_info``) and the circles that are the
    same in two episodes (an asset, a zone; not an episode's obstacles or goals), as
    ``[x, y, r, kind]``."""
    try:
        first = sc.render_info(world, 0)
        second = sc.render_info(sc.reset(seed, np.arange(1), np.ones(1, dtype=np.int64)), 0)
    except Exception:  # a scenario that draws nothing: the page fits the points
        return {}, []

    def rows(info: dict) -> list:
        c, k = info.get("circles"), info.get("circle_kind")
        if c is None or k is None:
            return []
        return [[float(x), float(y), float(r), str(kind)] for (x, y, r), kind in zip(np.asarray(c), k)]

    again = rows(second)
    return first, [c for c in rows(first) if c in again]


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _int_or_none(x: Any) -> int | None:
    try:
        return int(x)
    except (TypeError, ValueError):
        return None

"""What one UAV knows of the others: the *view*, built from the joint truth through the fault models.

Every process receives every member's state message of every tick (the physical barrier needs
them to run the referee on the joint truth). What the *policy* may use is decided separately,
in simulated time, by the fault model: a message of tick ``k`` from ``j`` becomes visible to
``i`` at tick ``k + ceil(delay / dt)``, or never if the model drops it. The decision is a pure
function of (run seed, link, message index = tick, send time), so every process — and the
single-process debug mode — builds exactly the same view.

The tracker keeps the last ``history`` ticks of the joint truth; the row of ``j`` in the view
is the truth of the newest tick of ``j`` that is visible, but never older than the start of
the current episode of that world (before its first message of an episode arrives, a UAV knows
the others' spawn points from the mission plan, i.e. the episode seed).
"""

from __future__ import annotations

import math

import numpy as np

from fedmarl.faults import FaultModel


def message_state(d, dt: float, history: int) -> str:
    """What :meth:`ViewTracker.record` makes of one message's :class:`~fedmarl.faults.Delivery`,
    as a ``fedmarl.sim.render.LINK_STATES`` name: ``delivered`` (visible at its own tick),
    ``delayed`` (visible later: the view holds an older message meanwhile), ``lost`` (a loss,
    a full queue, a corrupted copy, or later than the history reaches) or ``partitioned`` (a
    partition or a blackout). The rules are ``record``'s, kept apart so its loop stays as it is."""
    if d.dropped in ("partition", "blackout"):
        return "partitioned"
    if d.dropped is not None or d.corrupt:
        return "lost"
    lag = math.ceil(d.delay_s / dt - 1e-9) if d.delay_s > 0 else 0
    if lag >= history:
        return "lost"
    return "delayed" if lag > 0 else "delivered"


class ViewTracker:
    """Builds entity ``ego``'s view of the other entities, tick by tick.

    Args:
        entities: names of all entities (index = entity index).
        ego: index of the viewing entity.
        link_class: ``link_class[j]`` is the fault class of the link j → ego (``team`` for a
            teammate, ``sense`` for anyone else); ``None`` for ego itself.
        fault_model: a ``fedmarl.faults.FaultModel`` (its per-link shapers keep queueing state
            and the counters of comm.csv); ``None`` means perfect links.
        dt: seconds per tick.
        history: ticks of joint truth kept; a message whose delay exceeds it counts as expired.
        rows_of: ``{sender: entity rows}`` — the rows each sender's message carries (a fighter
            and its missiles); default: every entity is a sender carrying its own row.
    """

    def __init__(self, entities, ego, link_class, fault_model, dt, history=256, rows_of=None):
        self.entities = list(entities)
        self.ego = ego
        self.link_class = list(link_class)
        self.dt = float(dt)
        self.history = int(history)
        self._ring: np.ndarray | None = None  # [H, W, E, D] truth by tick % H
        self._last_seen: np.ndarray | None = None  # [W, E, D] newest visible truth per sender
        self._start: np.ndarray | None = None  # [W, E, D] spawn state of each world's episode
        n = len(self.entities)
        if rows_of is None:
            rows_of = {j: np.array([j]) for j in range(n)}
        self.rows_of = {j: np.asarray(r, dtype=np.intp) for j, r in rows_of.items()}
        # Which sender's message a row arrives in (rows nobody sends are known exactly, like ours).
        self._owner = np.full(n, ego, dtype=np.intp)
        for j, r in self.rows_of.items():
            self._owner[r] = j
        # A sender's rows as a slice when they are consecutive (basic indexing: no gather).
        self._slice = {
            j: slice(int(r[0]), int(r[-1]) + 1) if len(r) and (np.diff(r) == 1).all() else r
            for j, r in self.rows_of.items()
        }
        self._vis = [-1] * n  # newest visible tick per sender (Python ints: read every tick)
        self._senders = sorted(j for j in self.rows_of if j != ego)
        own = np.nonzero(self._owner == ego)[0]
        self._own = int(own[0]) if len(own) == 1 else own  # rows the view takes from the truth
        self._shortcut = True  # the all-fresh case without selections (tests switch it off to compare)
        self._pending: list[list[tuple[int, int]]] = [[] for _ in range(n)]  # (arrival, tick)
        model = fault_model if fault_model is not None else FaultModel(0, None)
        self.links = {
            j: model.link(self.entities[j], self.entities[ego], self.link_class[j]) for j in self.rows_of if j != ego
        }
        self.expired = 0  # delivered later than the history reaches: treated as lost

    @property
    def visible_tick(self) -> np.ndarray:
        """``[E]`` int64: the newest visible tick of each sender (-1: none yet)."""
        return np.array(self._vis, dtype=np.int64)

    def comm_rows(self) -> list[dict]:
        """This receiver's rows of comm.csv (one per incoming link)."""
        return [self.links[j].counters.row() for j in sorted(self.links)]

    def reset_links(self) -> None:
        """Forget everything in flight (used when the swarm halts and resumes)."""
        self._vis = [-1] * len(self._vis)
        for p in self._pending:
            p.clear()

    def record(self, tick: int, ent: np.ndarray, senders, sizes, started=None) -> None:
        """Store the joint truth of ``tick`` and pass each sender's message through the faults.

        ``ent`` is the world state used for acting at ``tick`` ([W, E, D], after the referee and
        resets). ``senders`` are the entity indices whose message for ``tick`` was received,
        ``sizes`` their payload sizes in bytes. ``started`` [W] bool marks the worlds whose
        episode begins at ``tick`` (their spawn state is what a UAV knows before any message).
        """
        if self._ring is None or self._ring.shape[1:] != ent.shape:
            self._ring = np.zeros((self.history,) + ent.shape, dtype=ent.dtype)
            self._last_seen = ent.copy()
            self._start = ent.copy()
        if started is not None and started.any():
            self._start[started] = ent[started]
        self._ring[tick % self.history] = ent
        for j, size in zip(senders, sizes):
            if j == self.ego:
                continue
            d = self.links[j].send(tick, tick * self.dt, size)
            if d.dropped is not None or d.corrupt:
                continue  # a corrupted copy would fail to decode: the policy never sees it
            lag = math.ceil(d.delay_s / self.dt - 1e-9) if d.delay_s > 0 else 0
            if lag >= self.history:
                self.expired += 1
                continue
            self._pending[j].append((tick + lag, tick))

    def view(self, tick: int, ent: np.ndarray, episode_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The view at ``tick``: ([W, E, D] states, [W, E] age in ticks).

        ``ent`` is the truth at ``tick`` (the own row is always exact); ``episode_start`` [W] is
        the tick at which each world's current episode began.
        """
        vis = self._vis
        for j in self._senders:
            pend = self._pending[j]
            if not pend:
                continue
            keep = []
            newest = vis[j]
            for arrival, sent_tick in pend:
                if arrival <= tick:
                    if sent_tick > newest:
                        newest = sent_tick
                else:
                    keep.append((arrival, sent_tick))
            self._pending[j] = keep
            if newest > vis[j]:
                # lag < history, so the ring still holds that tick.
                vis[j] = newest
                rows = self._slice[j]
                self._last_seen[:, rows] = self._ring[newest % self.history][:, rows]
                lk = self.links[j]
                if lk.faults.noise_std > 0.0:  # a noisy fix of x, y (faults.<class>.noise_std)
                    seen = self._last_seen[:, rows]
                    seen[..., :2] += lk.model.position_noise(lk.src, lk.dst, lk.link_class, newest, seen[..., :2].shape)
                    self._last_seen[:, rows] = seen
        own = self._own
        if self._shortcut and self._senders and min(vis[j] for j in self._senders) > int(episode_start.max()):
            # Every sender's newest visible message is of the current episode in every world
            # (the usual case): the rows below with every `fresh` True, without the selections.
            view = self._last_seen.copy()
            view[:, own] = ent[:, own]
            if all(vis[j] == tick for j in self._senders):
                return view, np.zeros(view.shape[:2], dtype=np.int64)
            age = np.broadcast_to(tick - self.visible_tick[self._owner], view.shape[:2]).copy()
            age[:, own] = 0
            return view, age
        # A message sent at the tick an episode starts still carries the old episode's end
        # (the reset happens after it is sent): only later ticks describe the new episode.
        visible = self.visible_tick[self._owner]  # [E] per row, through its sender
        fresh = visible[None, :] > episode_start[:, None]  # [W, E]
        view = np.where(fresh[:, :, None], self._last_seen, self._start)
        age = np.where(fresh, tick - visible[None, :], tick - episode_start[:, None])
        view[:, own] = ent[:, own]
        age[:, own] = 0
        return view, age.astype(np.int64)

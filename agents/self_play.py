"""Self-play: the other team flies a frozen copy of the learning team's policy.

002's "MADRL vs MADRL" column pits the trained policy against itself. For training against it,
``run.self_play_every = K`` (``fedmarl debug`` with ``learner.shared``) gives every UAV of the
other team one :class:`SelfPlayOpponent`: the greedy policy of the first team's learner, copied
when the run starts and again each time the swarm's completed world-episodes pass a multiple
of K. The copy is frozen in between, so the learner trains against a fixed opponent for K
world-episodes at a time (the usual guard against chasing a moving target).

Deterministic: the refresh is read from the episode counter at the opponent's own tick, and
in debug a pending gradient step is taken when its learner publishes, before any agent runs
the tick (``fedmarl.coordinator.debug.drive``), so the copy is the same bits on every run.
"""

from __future__ import annotations

import copy

import numpy as np
from fedmarl.agents.policy import Policy


class SelfPlayOpponent:
    """``opponent(obs) -> actions`` of a frozen copy of ``learner``'s greedy policy.

    Args:
        learner: the learning team's (shared) learner; its ``policy`` is copied.
        every: world-episodes between refreshes (``run.self_play_every``).
    """

    def __init__(self, learner, every: int):
        if every < 1:
            raise ValueError(f"self-play refresh every {every} world-episodes: expected >= 1")
        self.source: Policy = learner.policy
        self.every = int(every)
        self.frozen = Policy(self.source.spec, copy.deepcopy(self.source.net))
        self.frozen.net.requires_grad_(False)
        self.mark = 0  # e_done // every at the last refresh (the copy at the start is mark 0)
        self.refreshes = 0
        self._progress = []  # the agents flying it: their episode counters say when to refresh

    def follow(self, agent) -> None:
        """``agent`` flies this copy; its swarm's episode counter paces the refreshes."""
        self._progress.append(agent)

    def _refresh_due(self) -> None:
        if not self._progress:
            return
        mark = self._progress[0].prog.e_done // self.every
        if mark != self.mark:
            self.frozen.net.load_state_dict(self.source.net.state_dict())
            self.mark = mark
            self.refreshes += 1

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self._refresh_due()
        return self.frozen.act(obs)

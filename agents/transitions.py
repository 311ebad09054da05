"""The transition assembler: one process's learner transitions, completed over two ticks.

What a UAV acts on at tick t (its observation, the critic's state, its action) is known at t;
the reward, the ends and the joint action of the team come with the referee's judgement of
t + 1; the peers' arrival observations of t + 1 (what a centralized critic's target needs of
them) come in their state messages of t + 2. So a transition is opened at t
(:meth:`TransitionAssembler.open`), closed at t + 1 (:meth:`close`) and handed to the learner
at t + 2 (:meth:`take`), which is why a learner sees the transition of t - 2 at tick t.

That is one transition per tick, every world deciding every tick (``learner.decision_interval``
= 1). With a decision interval of k > 1 ticks, ``fedmarl.agents.decisions.DecisionAssembler`` keeps this
timing and makes one transition per decision instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fedmarl.agents.learners import Transition


@dataclass
class Pending:
    """The transition of one tick, completed over the next two ticks."""

    obs: np.ndarray
    state: np.ndarray
    action: np.ndarray
    reward: np.ndarray | None = None
    joint_action: np.ndarray | None = None
    next_obs: np.ndarray | None = None
    next_state: np.ndarray | None = None
    terminated: np.ndarray | None = None
    truncated: np.ndarray | None = None
    valid: np.ndarray | None = None  # the agent was in the game when it acted (mortal scenarios)


class TransitionAssembler:
    """The open (tick t - 1) and closed (tick t - 2) transitions of entity ``e``.

    Args:
        scenario: the ``sim`` scenario (``mortal`` and ``alive`` for a fighter's own end).
        e: our entity index.
        peers: the critic's entities, ego first (``next_joint_obs`` rows in that order).
        obs_dim: our observation's size (the peers' rows have it too).
        worlds: W.
    """

    def __init__(self, scenario, e: int, peers: list[int], obs_dim: int, worlds: int):
        self.sc, self.e, self.peers, self.obs_dim, self.worlds = scenario, e, list(peers), obs_dim, worlds
        self.samples = 0  # transitions handed out since the count was last taken (a round's weight)
        self.reset()

    def reset(self) -> None:
        """Nothing in flight (an epoch begins from fresh episodes)."""
        self._open: Pending | None = None  # tick t - 1: obs, state, action
        self._closed: Pending | None = None  # tick t - 2: waiting for the peers' arrival obs

    def take(self, peer_arrival: dict, active: np.ndarray):
        """The transition closed last tick, now that the peers' arrival observations are in
        (``peer_arrival``: entity -> ``[W, obs_dim]``; inactive peers' rows stay zero), or None."""
        q, self._closed = self._closed, None
        if q is None:
            return None
        nxt = np.zeros((self.worlds, len(self.peers), self.obs_dim), dtype=np.float32)
        for k, j in enumerate(self.peers):
            if j in peer_arrival and active[j]:
                nxt[:, k] = peer_arrival[j]
        nxt[:, 0] = q.next_obs
        self.samples += self._count(q)
        return Transition(
            obs=q.obs,
            state=q.state,
            action=q.action,
            joint_action=q.joint_action,
            reward=q.reward,
            next_obs=q.next_obs,
            next_joint_obs=nxt,
            next_state=q.next_state,
            terminated=q.terminated,
            truncated=q.truncated,
            valid=q.valid,
            stream=self.e,
        )

    def _count(self, q: Pending) -> int:
        """The samples a handed transition counts for (a round's weight): every world's."""
        return self.worlds

    def close(
        self, judgement, actions: np.ndarray, arrival_obs: np.ndarray, next_state, prev_world, decide=None
    ) -> None:
        """The open transition gets what this tick's ``judgement`` decided: our reward, the team's
        joint action, our arrival observation and the critic's next state, the ends. (``decide``:
        the decision clock's mask, None here: every world decides every tick.)"""
        q, self._open = self._open, None
        self._closed = None
        if q is None:
            return
        q.reward = judgement.rewards[:, self.e].astype(np.float32)
        q.joint_action = actions[:, self.peers].copy()
        q.next_obs = arrival_obs
        q.next_state = next_state
        q.terminated = judgement.terminated.copy()
        q.truncated = judgement.truncated.copy()
        if self.sc.mortal:  # the agent's own episode ends when it leaves the game (arrives, is downed)
            before = self.sc.alive(prev_world)[:, self.e]
            q.terminated |= before & ~self.sc.alive(judgement.world)[:, self.e]
            q.valid = before
        self._closed = q

    def open(self, obs: np.ndarray, state: np.ndarray, action: np.ndarray, decide=None) -> None:
        self._open = Pending(obs=obs, state=state, action=action)

    def take_samples(self) -> int:
        """Transitions handed out since the last call (the weight of a federation update)."""
        n, self.samples = self.samples, 0
        return n

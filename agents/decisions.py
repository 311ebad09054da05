"""The decision interval (``learner.decision_interval = k``): agents act every k physics ticks.

The simulator, the scripted entities and the referee stay at every tick (capture, collision and
intrusion are judged at Δt; an episode may end at any tick); an agent's policy is asked for a
new action only at its world's decision ticks and the action is held (sent to the simulator
again) in between. Everything k > 1 changes in a UAV process is here:

* :class:`DecisionClock` says which worlds decide at a tick and holds the actions. A world
  decides at its episode ticks 0, k, 2k, ... (``World.t``, the tick within the episode, which a
  reset sets back to 0), so every agent of a world decides at the same ticks, in every process
  alike, and a world that starts a new episode decides at once.
* :class:`DecisionAssembler` makes one learner transition per decision of each world: the
  observation, critic state and action of the decision tick, the reward summed over the ticks
  the action was held, the next observation and state at the next decision tick or where the
  episode ended inside the interval (terminated / truncated as the referee said; a reset is an
  end, so the next decision starts the new episode). It keeps the transition assembler's
  timing (``fedmarl.agents.transitions``: closed at the tick that ends it, handed to the learner one
  tick later with the peers' arrival observations), and hands a batch of all W worlds every
  tick, in which only the worlds whose decision closed are ``Transition.valid``: the learners
  store those rows only, and their schedules (``train_every``, ε's ``eps_decay_steps``) still
  count ticks.

The reward of a decision is the plain sum of its k rewards, not a sum discounted within the
interval: that is the usual action-repeat convention (frame skip), it keeps the learner's
target ``r + γ Q'`` as it is with ``learner.gamma`` per decision (γ_tick^k is the per-tick
equivalent; ``learner.gamma_per_second`` sets it from a horizon in seconds), and the two differ
by at most a factor γ_tick^(k-1) on a reward (0.98 at k = 4 and γ 0.9 per second at Δt 0.05 s).

Exploration noise is drawn at decisions only: the clock tells the learner which rows decide
(``act(..., decide=mask)``) and an OU process advances those rows alone, once per decision, so
its correlation time is θ per decision as it is per tick at k = 1 (``fedmarl.agents.noise``).

``k = 1`` takes none of this: ``DecisionClock.due`` is None (every world, every tick) and the
plain :class:`~agents.transitions.TransitionAssembler` is used, bit for bit as before.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from fedmarl.agents.transitions import Pending, TransitionAssembler


class DecisionClock:
    """Which worlds decide at a tick, and the actions held in the others.

    Args:
        interval: k, physics ticks per decision (1: every tick).
        worlds: W.
        act_dim: the width of one action.
    """

    def __init__(self, interval: int, worlds: int, act_dim: int):
        if isinstance(interval, bool) or int(interval) != interval or interval < 1:
            raise ValueError(f"decision interval must be an integer >= 1, got {interval!r}")
        self.k, self.worlds, self.act_dim = int(interval), worlds, act_dim
        self.reset()

    def reset(self) -> None:
        """Nothing held (an epoch begins from fresh episodes: every world decides at once)."""
        self.held = np.zeros((self.worlds, self.act_dim), dtype=np.float32)

    def due(self, episode_tick: np.ndarray) -> np.ndarray | None:
        """``[W]`` bool, the worlds whose agents decide at this tick (``episode_tick``: ``World.t``
        after the resets of this tick); None at k = 1, where every world decides every tick."""
        if self.k == 1:
            return None
        return np.asarray(episode_tick) % self.k == 0

    def act(self, due: np.ndarray | None, choose: Callable[[], np.ndarray]) -> np.ndarray:
        """The actions sent to the simulator: ``choose()`` (the policy over all W worlds) in the
        worlds that decide, the held ones elsewhere; ``choose`` is not called when none decides."""
        if due is None:
            return choose()
        if due.any():
            a = np.asarray(choose(), dtype=np.float32)
            self.held[due] = a[due]
        return self.held.copy()


class DecisionAssembler(TransitionAssembler):
    """One transition per decision of each world (see the module docstring); ``open`` and
    ``close`` take the clock's ``decide`` mask of the tick."""

    def reset(self) -> None:
        super().reset()
        W = self.worlds
        self._dec: Pending | None = None  # per world: the decision in flight (obs, state, action)
        self._joint: np.ndarray | None = None  # [W, peers, act] the team's actions of that decision
        self._inflight = np.zeros(W, dtype=bool)
        self._steps = np.zeros(W, dtype=np.int64)  # ticks judged since the decision
        self._ret = np.zeros(W, dtype=np.float64)  # their rewards, summed
        self._valid = np.ones(W, dtype=bool)  # the agent was in the game when it decided (mortal)

    def open(self, obs: np.ndarray, state: np.ndarray, action: np.ndarray, decide: np.ndarray) -> None:
        if self._dec is None:
            self._dec = Pending(obs=np.zeros_like(obs), state=np.zeros_like(state), action=np.zeros_like(action))
        d = self._dec
        d.obs[decide], d.state[decide], d.action[decide] = obs[decide], state[decide], action[decide]
        self._inflight |= decide
        self._steps[decide] = 0

    def close(self, judgement, actions, arrival_obs, next_state, prev_world, decide: np.ndarray) -> None:
        """This tick's reward goes to every decision in flight; those that end here (the next
        decision is due, the episode ended, or the agent left the game) are closed."""
        self._closed = None
        d = self._dec
        if d is None:
            return
        live = self._inflight
        first = live & (self._steps == 0)  # the first tick judged after a decision
        r = judgement.rewards[:, self.e]
        self._ret = np.where(first, r, self._ret + r)
        if self._joint is None:
            self._joint = np.zeros((self.worlds, len(self.peers), actions.shape[2]), dtype=actions.dtype)
        self._joint[first] = actions[first][:, self.peers]  # A(t-1) of the decision tick t-1
        ends = decide & live
        terminated = judgement.terminated & live
        if self.sc.mortal:  # the agent's own episode ends when it leaves the game (arrives, is downed)
            before = self.sc.alive(prev_world)[:, self.e]
            self._valid[first] = before[first]
            left = live & before & ~self.sc.alive(judgement.world)[:, self.e]
            terminated |= left
            ends |= left
        self._steps += live
        self._inflight &= ~ends
        self._closed = Pending(
            obs=d.obs.copy(),
            state=d.state.copy(),
            action=d.action.copy(),
            reward=np.where(ends, self._ret, 0.0).astype(np.float32),
            joint_action=self._joint.copy(),
            next_obs=arrival_obs,
            next_state=next_state,
            terminated=terminated & ends,
            truncated=judgement.truncated & ends,
            valid=ends & self._valid,
        )

    def _count(self, q: Pending) -> int:
        return int(q.valid.sum())


def make_assembler(scenario, e: int, peers: list[int], obs_dim: int, worlds: int, interval: int):
    """The transition assembler for a decision interval of ``interval`` ticks."""
    cls = TransitionAssembler if interval == 1 else DecisionAssembler
    return cls(scenario, e, peers, obs_dim, worlds)

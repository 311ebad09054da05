"""The scenario's side of one process's tick: referee, observation, critic state, scripted
action and own dynamics, for the rows this process steps.

:class:`ProcessStepper` is the general path: the scenario's pure functions over the W worlds
(``judge``, ``observe``, ``global_state``, ``scripted_policy``, ``step_entities``), through the
debug mode's tick share (``fedmarl.agents.share.TickShare``) when the in-process swarm has one. A
scenario may offer its own per-process path for one world (``Scenario.one_world_stepper(...)
.for_process(e)``: encircle's ``EncircleOneProcess``, plain Python on scalars), which
:func:`process_stepper` wraps as a :class:`OneWorldStepper`; it gives the general path's bits
(``tests/agents/test_tick_one_world.py``) and hands over to it whenever its preconditions do
not hold (an entity inactive, a view older than the episode). ``UavAgent`` only ever calls a
stepper, so neither path is a special case of the tick.
"""

from __future__ import annotations

import numpy as np
from fedmarl.sim.core import Scenario


def step_rows(sc, now, rows: np.ndarray, act: np.ndarray) -> np.ndarray:
    """``[W, k, D]``: entity ``rows`` of ``now`` one step on, every row under the process's
    action ``act [W, A]`` (owned rows, a fighter's missiles, get their owner's)."""
    return sc.step_entities(now.ent[:, rows], rows, np.repeat(act[:, None, :], len(rows), axis=1), now)


class OneJudgement:
    """The referee's decision on one world from a scenario's scalar path (Python values); the
    arrays of ``fedmarl.sim.core.Judgement`` (same values) are built only when read."""

    __slots__ = ("world", "rew", "term", "trunc", "out", "keys", "ended")

    def __init__(self, world, rew, term, trunc, out, keys):
        self.world, self.rew, self.term, self.trunc, self.out, self.keys = world, rew, term, trunc, out, keys
        self.ended = term or trunc

    rewards = property(lambda self: np.array([self.rew], dtype=np.float64))
    terminated = property(lambda self: np.array([self.term], dtype=bool))
    truncated = property(lambda self: np.array([self.trunc], dtype=bool))
    outcome = property(lambda self: {k: np.array([v], dtype=np.float64) for k, v in zip(self.keys, self.out)})


class ProcessStepper:
    """The general path of one process (entity ``e``, stepping ``rows``) on ``scenario``."""

    def __init__(self, scenario, e: int, rows: np.ndarray, worlds: int):
        self.sc, self.e, self.rows = scenario, e, rows
        self.share = None  # set by `fedmarl debug`: the agents.share.TickShare of the in-process swarm
        self._all_w = np.ones(worlds, dtype=bool)
        self._no_end = np.zeros(worlds, dtype=bool)
        self._all_w.flags.writeable = self._no_end.flags.writeable = False  # shared constants

    def judge(self, prev, now, actions, cut_off=None):
        """``judge(S(t-1), S(t), A(t-1))`` on the joint truth (a ``fedmarl.sim.core.Judgement``);
        ``cut_off``: who is cut off from their team (``fedmarl.agents.team_link``), None for no one."""
        if self.share is not None:
            return self.share.judge(self.sc, prev, now, actions, cut_off)
        if cut_off is None:  # the only call a scenario without team_link_rewards ever gets
            return self.sc.judge(prev, now, actions)
        return self.sc.judge(prev, now, actions, cut_off=cut_off)

    def ended(self, judgement) -> tuple[np.ndarray, bool]:
        """The worlds whose episode the judgement ended (read-only mask), and whether any did."""
        if type(judgement) is OneJudgement:  # one world: Python values
            return (self._all_w, True) if judgement.ended else (self._no_end, False)
        ended = judgement.terminated | judgement.truncated
        return ended, bool(ended.any())

    def observe(self, view_world, age) -> np.ndarray:
        if self.share is not None:
            return self.share.observe(self.sc, view_world, self.e, age)
        return self.sc.observe(view_world, self.e, age)

    def global_state(self, world) -> np.ndarray:
        if self.share is not None:
            return np.asarray(self.share.global_state(self.sc, world, self.e), dtype=np.float32)
        return np.asarray(self.sc.global_state(world, self.e), dtype=np.float32)

    def scripted(self, view_world, rng) -> np.ndarray:
        return np.asarray(self.sc.scripted_policy(view_world, self.e, rng), dtype=np.float32)

    def reset(self, seed: int, now, idx: np.ndarray, episodes: np.ndarray, active: np.ndarray, members_only):
        """``now`` with the worlds ``idx`` reset to those episodes (inactive entities kept out)."""
        if self.share is not None:  # every in-process agent resets the same worlds alike
            return self.share.reset_put(self.sc, seed, now, idx, episodes, active, members_only)
        return now.put(idx, members_only(self.sc.reset(seed, idx, episodes)))

    def step_own(self, now, act: np.ndarray, judged: bool):
        """The entity rows after one step of our own rows only (the others step themselves in
        their processes); owned rows (a fighter's missiles) get the owner's action. ``judged``:
        ``now`` is the referee's World of this tick, nothing reset since.

        In debug (a tick share), a function that returns them when called: the share steps the
        rows of every in-process agent on the same World in one call (``fedmarl.agents.share``)."""
        if self.share is not None:
            return self.share.step_own(self.sc, now, self.rows, act)
        ent = now.ent.copy()
        ent[:, self.rows] = step_rows(self.sc, now, self.rows, act)
        return ent


class OneWorldStepper(ProcessStepper):
    """W = 1 through the scenario's own per-process path (``fast``) while every entity is active;
    the general path otherwise."""

    def __init__(self, scenario, e: int, rows: np.ndarray, fast):
        super().__init__(scenario, e, rows, 1)
        self.fast = fast

    def judge(self, prev, now, actions, cut_off=None):
        if now.all_active and cut_off is None:
            rew, term, trunc, out = self.fast.judge(now)
            return OneJudgement(now, rew, term, trunc, out, self.sc.outcome_keys)
        return super().judge(prev, now, actions, cut_off)

    def observe(self, view_world, age) -> np.ndarray:
        # The fast path knows every entity (all active, age >= 0: the tracker never gives less).
        if view_world.all_active and int(age.min()) >= 0:
            return self.fast.observe(view_world)
        return super().observe(view_world, age)

    def scripted(self, view_world, rng) -> np.ndarray:
        if view_world.all_active:
            u = self.fast.scripted(view_world)
            if u is not None:
                return u
        return super().scripted(view_world, rng)

    def step_own(self, now, act: np.ndarray, judged: bool) -> np.ndarray:
        if not judged:  # a reset or an epoch's first tick: `now` is not the judged World
            return super().step_own(now, act, judged)
        ent = now.ent.copy()
        ent[0, self.e] = self.fast.step_own(now, act.tolist()[0])
        return ent


def process_stepper(scenario, e: int, rows: np.ndarray, worlds: int, one_world: bool = True) -> ProcessStepper:
    """The stepper of process ``e``: the scenario's one-world path where it offers one (``W = 1``,
    one owned row, ``one_world``), else the general path.

    Only a scenario object itself qualifies: a wrapper that forwards attributes (e.g. the
    evaluation's trajectory recorder) may intercept ``judge``, which the fast path skips.
    """
    if one_world and worlds == 1 and isinstance(scenario, Scenario) and len(rows) == 1:
        make = getattr(scenario.one_world_stepper([(e,)]), "for_process", None)
        if make is not None:
            return OneWorldStepper(scenario, e, rows, make(e))
    return ProcessStepper(scenario, e, rows, worlds)

"""encircle_v0's one-world fast path: a whole ParallelEnv tick with as few numpy calls as the bits allow.

The ParallelEnv (W = 1) spends its time in calls, not arithmetic. The scenario's math is
written once, in `fedmarl.sim.scenarios.encircle_v0` over lanes (`fedmarl.sim.lanes`: Python floats for one
world, `[W]` arrays for W): `Encircle.geometry`, `referee`, `bearing_args` / `observations`
and `apf_threats`. What this module adds is the order of one tick at W = 1 around them:

* every arctan2 of a World (the observations' bearings of every agent group, then the APF
  intruders' heading errors) in one batched numpy call, where the general path makes one per
  observed group and one per scripted intruder (numpy's result does not depend on how the
  values are batched, so the bits are the same);
* the step of every row in plain floats (`fedmarl.sim.kinematics.step_rows_scalar`) straight from the
  action array's Python values, and the new World's geometry from those rows (no round trip
  through numpy);
* the referee's lane values handed over as Python floats, without `Judgement`'s arrays.

So every value is the general path's by construction; `tests/sim/test_encircle_one.py` still
holds the two together (and the W-world array path) over random rollouts of several team
sizes, with entities leaving and rejoining.

Scope: every entity active (the ParallelEnv falls back to the general path otherwise),
no observation slots (`obs_teammates` / `obs_intruders` left at their defaults).

The distributed runtime at W = 1 uses the same pieces one process at a time
(`EncircleOneWorld.for_process`, see `EncircleOneProcess`): the referee on the joint truth,
the observation and scripted action of one entity from its view, and the step of its own
row. `tests/agents/test_tick_one_world.py` holds those against the general functions.
"""

from __future__ import annotations

import numpy as np
from fedmarl.sim.core import World
from fedmarl.sim.kinematics import step_rows_scalar
from fedmarl.sim.lanes import ScalarLanes
from fedmarl.sim.policies import apf_finish_scalar, apf_heading_scalar

_F32 = np.float32
_KEY = "encircle_one"  # World.cache entry: this module's view of a World


class _View:
    """What the fast path knows of one World: its geometry, the observations of each agent
    group and the scripted intruders' actions (from the truth)."""

    __slots__ = ("geom", "obs", "scripted")

    def __init__(self, geom, obs, scripted):
        self.geom, self.obs, self.scripted = geom, obs, scripted


class EncircleOneWorld:
    """The one-world tick of an `Encircle` scenario for the ParallelEnv.

    `observe(world)` gives the observations of every agent group (`[k, obs_dim]` float32 per
    group of `groups`); `step(world, full)` runs the tick under `full [1, E, 2]` float32
    (agents' rows filled, scripted rows overwritten here) and returns
    `(now, obs_groups, rewards [E], terminated, truncated, info_rows [E][K])`, exactly what
    scripted_policy + tick + observe_many + `Judgement.one_world` give.
    """

    def __init__(self, core, groups, scripted=None):
        self.core = core
        self.groups = [list(g) for g in groups]
        self.observers = [e for g in self.groups for e in g]
        self.apf_scripted = core.config.intruder_policy == "apf"
        # The scripted entities whose actions `_view` works out (all of them for the env).
        self.scripted = core.scripted if scripted is None else list(scripted)
        # World.cache entry of this stepper's views (what they hold depends on groups and scripted).
        self.key = _KEY if scripted is None else (_KEY, tuple(map(tuple, self.groups)), tuple(self.scripted))

    def for_process(self, e: int) -> EncircleOneProcess:
        """The one-world pieces the runtime process of entity `e` needs (see that class)."""
        return EncircleOneProcess(self.core, e)

    def observe(self, world: World) -> list:
        return self._view(world).obs

    def _view(self, world: World, rows: list | None = None) -> _View:
        """The view of `world`, computed on first use and cached on it (`rows`: world 0's
        entity rows as Python floats, when the caller holds them)."""
        v = world.cache.get(self.key)
        if v is not None:
            return v
        core = self.core
        g = core.geometry(world, rows)
        # Every arctan2 of this World in one call: observation bearings, then the APF's.
        ys, xs = core.bearing_args(g, self.observers)
        along = []
        if self.apf_scripted:
            p = core.apf
            for e in self.scripted:
                fwd, lat = apf_heading_scalar(g.x[e], g.y[e], g.r2[e], core.apf_threats(g, e), g.c[e], g.s[e], p)
                along.append(fwd)
                ys.append(lat)
                xs.append(fwd)
        bearing = iter(np.arctan2(ys, xs).tolist())
        obs = []
        for group in self.groups:
            obs.append(core.observations(g, group, bearing)[0])
        scripted = None
        if self.apf_scripted:
            scripted = []
            for e, a, err in zip(self.scripted, along, bearing):
                scripted.append(apf_finish_scalar(a, err, g.om[e], p))
        v = world.cache[self.key] = _View(g, obs, scripted)
        return v

    # -- the tick ----------------------------------------------------------------------------
    def step(self, world: World, full: np.ndarray):
        """One tick of `world` under `full` (see the class docstring for what it returns)."""
        view = self._view(world)
        core = self.core
        if view.scripted is not None:
            for e, u in zip(self.scripted, view.scripted):
                full[0, e] = u  # float32 rounding, as scripted_policy's float32 array
        else:
            for e in self.scripted:
                full[:, e] = core.scripted_policy(world, e, None)
        g = view.geom
        new = step_rows_scalar(g.rows, full.tolist()[0], core.limit_rows, core.dt, core.half, g.c, g.s)
        now = world.advanced(ScalarLanes.pack_rows(new))
        nv = self._view(now, new)
        rew, term, trunc, _, info_rows = core.referee(nv.geom, int(now.t[0]))
        return now, nv.obs, rew, term, trunc, info_rows


class EncircleOneProcess:
    """What the runtime process of one entity does at W = 1, with as few numpy calls as the bits allow.

    * `judge(now)`: `Encircle.judge` on the joint truth `now` (every entity active) as
      `(rewards [E], terminated, truncated, outcome [O])` Python values; the geometry stays
      in `now.cache`, for `observe` when the view is the truth and for `step_own`.
    * `observe(view)`: `observe(view, e, age)` `[1, obs_dim]` float32, for a view in which
      every entity is active and known (`age >= 0`).
    * `scripted(view)`: `scripted_policy(view, e, None)` `[1, 2]` float32 of the APF intruder
      (None for a random intruder or a non-scripted entity: call the scenario).
    * `step_own(now, u)`: `step_entities` of row `e` of a judged `now` under `u` (2 floats),
      as the new row (5 floats).
    """

    def __init__(self, core, e: int):
        self.core, self.e = core, e
        apf = core.config.intruder_policy == "apf" and e in core.scripted
        self.one = EncircleOneWorld(core, [(e,)], scripted=[e] if apf else [])
        self.apf = apf
        self.lim = [core.limit_rows[e]]

    def judge(self, now: World):
        rew, term, trunc, outcome, _ = self.core.referee(self.core.geometry(now), int(now.t[0]))
        return rew, term, trunc, list(map(float, outcome))

    def observe(self, view: World) -> np.ndarray:
        return self.one._view(view).obs[0]

    def scripted(self, view: World):
        if not self.apf:
            return None
        return np.array(self.one._view(view).scripted, dtype=_F32)

    def step_own(self, now: World, u) -> list:
        core, e = self.core, self.e
        g = core.geometry(now)
        return step_rows_scalar([g.rows[e]], [u], self.lim, core.dt, core.half, [g.c[e]], [g.s[e]])[0]

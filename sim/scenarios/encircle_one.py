"""encircle_v0's one-world fast path: a whole ParallelEnv tick in plain Python floats.

The ParallelEnv (W = 1) spends its time in calls, not arithmetic: the lane-generic pure
functions of `sim.scenarios.encircle_v0` (scripted APF, `step_entities`, `judge`,
`observe_many`, `Judgement.one_world`) each pay their own setup and numpy round trips. This
module does the same tick in one pass over small lists, with numpy only where the bits
require it (cos/sin of the headings and every arctan2 — one batched call each, as the lanes
do — and the float32 rounding of actions and observations).

It is a second implementation of the same math, so it copies `encircle_v0` operation for
operation (same expressions, same left-to-right folds, same selections): every value equals
the general path's bit for bit. `tests/sim/test_encircle_one.py` holds the two together over
random rollouts of several team sizes, with entities leaving and rejoining. When you change
the scenario's math, change it here too (or return None from `Encircle.one_world_stepper`
to switch this path off).

Scope: every entity active (the ParallelEnv falls back to the general path otherwise),
no observation slots (`obs_teammates` / `obs_intruders` left at their defaults).

The distributed runtime at W = 1 uses the same pieces one process at a time
(`EncircleOneWorld.for_process`, see `EncircleOneProcess`): the referee on the joint truth,
the observation and scripted action of one entity from its view, and the step of its own
row. `tests/agents/test_tick_one_world.py` holds those against the general functions.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from sim.core import World
from sim.kinematics import _step_rows_scalar
from sim.policies import apf_finish_scalar, apf_heading_scalar

_F32 = np.float32
_INF = math.inf
_add, _sub, _mul = operator.add, operator.sub, operator.mul
_KEY = "encircle_one"  # World.cache entry: this module's view of a World
_GEOM = "encircle_one_geom"  # World.cache entry: its geometry (`EncircleOneWorld._geometry`)


class _View:
    """What the fast path knows of one World: its rows, cos/sin of the headings, the
    observations of each agent group and the scripted intruders' actions (from the truth)."""

    __slots__ = ("rows", "c", "s", "obs", "scripted")

    def __init__(self, rows, c, s, obs, scripted):
        self.rows, self.c, self.s, self.obs, self.scripted = rows, c, s, obs, scripted


class EncircleOneWorld:
    """The one-world tick of an `Encircle` scenario for the ParallelEnv.

    `observe(world)` gives the observations of every agent group (`[k, obs_dim]` float32 per
    group of `groups`); `step(world, full)` runs the tick under `full [1, E, 2]` float32
    (agents' rows filled, scripted rows overwritten here) and returns
    `(now, obs_groups, rewards [E], terminated, truncated, info_rows [E][K])`, exactly what
    scripted_policy + tick + observe_many + `Judgement.one_world` give.
    """

    def __init__(self, core, groups, scripted=None):
        c = core.config
        self.core, self.cfg = core, c
        self.groups = [list(g) for g in groups]
        self.E = E = core.n_entities
        self.D, self.I = core.def_idx, core.int_idx
        self.pairs = [(i, j) for i in range(E) for j in range(i + 1, E)]
        self.zeros, self.halves = [[0.0] * E] * E, [core.half] * E
        self.lims, self.dt, self.half = core._lim_rows, core.dt, core.half
        self.apf = core._apf
        self.apf_scripted = c.intruder_policy == "apf"
        # The scripted entities whose actions `_build` works out (all of them for the env).
        self.scripted = core.scripted if scripted is None else list(scripted)
        # Per observer: teammates, opponents with their velocity normalizers, v_max.
        self.mates, self.opps, self.vn, self.vmax = core._mates, core._opps, core._vn, core._vmax
        self.coll_of = core._coll_of
        # The same values as observe_many's (core.diag is a numpy float: its inverse as a Python float).
        self.inv_h, self.inv_diag, self.inv_pi = 1.0 / core.half, float(1.0 / core.diag), 1.0 / np.pi
        self.max_steps = core.max_steps
        # World.cache entry of this stepper's views (what they hold depends on groups and scripted).
        self.key = _KEY if scripted is None else (_KEY, tuple(map(tuple, self.groups)), tuple(self.scripted))

    # -- a World's view ------------------------------------------------------------------
    def _view(self, world: World) -> _View:
        v = world.cache.get(self.key)
        if v is None:
            geom = world.cache.get(_GEOM)  # the referee's, when it judged this World
            v = world.cache[self.key] = self._build(geom[0] if geom else world.ent.tolist()[0], geom and geom[1])
        return v

    def for_process(self, e: int) -> EncircleOneProcess:
        """The one-world pieces the runtime process of entity `e` needs (see that class)."""
        return EncircleOneProcess(self.core, e)

    def observe(self, world: World) -> list:
        return self._view(world).obs

    def _geometry(self, rows):
        """Per entity x, y, v, psi, om, c, s, vx, vy, r2, gap; pairwise d (as `_Geom`, whose
        elementwise maps are reused here: they run in C, with no per-entity bytecode)."""
        x, y, v, psi, om = zip(*rows)
        a = np.array(psi, dtype=np.float64)
        c, s = np.cos(a).tolist(), np.sin(a).tolist()
        sqrt = math.sqrt
        d = list(map(list.copy, self.zeros))
        for i, j in self.pairs:
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            d[i][j] = d[j][i] = sqrt(dx * dx + dy * dy)
        r2 = list(map(_add, map(_mul, x, x), map(_mul, y, y)))
        gap = list(map(_sub, self.halves, map(max, map(abs, x), map(abs, y))))
        return x, y, v, psi, om, c, s, list(map(_mul, v, c)), list(map(_mul, v, s)), r2, gap, d

    def _build(self, rows, geom=None) -> _View:
        """The view of a World with entity rows `rows` (lists of Python floats); `geom` is
        `_geometry(rows)` when the caller already has it."""
        x, y, v, psi, om, c, s, vx, vy, r2, gap, d = geom or self._geometry(rows)
        # Every arctan2 of this World in one call: observation bearings, then the APF's.
        ys, xs = [], []
        mates, opps = self.mates, self.opps
        obs_es = [i for g in self.groups for i in g]
        for i in obs_es:
            ci, si, xi, yi = c[i], s[i], x[i], y[i]
            for j in mates[i] + opps[i]:
                dx = x[j] - xi
                dy = y[j] - yi
                ys.append(ci * dy - si * dx)
                xs.append(ci * dx + si * dy)
        apf = []
        if self.apf_scripted:
            p = self.apf
            for e in self.scripted:
                threats = [(x[e] - x[i], y[e] - y[i], d[i][e], True) for i in self.D]
                along, across = apf_heading_scalar(x[e], y[e], r2[e], threats, c[e], s[e], p)
                apf.append(along)
                ys.append(across)
                xs.append(along)
        bearing = np.arctan2(ys, xs).tolist()
        # Observations, as `Encircle.observe_many` with everyone known and no slots.
        inv_h, inv_diag, inv_pi, vmaxs, vns = self.inv_h, self.inv_diag, self.inv_pi, self.vmax, self.vn
        b = 0
        obs = []
        for group in self.groups:
            out = []
            for i in group:
                ci, si, vmax, di, vi, vxi, vyi = c[i], s[i], vmaxs[i], d[i], v[i], vx[i], vy[i]
                f = [x[i] * inv_h, y[i] * inv_h, vxi / vmax, vyi / vmax, psi[i] * inv_pi]
                for j in mates[i]:
                    f += (di[j] * inv_diag, bearing[b] * inv_pi, (v[j] - vi) / vmax)
                    b += 1
                for j, vn in zip(opps[i], vns[i]):
                    dvx = vx[j] - vxi
                    dvy = vy[j] - vyi
                    f += (di[j] * inv_diag, bearing[b] * inv_pi, (ci * dvx + si * dvy) / vn, (ci * dvy - si * dvx) / vn)
                    b += 1
                f.append(gap[i] * inv_h)
                out.append(f)
            # Rounding to float32 is monotonic and keeps ±1, so clipping after it is the same.
            arr = np.array(out, dtype=_F32)
            np.minimum(arr, 1.0, out=arr)
            obs.append(np.maximum(arr, -1.0, out=arr))
        scripted = None
        if self.apf_scripted:
            p = self.apf
            scripted = [
                apf_finish_scalar(along, err, om[e], p) for e, along, err in zip(self.scripted, apf, bearing[b:])
            ]
        return _View(rows, c, s, obs, scripted)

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
        new = _step_rows_scalar(view.rows, full.tolist()[0], self.lims, self.dt, self.half, view.c, view.s)
        now = world.advanced(np.array([new], dtype=np.float64))
        geom = self._geometry(new)
        nv = now.cache[self.key] = self._build(new, geom)
        rew, term, trunc, info, _ = self._judge(geom, int(now.t[0]))
        return now, nv.obs, rew, term, trunc, info

    def _judge(self, geom, t: int):
        """`Encircle.judge` (all entities active) then `Judgement.one_world`, in Python;
        also the outcome columns (`outcome_keys` order) as `Judgement.outcome` holds them.

        The folds of `_events_all_active` written as plain loops: `h | (q < d_saf)` over
        partners is "any", `minimum(acc, q)` from inf is `if q < acc: acc = q` (min keeps its
        first argument unless the second is smaller), `all_` of the ring tests is cleared by
        any failing one.
        """
        cfg, D, I, mates = self.cfg, self.D, self.I, self.mates
        n, m = len(D), len(I)
        d, r2, gap = geom[11], geom[9], geom[10]
        d_saf, d_cap = cfg.d_saf, cfg.d_cap
        coll = []
        for de, partners in zip(d, self.coll_of):
            h = False
            for j in partners:
                if de[j] < d_saf:
                    h = True
                    break
            coll.append(h)
        # Per defender: its ring test against each intruder, R1 (nearest intruder) and the
        # spacing part of R4 (nearest teammate); capture of each intruder by every defender.
        ringcap, r1s, r4s = [], [], []
        captured = [True] * m
        lam1, lam5, cap = -cfg.lambda1, cfg.lambda5, cfg.r4_spread_cap
        for i in D:
            di, nearest, spread, inside = d[i], _INF, _INF, True
            for k, a in enumerate(I):
                q = di[a]
                if not (q >= d_saf and q <= d_cap):
                    inside = captured[k] = False
                if q < nearest:
                    nearest = q
            for j in mates[i]:
                if di[j] < spread:
                    spread = di[j]
            ringcap.append(inside)
            r1s.append((nearest if nearest < _INF else 0.0) * lam1)
            r4s.append(((cap if cap < spread else spread) if spread < _INF else 0.0) * lam5)
        ringcap += captured
        # Intrusion, and the team terms summed over intruders: R2, R3 and R4's variance part.
        intrusion = False
        r2t = r3t = var = 0.0
        cnt = float(n)
        r = list(map(math.sqrt, r2))
        d0, dzone, r3min = d[D[0]], cfg.d_safe_zone, cfg.r3_d_min
        for a in I:
            ra = r[a]
            if ra <= cfg.r_asset:
                intrusion = True
            total = d0[a]
            for i in D[1:]:
                total = total + d[i][a]
            mean = total / cnt
            q = d0[a] - mean
            total = q * q
            for i in D[1:]:
                q = d[i][a] - mean
                total = total + q * q
            var = var + total / cnt
            deep = dzone - ra
            r2t = r2t + (deep if not 0.0 > deep else 0.0)
            ga = gap[a]
            r3t = r3t + (1.0 / (ga if not r3min > ga else r3min) if ra > dzone else 0.0)
        # `judge`: events, then the reward terms (r1 + r2 + r3 + r4 + r5, left to right).
        collision = any(coll[:n])
        success = all(captured) and not (collision or intrusion)
        terminated = success or collision or intrusion
        truncated = t >= self.max_steps and not terminated
        r2t = r2t * -cfg.lambda2
        r3t = r3t * cfg.lambda3
        r4_team = var * -cfg.lambda4
        team5 = (cfg.R_capture if success else 0.0) - (cfg.R_intrusion if intrusion else 0.0)
        r_coll = cfg.R_collision
        fs, fi, ft = float(success), float(intrusion), float(truncated)
        rew, info = [], []
        for i in D:
            q1, q4, q5 = r1s[i], r4_team + r4s[i], team5 - (r_coll if coll[i] else 0.0)
            rew.append((((q1 + r2t) + r3t) + q4) + q5)
            info.append([fs, float(coll[i]), fi, ft, float(ringcap[i]), q1, r2t, r3t, q4, q5])
        as_agents = cfg.intruders_as_agents
        if as_agents:
            team5i = (cfg.R_intrusion if intrusion else 0.0) - (cfg.R_capture if success else 0.0)
            lam_i = -cfg.intruder_lambda
        for a in I:
            q1, q5 = (r[a] * lam_i, team5i - (r_coll if coll[a] else 0.0)) if as_agents else (0.0, 0.0)
            rew.append((((q1 + 0.0) + 0.0) + 0.0) + q5)
            info.append([fs, float(coll[a]), fi, ft, float(ringcap[a]), q1, 0.0, 0.0, 0.0, q5])
        # success, collision, intrusion, timeout, capture_time (judge's `where(success, t * dt, nan)`).
        outcome = [fs, float(collision), fi, ft, t * self.dt if success else math.nan]
        return rew, terminated, truncated, info, outcome


class EncircleOneProcess:
    """What the runtime process of one entity does at W = 1, in plain Python (bit for bit).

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
        self.e = e
        apf = core.config.intruder_policy == "apf" and e in core.scripted
        self.one = EncircleOneWorld(core, [(e,)], scripted=[e] if apf else [])
        self.apf = apf
        self.lim = [core._lim_rows[e]]

    def _geom(self, world: World):
        g = world.cache.get(_GEOM)
        if g is None:
            rows = world.ent.tolist()[0]
            g = world.cache[_GEOM] = (rows, self.one._geometry(rows))
        return g

    def judge(self, now: World):
        rew, term, trunc, _, outcome = self.one._judge(self._geom(now)[1], int(now.t[0]))
        return rew, term, trunc, outcome

    def observe(self, view: World) -> np.ndarray:
        return self.one._view(view).obs[0]

    def scripted(self, view: World):
        if not self.apf:
            return None
        return np.array(self.one._view(view).scripted, dtype=_F32)

    def step_own(self, now: World, u) -> list:
        rows, g = self._geom(now)
        e = self.e
        return _step_rows_scalar([rows[e]], [u], self.lim, self.one.dt, self.one.half, [g[5][e]], [g[6][e]])[0]

"""avoid_v0: cooperative collision avoidance on the way to goals (papers 001_19d90ef1dd093737, 003_adb698cb6d052c21).

| | |
|---|---|
| Agents | `uav_0 … uav_{N-1}` (defaults N = 6, 4 obstacles: the papers' comparison case); the last `n_scripted` fly the scripted policy instead |
| Entities | the N UAVs; static obstacles and goals live in `World.static` (`obstacles [W, M, 3]` x, y, r; `goals [W, N, 2]`) |
| Entity row | `x, y, v, psi, omega, dpsi, dv, arrived, path, time, hits_uav, hits_obs` (m, m, m/s, rad, rad/s, the last heading step in {-1, 0, 1}, the last speed step, 0/1, m flown, s flown, collision counts); float64 |
| Action | `Discrete(9)` as one column holding the index `a = 3·i_ψ + i_v`: `Δψ = (i_ψ - 1)·15°`, `Δv = (i_v - 1)·3 m/s` (action 4 keeps course and speed) |
| Observation | `Box(-1, 1, (4 + 6K,), float32)`, 52 for K = 8 sectors (below) |
| State | `Box(-1, 1, (8N + 3M,), float32)`: per UAV `x/h, y/h, v/v_max, cos ψ, sin ψ, (g_x - x)/2h, (g_y - y)/2h, arrived`, ego first, then per obstacle `x/h, y/h, r/h` |
| Episode | ends when every UAV has arrived (terminated; with `terminate_on_collision` also at the first collision) or after 500 ticks (truncated) |

**Kinematics**: one decision per Δt = 1 s (the papers' 500-step episodes and the random
baseline's 436 s of flight need Δt ≥ 0.87 s). Each tick the UAV first changes heading by Δψ
(wrapped to [-π, π]) and speed by Δv (clipped to [v_min, v_max] = [0, 25] m/s), then flies
the tick straight at the new ones; positions are clamped to the 1 km × 1 km arena (a wall).
`path` adds the distance actually flown, `time` adds Δt, until the UAV has arrived. A UAV
that has **arrived** stops (v = 0) where it is and stays there as an obstacle for the others.

**Spawn and goals**: UAV i starts on a ring of radius U(380, 420) m around the centre, one
angular sector each (|jitter| ≤ a quarter sector), heading at its goal ± 0.3 rad at 15 m/s;
its goal is on the same ring across the centre (± 0.25 rad, one sector each), so straight flights
are ≈ 800 m and ≈ 55 s at cruise speed (the papers' 804–820 m, 52.7–58.6 s) and every path
crosses the others near the centre. Obstacles (radius 25 m) sit one sector each on a ring
of 60–220 m around the centre, in the way. Deterministic from (seed, world, episode).

**Referee** (on the joint truth, every process the same): between the state before and
after the tick each UAV flew a straight segment, and the referee tests the closest approach
on it, so a fast UAV cannot jump through a goal or another UAV:
* *arrival*: the segment came within R_g = 20 m of the UAV's goal;
* *UAV conflict*: the relative segment of two UAVs (at least one still flying) came within
  R_c = 15 m; an arrived UAV is one of them (an obstacle that is a UAV);
* *obstacle conflict*: the segment came within R_c of an obstacle's surface.
A conflict that starts this tick (the pair was farther than R_c before it) counts one
collision in each UAV's `hits_*` column. Success: every (active) UAV arrived and no
collision in the whole episode.

**Rewards** (per flying UAV, the papers' five terms, constants in the config):
r_goal = C_g on arrival; r_dist = C_d·(D_g(t-1) - D_g(t))/(v_max Δt) (in [-C_d, C_d]);
r_head = C_h·cos φ_g (φ_g: goal bearing from the nose, after the tick); r_coll = C_uav while
in a UAV conflict + C_obs while in an obstacle conflict (each tick of conflict, as the papers'
state test); r_smooth = C_s·(|i_ψ(t) - i_ψ(t-1)| + |i_v(t) - i_v(t-1)|), the changes of the
heading and speed steps counted in steps (C_s < 0 penalizes zig-zag). Arrived (before the
tick) and inactive UAVs get 0.

**Observation of UAV i** (all in [-1, 1]): own `v/v_max, ψ/π, D_g/diag, φ_g/π`; then for
each of K = 8 sectors of 45° around the nose (sector 0 centred ahead, counter-clockwise)
`v_j/v_max, (ψ_j - ψ_i)/π, 1 - D_j/R_s, φ_j/π` of the nearest flying UAV in it (the most
threatening: nearest, ties to the lower index) and `1 - D_o/R_s, φ_o/π` of the nearest
obstacle surface in it (obstacles and arrived UAVs); R_s = 250 m sensing range. An empty
sector, a UAV beyond R_s, inactive or never heard of (`age < 0`) reads as zeros: distances
are encoded as proximity `1 - D/R_s` so that zero padding means "nothing near" (the papers
zero-pad; they do not say how distances are scaled).

**Scripted policy** (for the UAVs that are not agents): "greedy" turns toward the goal
whenever it is more than half a heading step off the nose and holds 15 m/s; "random" picks
one of the 9 actions uniformly.

**Info per agent**: `arrived, conflict_uav, conflict_obs, r_goal, r_dist, r_head, r_coll,
r_smooth, success, timeout`. **Outcome per episode**: `success, collisions_uav` (pairs),
`collisions_obstacle, arrived` (UAVs), `timeout, path_length, flight_time` (means over the
UAVs) and `path_length_i, flight_time_i` per UAV (m and s flown until arrival or the end).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fedmarl.sim import rng as _rng
from fedmarl.sim.core import Judgement, Scenario, World, check_fields, require
from fedmarl.sim.policies import random_action
from gymnasium import spaces

X, Y, V, PSI, OMEGA, DPSI, DV, ARRIVED, PATH, TIME, HITS_UAV, HITS_OBS = range(12)
AVOID_DIM = 12
_PI = np.pi
_TWO_PI = 2.0 * np.pi
_F32 = np.float32


@dataclass(frozen=True, kw_only=True)
class AvoidConfig:
    """Every keyword `fedmarl.sim.make("avoid_v0", ...)` accepts. Paper numbers from 001 / 003."""

    n_uavs: int = 6
    """UAVs, each with its own goal; the papers fly 2–6 (6 in their comparison table), more are allowed."""
    n_obstacles: int = 4
    """Static circular obstacles (4 in the papers' comparison table); 0 is allowed."""
    obstacle_radius: float = 25.0
    """Obstacle radius in m; chosen: a building block, small beside the 1 km arena."""
    n_scripted: int = 0
    """The last n_scripted UAVs fly `scripted` instead of being agents."""
    scripted: str = "greedy"
    """Scripted UAV controller: "greedy" (turn to the goal, hold cruise speed) or "random"."""
    terminate_on_collision: bool = False
    """End the episode at the first collision; off by default, as the papers' random baseline flies on (436 s)."""

    arena_size: float = 1000.0
    """Side of the square walled arena in m; chosen so that the papers' ≈ 800 m flights cross it."""
    dt: float = 1.0
    """Seconds per tick (one decision); 500 ticks cover the random baseline's 436 s of flight."""
    max_steps: int = 500
    """Episode limit in ticks (paper 001, Table 1)."""
    v_max: float = 25.0
    """Top speed in m/s (paper 003)."""
    v_min: float = 0.0
    """Lowest speed in m/s; chosen 0: a multirotor may stop and wait."""
    v_init: float = 15.0
    """Speed at spawn in m/s; chosen so a straight 800 m flight takes ≈ 55 s, as the papers report."""
    heading_step_deg: float = 15.0
    """Heading change of one action step in degrees (paper 003)."""
    speed_step: float = 3.0
    """Speed change of one action step in m/s (paper 003)."""
    R_c: float = 15.0
    """Safety radius in m: closer to another UAV or an obstacle's surface is a collision (paper 003)."""
    R_g: float = 20.0
    """Goal radius in m; chosen: a bit less than a tick of flight at top speed (the segment test catches fly-throughs)."""
    sense_range: float = 250.0
    """Sensing range R_s in m of the sector observation; chosen: 5 s of head-on closing at top speed."""
    n_sectors: int = 8
    """Sectors K of the observation (paper 003); the observation has 6K + 4 inputs."""

    spawn_r_min: float = 380.0
    """Inner radius in m of the ring that spawns and goals lie on."""
    spawn_r_max: float = 420.0
    """Outer radius in m of that ring (80 m inside the walls)."""
    spawn_heading_noise: float = 0.3
    """UAVs start heading at their goal ± this many rad."""
    goal_angle_noise: float = 0.25
    """A goal lies across the centre from its spawn ± this many rad (and ± a quarter sector at most)."""
    obstacle_r_min: float = 60.0
    """Obstacles' centres lie at least this many m from the arena centre."""
    obstacle_r_max: float = 220.0
    """... and at most this many m, so they stand in the crossing paths but clear of spawns and goals."""
    greedy_speed: float = 15.0
    """Cruise speed in m/s the greedy scripted policy holds."""

    C_g: float = 10.0
    """Goal reward on arrival; chosen with the others so a clean flight sums to ≈ 43, the papers' MAD3QN average reward."""
    C_d: float = 1.0
    """Weight of the distance incentive (D_g(t-1) - D_g(t))/(v_max Δt): ≈ 31 over an 800 m flight."""
    C_h: float = 0.02
    """Weight of the heading guidance C_h·cos φ_g per tick: ≈ 1 over a 55 s flight."""
    C_uav: float = -20.0
    """Penalty per tick in a UAV conflict (within R_c); twice the goal reward."""
    C_obs: float = -20.0
    """Penalty per tick in an obstacle conflict (within R_c of the surface)."""
    C_s: float = -0.05
    """Smoothness weight per step of change of the heading or speed step (penalty when < 0)."""

    def __post_init__(self):
        check_fields(self)
        require(self.n_uavs >= 1, self, "n_uavs", "need at least one UAV")
        require(self.n_obstacles >= 0, self, "n_obstacles", "must be >= 0")
        require(
            0 <= self.n_scripted <= self.n_uavs - 1,
            self,
            "n_scripted",
            "must be in [0, n_uavs - 1]: at least one UAV is an agent",
        )
        require(self.scripted in ("greedy", "random"), self, "scripted", 'expected "greedy" or "random"')
        for name in (
            "arena_size",
            "dt",
            "v_max",
            "heading_step_deg",
            "speed_step",
            "R_c",
            "R_g",
            "sense_range",
            "obstacle_radius",
        ):
            require(getattr(self, name) > 0, self, name, "must be > 0")
        require(self.max_steps >= 1, self, "max_steps", "must be >= 1")
        require(self.n_sectors >= 1, self, "n_sectors", "must be >= 1")
        require(0 <= self.v_min < self.v_max, self, "v_min", "needs 0 <= v_min < v_max")
        require(self.v_min <= self.v_init <= self.v_max, self, "v_init", "must be in [v_min, v_max]")
        require(self.v_min <= self.greedy_speed <= self.v_max, self, "greedy_speed", "must be in [v_min, v_max]")
        require(self.heading_step_deg < 180, self, "heading_step_deg", "must be < 180")
        half = self.arena_size / 2
        require(
            0 < self.spawn_r_min <= self.spawn_r_max < half,
            self,
            "spawn_r_min",
            f"needs 0 < spawn_r_min <= spawn_r_max < {half}",
        )
        require(
            0 <= self.obstacle_r_min <= self.obstacle_r_max,
            self,
            "obstacle_r_min",
            "needs 0 <= obstacle_r_min <= obstacle_r_max",
        )
        clear = self.spawn_r_min - self.obstacle_r_max - self.obstacle_radius
        require(
            clear > self.R_c + self.R_g,
            self,
            "obstacle_r_max",
            "obstacles must stay clear of the spawn/goal ring by more than R_c + R_g",
        )
        # Sector spawning: neighbours are at least half a sector apart on the inner ring.
        if self.n_uavs > 1:
            gap = 2 * self.spawn_r_min * np.sin(_PI / (2 * self.n_uavs))
            require(
                gap > 2 * self.R_c,
                self,
                "n_uavs",
                f"too many UAVs for the spawn ring: neighbours would start {gap:.1f} m apart",
            )
        require(self.spawn_heading_noise >= 0, self, "spawn_heading_noise", "must be >= 0")
        require(self.goal_angle_noise >= 0, self, "goal_angle_noise", "must be >= 0")


def _seg_dist(p0, p1, q):
    """Distance from point(s) `q` to the segment(s) `p0 → p1` (last axis x, y), elementwise."""
    d = p1 - p0
    w = q - p0
    dd = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    tau = (w[..., 0] * d[..., 0] + w[..., 1] * d[..., 1]) / np.where(dd > 0.0, dd, 1.0)
    tau = np.where(dd > 0.0, np.clip(tau, 0.0, 1.0), 0.0)
    ex = p0[..., 0] + tau * d[..., 0] - q[..., 0]
    ey = p0[..., 1] + tau * d[..., 1] - q[..., 1]
    return np.sqrt(ex * ex + ey * ey)


def _wrap(a):
    """Angles to [-π, π] (elementwise, the same bits for any array shape)."""
    return a - _TWO_PI * np.rint(a * (1.0 / _TWO_PI))


def _cos_sin(a):
    # Contiguous inputs, so that numpy runs the same loop for one world and for W.
    a = np.ascontiguousarray(a)
    return np.cos(a), np.sin(a)


def _arctan2(y, x):
    return np.arctan2(np.ascontiguousarray(y), np.ascontiguousarray(x))


class Avoid(Scenario):
    """avoid_v0 as pure functions; see the module docstring for the card."""

    name = "avoid_v0"
    config_cls = AvoidConfig
    mortal = True  # an arrived UAV leaves the ParallelEnv's agents (its task is done)

    def __init__(self, config: AvoidConfig):
        super().__init__(config)
        c = config
        n, m = c.n_uavs, c.n_obstacles
        self.n_uav, self.n_obs = n, m
        self.entities = [f"uav_{i}" for i in range(n)]
        self.teams = ["uav"] * n
        self.learning = list(range(n - c.n_scripted))
        self.entity_dim = AVOID_DIM
        self.act_dim = 1
        self.dt = c.dt
        self.max_steps = c.max_steps
        self.half = c.arena_size / 2
        self.diag = c.arena_size * np.sqrt(2.0)
        self.dpsi = np.deg2rad(c.heading_step_deg)
        self.K = c.n_sectors
        self.outcome_keys = [
            "success",
            "collisions_uav",
            "collisions_obstacle",
            "arrived",
            "timeout",
            "path_length",
            "flight_time",
        ]
        self.outcome_keys += [f"path_length_{i}" for i in range(n)] + [f"flight_time_{i}" for i in range(n)]
        self.info_keys = [
            "arrived",
            "conflict_uav",
            "conflict_obs",
            "r_goal",
            "r_dist",
            "r_head",
            "r_coll",
            "r_smooth",
            "success",
            "timeout",
        ]
        obs = spaces.Box(-1.0, 1.0, (4 + 6 * self.K,), np.float32)
        act = spaces.Discrete(9)
        self._obs_spaces = [obs] * n
        self._act_spaces = [act] * n
        self.state_space = spaces.Box(-1.0, 1.0, (8 * n + 3 * m,), np.float32)
        self._eye = np.eye(n, dtype=bool)

    # -- reset ---------------------------------------------------------------------------------
    def reset(self, seed: int, worlds, episodes) -> World:
        """Fresh episodes for worlds `worlds[k]` at episode numbers `episodes[k]` (vectorized)."""
        c, n, m = self.config, self.n_uav, self.n_obs
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        episodes = np.broadcast_to(np.asarray(episodes, dtype=np.int64), worlds.shape)
        keys = _rng.world_keys(seed, worlds, episodes)
        u = _rng.uniforms(keys, 2 + 5 * n + 2 * m)
        k = len(worlds)
        sector = _TWO_PI / n
        q = 0.5 * sector  # |jitter| <= a quarter sector: sectors never overlap
        idx = np.arange(n)
        theta = u[:, :1] * _TWO_PI + idx * sector + (u[:, 1 : 1 + n] - 0.5) * q
        r0 = c.spawn_r_min + u[:, 1 + n : 1 + 2 * n] * (c.spawn_r_max - c.spawn_r_min)
        q_goal = min(q, 2.0 * c.goal_angle_noise)  # goals across the centre, at most this far off
        phi = theta + _PI + (u[:, 1 + 2 * n : 1 + 3 * n] - 0.5) * q_goal
        r1 = c.spawn_r_min + u[:, 1 + 3 * n : 1 + 4 * n] * (c.spawn_r_max - c.spawn_r_min)
        ent = np.zeros((k, n, AVOID_DIM))
        ent[:, :, X], ent[:, :, Y] = r0 * np.cos(theta), r0 * np.sin(theta)
        goals = np.stack([r1 * np.cos(phi), r1 * np.sin(phi)], axis=-1)
        to_goal = np.arctan2(goals[..., 1] - ent[:, :, Y], goals[..., 0] - ent[:, :, X])
        ent[:, :, PSI] = _wrap(to_goal + (2 * u[:, 1 + 4 * n : 1 + 5 * n] - 1) * c.spawn_heading_noise)
        ent[:, :, V] = c.v_init
        o = 1 + 5 * n
        obstacles = np.zeros((k, m, 3))
        if m:
            osec = _TWO_PI / m
            ang = u[:, o : o + 1] * _TWO_PI + np.arange(m) * osec + (u[:, o + 1 : o + 1 + m] - 0.5) * (0.5 * osec)
            rad = c.obstacle_r_min + u[:, o + 1 + m : o + 1 + 2 * m] * (c.obstacle_r_max - c.obstacle_r_min)
            obstacles[..., 0], obstacles[..., 1] = rad * np.cos(ang), rad * np.sin(ang)
            obstacles[..., 2] = c.obstacle_radius
        static = {"key": keys, "goals": goals, "obstacles": obstacles}
        return World(ent, np.zeros(k, dtype=np.int64), static, np.ones((k, n), dtype=bool))

    # -- dynamics ------------------------------------------------------------------------------
    def action_steps(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The heading and speed steps `(s_ψ, s_v)`, each in {-1, 0, 1}, of action indices
        `[..., 1]` (rounded and clipped to 0..8; NaN reads as 4, keep course and speed)."""
        a = np.asarray(actions, dtype=np.float64)[..., 0]
        a = np.clip(np.rint(np.where(np.isnan(a), 4.0, a)), 0.0, 8.0)
        i_psi = np.floor(a / 3.0)
        return i_psi - 1.0, a - 3.0 * i_psi - 1.0

    def step_entities(self, ent: np.ndarray, idx, actions: np.ndarray, world: World) -> np.ndarray:
        """Own dynamics of UAVs `idx`: `ent [W, k, 12]`, `actions [W, k, 1]` -> `[W, k, 12]`.

        Elementwise per row; an arrived UAV's row does not change.
        """
        c = self.config
        s_psi, s_v = self.action_steps(actions)
        psi = _wrap(ent[..., PSI] + s_psi * self.dpsi)
        v = np.clip(ent[..., V] + s_v * c.speed_step, c.v_min, c.v_max)
        cs, sn = _cos_sin(psi)
        h = self.half
        x = np.clip(ent[..., X] + (v * cs) * c.dt, -h, h)
        y = np.clip(ent[..., Y] + (v * sn) * c.dt, -h, h)
        dx, dy = x - ent[..., X], y - ent[..., Y]
        new = ent.copy()
        new[..., X], new[..., Y], new[..., V], new[..., PSI] = x, y, v, psi
        new[..., OMEGA] = s_psi * (self.dpsi / c.dt)
        new[..., DPSI], new[..., DV] = s_psi, s_v
        new[..., PATH] = ent[..., PATH] + np.sqrt(dx * dx + dy * dy)
        new[..., TIME] = ent[..., TIME] + c.dt
        return np.where(ent[..., ARRIVED : ARRIVED + 1] > 0.5, ent, new)

    # -- referee -------------------------------------------------------------------------------
    def judge(self, prev: World, now: World, actions: np.ndarray) -> Judgement:
        """Arrivals, collisions, rewards and ends on the joint truth (see the card)."""
        c, n = self.config, self.n_uav
        act = now.active
        p0, p1 = prev.ent[..., :2], now.ent[..., :2]
        goals, obst = now.static["goals"], now.static["obstacles"]
        was = prev.ent[..., ARRIVED] > 0.5  # arrived before this tick: static, done
        flying = act & ~was

        # Arrival: the segment flown this tick came within R_g of the goal.
        arrives = flying & (_seg_dist(p0, p1, goals) <= c.R_g)

        # UAV pairs: closest approach of the relative motion during the tick.
        r0 = p0[:, None, :, :] - p0[:, :, None, :]  # [W, i, j, 2]: j relative to i
        r1 = p1[:, None, :, :] - p1[:, :, None, :]
        d_pair = _seg_dist(r0, r1, np.zeros_like(r0))
        d_before = np.sqrt(r0[..., 0] * r0[..., 0] + r0[..., 1] * r0[..., 1])
        pair_ok = act[:, :, None] & act[:, None, :] & ~self._eye & ~(was[:, :, None] & was[:, None, :])
        conf_uav = pair_ok & (d_pair <= c.R_c)
        onset_uav = conf_uav & (d_before > c.R_c)

        # Obstacles: the segment against each obstacle's surface.
        oc, orad = obst[:, None, :, :2], obst[:, None, :, 2]
        d_obs = _seg_dist(p0[:, :, None, :], p1[:, :, None, :], oc) - orad  # [W, i, o]
        w0 = p0[:, :, None, :] - oc
        d_obs_before = np.sqrt(w0[..., 0] * w0[..., 0] + w0[..., 1] * w0[..., 1]) - orad
        conf_obs = flying[:, :, None] & (d_obs <= c.R_c)
        onset_obs = conf_obs & (d_obs_before > c.R_c)
        in_uav, in_obs = conf_uav.any(axis=2), conf_obs.any(axis=2)
        new_uav, new_obs = onset_uav.sum(axis=2), onset_obs.sum(axis=2)  # integer counts: exact

        # Rewards of the UAVs that flew this tick.
        g0, g1 = goals - p0, goals - p1
        dg0 = np.sqrt(g0[..., 0] * g0[..., 0] + g0[..., 1] * g0[..., 1])
        dg1 = np.sqrt(g1[..., 0] * g1[..., 0] + g1[..., 1] * g1[..., 1])
        cs, sn = _cos_sin(now.ent[..., PSI])
        cos_phi = (cs * g1[..., 0] + sn * g1[..., 1]) / np.maximum(dg1, 1e-9)
        smooth = np.abs(now.ent[..., DPSI] - prev.ent[..., DPSI]) + np.abs(now.ent[..., DV] - prev.ent[..., DV])
        zero = 0.0
        r_goal = np.where(arrives, c.C_g, zero)
        r_dist = np.where(flying, c.C_d * (dg0 - dg1) / (c.v_max * c.dt), zero)
        r_head = np.where(flying, c.C_h * cos_phi, zero)
        r_coll = np.where(in_uav, c.C_uav, zero) + np.where(in_obs, c.C_obs, zero)
        r_coll = np.where(flying, r_coll, zero)
        r_smooth = np.where(flying, c.C_s * smooth, zero)
        rewards = r_goal + r_dist + r_head + r_coll + r_smooth

        # The world after the referee: arrivals stop, collisions are counted.
        ent = now.ent.copy()
        ent[..., ARRIVED] = np.where(arrives, 1.0, ent[..., ARRIVED])
        for col in (V, OMEGA, DPSI, DV):
            ent[..., col] = np.where(arrives, 0.0, ent[..., col])
        ent[..., HITS_UAV] += np.where(act, new_uav, 0)
        ent[..., HITS_OBS] += np.where(act, new_obs, 0)
        world = now.replace(ent=ent)

        arrived = (ent[..., ARRIVED] > 0.5) & act
        any_act = act.any(axis=1)
        all_in = np.all(arrived | ~act, axis=1) & any_act
        hits_uav = np.where(act, ent[..., HITS_UAV], 0.0).sum(axis=1) / 2.0  # each pair counted by both
        hits_obs = np.where(act, ent[..., HITS_OBS], 0.0).sum(axis=1)
        success = all_in & (hits_uav + hits_obs == 0.0)
        terminated = all_in.copy()
        if c.terminate_on_collision:
            terminated |= ((new_uav + new_obs) * act).sum(axis=1) > 0
        truncated = (now.t >= self.max_steps) & ~terminated

        cnt = np.maximum(act.sum(axis=1), 1).astype(np.float64)
        path = np.where(act, ent[..., PATH], 0.0)
        time = np.where(act, ent[..., TIME], 0.0)
        outcome = {
            "success": success.astype(np.float64),
            "collisions_uav": hits_uav,
            "collisions_obstacle": hits_obs,
            "arrived": arrived.sum(axis=1).astype(np.float64),
            "timeout": truncated.astype(np.float64),
            "path_length": path.sum(axis=1) / cnt,  # sums of n values: the same order for any W
            "flight_time": time.sum(axis=1) / cnt,
        }
        for i in range(n):
            outcome[f"path_length_{i}"] = ent[:, i, PATH].copy()
        for i in range(n):
            outcome[f"flight_time_{i}"] = ent[:, i, TIME].copy()

        per = lambda b: np.broadcast_to(b[:, None], act.shape)  # noqa: E731  (world fact to every UAV)
        info_arr = np.stack(
            [
                arrived,
                in_uav & act,
                in_obs & flying,
                r_goal,
                r_dist,
                r_head,
                r_coll,
                r_smooth,
                per(success),
                per(truncated),
            ]
        ).astype(np.float64)
        return Judgement(world, rewards, terminated, truncated, outcome, dict(zip(self.info_keys, info_arr)), info_arr)

    def alive(self, world: World) -> np.ndarray:
        """`[W, N]`: a UAV that has arrived is out of the game (the ParallelEnv drops it)."""
        return world.ent[..., ARRIVED] < 0.5

    # -- observation ---------------------------------------------------------------------------
    def observe(self, view: World, e: int, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, 52]` float32: what UAV `e` sees, from `view` only (see the card)."""
        return self.observe_many(view, [e], age)[:, 0]

    def observe_many(self, view: World, es, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, k, 4 + 6K]` for UAVs `es`, all from the same `view`."""
        c, K = self.config, self.K
        es = np.asarray(es, dtype=np.intp).reshape(-1)
        ent = view.ent
        W, n = ent.shape[:2]
        known = view.active if age is None else view.active & (np.asarray(age) >= 0)
        me = ent[:, es]  # [W, k, D]
        cs, sn = _cos_sin(me[..., PSI])
        c_, s_ = cs[..., None], sn[..., None]
        x0, y0 = me[..., X : X + 1], me[..., Y : Y + 1]

        def body(dx, dy):
            """Distance and bearing from the nose of (dx, dy) offsets `[W, k, j]`."""
            return np.sqrt(dx * dx + dy * dy), _arctan2(c_ * dy - s_ * dx, c_ * dx + s_ * dy)

        # Own state and the goal.
        goal = view.static["goals"][:, es]
        dg, bg = body(goal[..., 0:1] - x0, goal[..., 1:2] - y0)
        own = [me[..., V] / c.v_max, me[..., PSI] / _PI, dg[..., 0] / self.diag, bg[..., 0] / _PI]

        # Other UAVs: flying ones in the UAV slots, arrived ones count as obstacles.
        d_u, b_u = body(ent[:, None, :, X] - x0, ent[:, None, :, Y] - y0)  # [W, k, n]
        other = known[:, None, :] & (np.arange(n)[None, None, :] != es[None, :, None])
        arrived = ent[:, None, :, ARRIVED] > 0.5
        flying_seen = other & ~arrived & (d_u <= c.sense_range)
        parked_seen = other & arrived

        # Obstacles (static) then the arrived UAVs as point obstacles: distance to the surface.
        obst = view.static["obstacles"]
        d_o, b_o = body(obst[:, None, :, 0] - x0, obst[:, None, :, 1] - y0)
        d_o = np.maximum(d_o - obst[:, None, :, 2], 0.0)
        d_ob = np.concatenate([d_o, d_u], axis=2)
        b_ob = np.concatenate([b_o, b_u], axis=2)
        seen_ob = np.concatenate([np.ones(d_o.shape, dtype=bool), parked_seen], axis=2) & (d_ob <= c.sense_range)

        u_pick, u_has = self._nearest_per_sector(d_u, b_u, flying_seen)
        o_pick, o_has = self._nearest_per_sector(d_ob, b_ob, seen_ob)
        take = lambda a, i: np.take_along_axis(a, i, axis=2)  # noqa: E731  [W, k, K] from [W, k, j]
        v_j = take(np.broadcast_to(ent[:, None, :, V], d_u.shape), u_pick) / c.v_max
        dpsi = _wrap(np.broadcast_to(ent[:, None, :, PSI], d_u.shape) - me[..., PSI : PSI + 1])
        uav = [v_j, take(dpsi, u_pick) / _PI, 1.0 - take(d_u, u_pick) / c.sense_range, take(b_u, u_pick) / _PI]
        uav = [np.where(u_has, f, 0.0) for f in uav]
        obs_f = [1.0 - take(d_ob, o_pick) / c.sense_range, take(b_ob, o_pick) / _PI]
        obs_f = [np.where(o_has, f, 0.0) for f in obs_f]
        sectors = np.stack(uav + obs_f, axis=-1).reshape(W, len(es), 6 * K)  # per sector: 6 values
        out = np.concatenate([np.stack(own, axis=-1), sectors], axis=-1)
        out = np.where(view.active[:, es, None], out, 0.0)  # an inactive observer sees nothing
        return np.clip(out, -1.0, 1.0).astype(_F32)

    def sector_of(self, bearing: np.ndarray) -> np.ndarray:
        """Sector index (int) of bearings from the nose: sector 0 centred ahead, counter-clockwise."""
        K = self.K
        width = _TWO_PI / K
        s = np.floor(np.mod(bearing + 0.5 * width, _TWO_PI) / width).astype(np.intp)
        return np.minimum(s, K - 1)

    def _nearest_per_sector(self, d, b, valid):
        """Per sector, the index of the nearest valid candidate `[W, k, K]` and whether there is one."""
        K = self.K
        sec = self.sector_of(b)
        masked = np.where(valid, d, np.inf)
        per = np.where(sec[..., None, :] == np.arange(K)[:, None], masked[..., None, :], np.inf)  # [W, k, K, j]
        pick = np.argmin(per, axis=3)  # ties: the lower index
        has = np.isfinite(np.take_along_axis(per, pick[..., None], axis=3)[..., 0])
        return pick, has

    def global_state(self, world: World, ego: int | None = None) -> np.ndarray:
        """`[W, 8N + 3M]` float32 (see the card); UAV `ego` first, inactive UAVs zeros."""
        c, n = self.config, self.n_uav
        order = list(range(n)) if ego is None else [ego] + [j for j in range(n) if j != ego]
        ent = world.ent[:, order]
        goals = world.static["goals"][:, order]
        cs, sn = _cos_sin(ent[..., PSI])
        h = self.half
        f = np.stack(
            [
                ent[..., X] / h,
                ent[..., Y] / h,
                ent[..., V] / c.v_max,
                cs,
                sn,
                (goals[..., 0] - ent[..., X]) / (2 * h),
                (goals[..., 1] - ent[..., Y]) / (2 * h),
                ent[..., ARRIVED],
            ],
            axis=-1,
        )
        f = np.where(world.active[:, order, None], f, 0.0).reshape(ent.shape[0], -1)
        obst = world.static["obstacles"] / h
        out = np.concatenate([f, obst.reshape(obst.shape[0], -1)], axis=1)
        return np.clip(out, -1.0, 1.0).astype(_F32)

    def global_state_many(self, world: World, egos) -> np.ndarray:
        """`[W, k, 8N + 3M]`: `global_state(world, ego)` for each of `egos`, bit for bit, from one
        pass over the entities (the per-UAV features do not depend on the order they are put in)."""
        c, n = self.config, self.n_uav
        ent, goals = world.ent, world.static["goals"]
        W = ent.shape[0]
        cs, sn = _cos_sin(ent[..., PSI])
        h = self.half
        f = np.stack(
            [
                ent[..., X] / h,
                ent[..., Y] / h,
                ent[..., V] / c.v_max,
                cs,
                sn,
                (goals[..., 0] - ent[..., X]) / (2 * h),
                (goals[..., 1] - ent[..., Y]) / (2 * h),
                ent[..., ARRIVED],
            ],
            axis=-1,
        )
        f = np.where(world.active[..., None], f, 0.0)  # [W, n, 8]
        orders = np.array([[e] + [j for j in range(n) if j != e] for e in egos], dtype=np.intp)  # [k, n]
        per = f[:, orders].reshape(W, len(orders), -1)  # [W, k, 8n], ego first
        obst = (world.static["obstacles"] / h).reshape(W, 1, -1)
        out = np.concatenate([per, np.broadcast_to(obst, (W, len(orders), obst.shape[2]))], axis=2)
        return np.clip(out, -1.0, 1.0).astype(_F32)

    # -- scripted UAVs ---------------------------------------------------------------------------
    def scripted_policy(self, view: World, e: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """The action index `[W, 1]` (float32) of UAV `e`: greedy to its goal, or uniform random.

        Greedy senses only its own state and goal. Random draws from `rng` when given, else from
        the world's key and the tick (counter-based: the same in one process or many).
        """
        c = self.config
        W = view.ent.shape[0]
        if c.scripted == "random":
            if rng is not None:
                return rng.integers(0, 9, (W, 1)).astype(_F32)
            u = random_action(view.static["key"], view.t, e, 1).astype(np.float64)  # in [-1, 1)
            return np.minimum(np.floor((u + 1.0) * 4.5), 8.0).astype(_F32)
        me = view.ent[:, e]
        cs, sn = _cos_sin(me[:, PSI])
        gx, gy = view.static["goals"][:, e, 0] - me[:, X], view.static["goals"][:, e, 1] - me[:, Y]
        bearing = _arctan2(cs * gy - sn * gx, cs * gx + sn * gy)
        half = 0.5 * self.dpsi
        i_psi = np.where(bearing > half, 2.0, np.where(bearing < -half, 0.0, 1.0))
        dv = c.greedy_speed - me[:, V]
        i_v = np.where(dv > 0.5 * c.speed_step, 2.0, np.where(dv < -0.5 * c.speed_step, 0.0, 1.0))
        return (3.0 * i_psi + i_v)[:, None].astype(_F32)

    # -- drawing -------------------------------------------------------------------------------
    def render_info(self, world: World, w: int) -> dict[str, np.ndarray]:
        c, h = self.config, self.half
        obst = world.static["obstacles"][w]
        goals = world.static["goals"][w]
        circles = [tuple(o) for o in obst] + [(g[0], g[1], c.R_g) for g in goals]
        kinds = ["obstacle"] * len(obst) + ["goal"] * len(goals)
        return {
            "arena": np.array([-h, -h, h, h]),
            "circles": np.array(circles, dtype=np.float64).reshape(-1, 3),
            "circle_kind": np.array(kinds),
            "circle_owner": np.array([-1] * len(obst) + list(range(len(goals)))),  # goal i is UAV i's
        }

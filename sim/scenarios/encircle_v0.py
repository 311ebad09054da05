"""encircle_v0: expel and encircle an intruder (paper 000_939dcc44f54af687).

| | |
|---|---|
| Agents | `defender_0 … defender_{N-1}` (learning); `intruder_0 …` scripted (APF) unless `intruders_as_agents=True` |
| Entities | N defenders then M intruders (defaults N=3, M=1; the paper's cases are 2v1 and 3v1) |
| Entity row | `x, y, v, psi, omega` (m, m, m/s, rad, rad/s), float64; arena centred on the asset at the origin |
| Action | `Box(-1, 1, (2,), float32)`: `[ã, α̃]` → `a ∈ [a_min, a_max]`, `α ∈ [-α_max, α_max]` (§2.3) |
| Observation (defender) | `Box(-1, 1, (5 + 3(N-1) + 4M + 1,), float32)`, 16 for 3v1, 13 for 2v1 (§2.3, below); N-1 and M are `obs_teammates` / `obs_intruders` when set |
| Observation (intruder) | `Box(-1, 1, (5 + 3(M-1) + 4N + 1,), float32)` (the same layout from its side) |
| State | `Box(-1, 1, (7E,), float32)`: per entity `x/h, y/h, vx/v_max, vy/v_max, cos ψ, sin ψ, ω/ω_max`, ego first |
| Episode | ends on capture (success), collision or intrusion (terminated), or after 300 ticks (truncated); with `collision_ends=False` a collision is a penalty per tick of contact and does not end it |

**Kinematics** (§1.2, `fedmarl.sim.kinematics`): explicit Euler at Δt = 0.05 s; defender v_max 6 m/s,
a ∈ [-1.5, 1.5] m/s², |ω| ≤ 1.5 rad/s, |α| ≤ 3 rad/s²; intruder v_max 8 m/s, a ∈ [-3, 3] m/s²,
|ω| ≤ 2.5 rad/s, |α| ≤ 6 rad/s² (the angular limits and a_min are ours; see the config).
The 100 m × 100 m arena is walled: positions are clamped to it (the paper does not say what
happens at the edge; a wall keeps the observations bounded and the task on the map).

**Spawn**: defenders on a ring of radius [5, 12] m around the asset, one angular sector
each (so they never start closer than 2·d_saf), at rest, random heading. Intruders at
[38, 45] m, one sector each, heading to the asset ± 0.5 rad, speed U(0, 4) m/s. Deterministic
from (seed, world, episode) through `fedmarl.sim.rng`.

**Observation of defender i** (all normalized to [-1, 1]; h = 50 m half-size, diag = 100√2 m):
own `x/h, y/h, vx/v_max, vy/v_max, ψ/π` (with `own_frame = "asset"`: the asset's distance/h
and bearing/π from the heading, `v/v_max, ω/ω_max, ψ/π`); for each teammate j in entity order
`d_ij/diag, β_ij/π, (v_j - v_i)/v_max` (β the bearing of j relative to i's heading); for each
intruder a `d_ia/diag, β_ia/π` and the intruder's velocity relative to i, in i's body frame,
over (v_max,i + v_max,a); finally the distance to the nearest wall over h. A teammate or
intruder that is inactive, or never heard of in the view (`age < 0`), is all zeros.
With `obs_teammates` / `obs_intruders` the blocks have a fixed number of slots instead: spare
slots are zeros (as an inactive one), and with more entities than slots the nearest known
ones are kept (ties to the lower index), still in entity order. Intruders' observations
always hold every defender and every other intruder.
With `obs_range = R` > 0 every distance above is `d/(d + R)` instead of `d/diag` and the own
position `p/(|p| + R)` instead of `p/h` (so is every position of the state): the near range,
where the task is decided, gets more of the input.

**Rewards** (Table 2), per defender i, summed:
R1 = -λ1·min_a d(i,a); R2 = -λ2·(d_safe_zone - d(a,0)) while the intruder is inside the
zone (the paper prints the factor with the opposite sign, which would reward intrusion; we
keep its stated purpose, a penalty); R3 = +λ3 / max(d(a, wall), 1 m) while it is outside;
R4 = -λ4·Var_g d(g,a) + λ5·min(min_j d(i,j), 2·d_cap) (the spread term saturates where
spacing no longer helps encircle); R5 = +R_capture on success, -R_collision to each defender
in a collision (with `collision_ends=False`: -R_collision·Δt per tick of contact, so -R_collision per
second), -R_intrusion to all on intrusion. With several intruders R2–R4 are summed
over them. An intruder agent gets -λ_int·d(a,0) + R_intrusion on intrusion - R_capture on
capture - R_collision if it collides. Inactive entities get 0.

**Events** (on the state after the tick, over active entities only): capture of intruder a
when every active defender has d_saf ≤ d(g,a) ≤ d_cap (8 m, 2 m); success when every active
intruder is captured at once and nothing failed; collision when a defender pair or a
defender–intruder pair is closer than d_saf; intrusion when an intruder is within r_asset
(2 m) of the asset. Success, intrusion and (by default) collision end the episode; with
`collision_ends=False` the UAVs fly on through a contact (the kinematics has no contact
forces) and the episode's `collision` outcome says whether one happened at any tick
(`Scenario.episode_peak_keys`).

**Info per agent** (keys fixed from reset): `success, collision, intrusion, timeout` (the
world's outcome this tick, except `collision` which is this agent's own), `captured`
(intruder: it is encircled; defender: it is in the capture ring of every intruder), and the
reward terms `r1 … r5`. **Outcome per episode**: `success, collision, intrusion, timeout,
capture_time` (seconds; NaN unless success).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import numpy as np
from fedmarl.sim import rng as _rng
from fedmarl.sim.core import Judgement, Scenario, World, check_fields, require
from fedmarl.sim.kinematics import OMEGA, PSI, UNICYCLE_DIM, UnicycleLimits, V, X, Y, step_rows, step_unicycle
from fedmarl.sim.lanes import ArrayLanes, ScalarLanes, inline_selections, lanes_for
from fedmarl.sim.policies import ApfParams, apf_action_scalar, apf_force, force_to_action, random_action
from fedmarl.sim.scenarios.encircle_one import EncircleOneWorld
from gymnasium import spaces

_PI = np.pi
_TWO_PI = 2.0 * np.pi
_add, _sub, _mul = operator.add, operator.sub, operator.mul
_F32 = np.float32
# The observation's clip bounds as float32 0-d arrays: the same values as 1.0 and -1.0, and
# numpy's cheapest operands (no conversion of a Python float per call).
_ONE_F32, _MINUS_ONE_F32 = np.ones((), _F32), -np.ones((), _F32)
_INF = float("inf")
_sqrt = math.sqrt
assert (X, Y, V, PSI, OMEGA) == (0, 1, 2, 3, 4)  # the row layout `Geometry` unpacks


@dataclass(frozen=True, kw_only=True)
class EncircleConfig:
    """Every keyword `fedmarl.sim.make("encircle_v0", ...)` accepts. Paper numbers are Table 3's."""

    n_defenders: int = 3
    """Defenders (the learning team); the paper's 3v1 case, 2v1 is the other it reports."""
    n_intruders: int = 1
    """Intruders; the paper uses one, more are allowed (R2–R4 then sum over them)."""
    intruders_as_agents: bool = False
    """Expose intruders as agents `intruder_i` (a learning or external intruder) instead of scripting them."""
    intruder_policy: str = "apf"
    """Scripted intruder controller: "apf" (§1.3) or "random" (uniform actions)."""
    obs_teammates: int = -1
    """Teammate slots in a defender's observation; -1 = N-1. Fewer teammates than slots are
    zero-padded (as if inactive); more keep the nearest ones (so a policy trained on 3v1 can be
    evaluated on 2v1 or 4v1 with the same observation size)."""
    obs_intruders: int = -1
    """Intruder slots in a defender's observation; -1 = M. Padded and trimmed as obs_teammates."""
    own_frame: str = "world"
    """The frame of the observation's own block (5 values either way, §2.3 gives no frame):
    "world" = `x/h, y/h, vx/v_max, vy/v_max, ψ/π`, the arena's frame; "asset" = the asset's
    distance/h and bearing/π from the own heading, speed/v_max, turn rate/ω_max, ψ/π, so that
    "turn toward the asset, stop near it" is a near-linear map of the observation instead of an
    arctangent of coordinates minus a heading that wraps at ±π (the other blocks are relative
    to the observer already)."""
    obs_range: float = 0.0
    """How distances and positions are scaled in the observations and the critic's state (§2.3
    says only "normalized"). 0: linearly over the arena, `d/diag` and `x/h`, so the whole of
    the task near the asset (d_saf 2 m, d_cap 8 m, the spawn ring within 12 m) lies within
    ±0.25 of the input and a teammate 2 m away is 0.014. > 0 (m): squashed, a distance `d`
    as `d/(d + obs_range)` and a position `p` as `p/(|p| + obs_range)` (its direction kept),
    so a metre near the asset or a teammate is a larger step of the input than a metre far
    away (with 10 m: 2 m → 0.17, 8 m → 0.44, 40 m → 0.8)."""

    arena_size: float = 100.0
    """Side of the square arena in m (Table 3)."""
    d_safe_zone: float = 15.0
    """Radius of the protected zone around the asset in m (Table 3)."""
    d_cap: float = 8.0
    """Capture radius in m: every defender within it (and not closer than d_saf) encircles (Table 3)."""
    d_saf: float = 2.0
    """Collision / safety distance in m (Table 3)."""
    r_asset: float = 2.0
    """Intrusion radius in m; the paper says "reaches the asset" — we use the safety distance as its size."""
    dt: float = 0.05
    """Seconds per tick (Table 3)."""
    max_steps: int = 300
    """Episode limit in ticks, 15 s simulated (Table 3)."""

    defender_v_max: float = 6.0
    """Defender top speed in m/s (Table 3)."""
    defender_a_max: float = 1.5
    """Defender top acceleration in m/s² (Table 3)."""
    defender_a_min: float = -1.5
    """Defender hardest braking in m/s²; chosen equal to a_max, the paper gives none."""
    defender_omega_max: float = 1.5
    """Defender turn-rate limit in rad/s; chosen: a 4 m turn radius at top speed, lower than the intruder's (Table 1)."""
    defender_alpha_max: float = 3.0
    """Defender angular-acceleration limit in rad/s²; chosen so full turn rate is reached in 0.5 s."""
    intruder_v_max: float = 8.0
    """Intruder top speed in m/s (Table 3)."""
    intruder_a_max: float = 3.0
    """Intruder top acceleration in m/s² (Table 3)."""
    intruder_a_min: float = -3.0
    """Intruder hardest braking in m/s²; chosen equal to a_max."""
    intruder_omega_max: float = 2.5
    """Intruder turn-rate limit in rad/s; chosen higher than the defenders' (Table 1): 3.2 m radius at top speed."""
    intruder_alpha_max: float = 6.0
    """Intruder angular-acceleration limit in rad/s²; chosen so full turn rate is reached in ~0.4 s."""

    defender_spawn_r_min: float = 5.0
    """Inner radius in m of the defenders' spawn ring: near the asset, inside the zone (§1.1)."""
    defender_spawn_r_max: float = 12.0
    """Outer radius in m of the defenders' spawn ring."""
    intruder_spawn_r_min: float = 38.0
    """Inner radius in m of the intruders' spawn ring: "relatively distant from the center" (§1.1)."""
    intruder_spawn_r_max: float = 45.0
    """Outer radius in m of the intruders' spawn ring (5 m inside the walls at most)."""
    intruder_spawn_heading_noise: float = 0.5
    """Intruders start heading at the asset ± this many rad."""
    intruder_spawn_speed_max: float = 4.0
    """Intruders start with a speed uniform in [0, this] m/s (half of top speed: already on its way)."""

    apf_k_attr: float = 120.0
    """APF attraction gain in m²/s²: 3 m/s² (the intruder's a_max) at 40 m from the asset, saturating nearer."""
    apf_k_rep: float = 250.0
    """APF repulsion gain in m³/s²: 10 m/s² at 5 m from a defender, ~3.9 m/s² at d_cap = 8 m. With
    400 the intruder stalls beyond d_cap of any tight formation: three defenders holding a 4 m
    triangle round the asset succeed in 2 % of episodes (98 % time-outs); with 250, 96 %."""
    apf_d_rep: float = 15.0
    """Defenders nearer than this many m repel the intruder (§1.3's d_rep_thresh); about its braking distance plus margin."""
    apf_k_bound: float = 50.0
    """APF wall-repulsion gain in m³/s²: 2 m/s² at 5 m from a wall, so it does not leave the map early."""
    apf_k_heading: float = 4.0
    """Heading-loop gain in 1/s turning the force direction into a turn-rate set-point."""
    apf_k_omega: float = 10.0
    """Turn-rate loop gain in 1/s (k·dt = 0.5: fast and stable at Δt = 0.05 s)."""
    apf_d_min: float = 0.5
    """Every APF distance is floored at this many m so no force is infinite."""

    lambda1: float = 0.005
    """R1 pursuit weight per m: -0.2 per tick at 40 m, a small dense pull toward the intruder."""
    lambda2: float = 0.05
    """R2 expulsion weight per m of intrusion depth: up to -0.75 per tick at the asset."""
    lambda3: float = 0.5
    """R3 boundary-drive weight in m: +0.1 per tick with the intruder 5 m from a wall."""
    lambda4: float = 0.01
    """R4 formation weight per m²: -0.25 per tick for a 5 m spread of distances to the intruder."""
    lambda5: float = 0.01
    """R4 spacing weight per m: +0.1 per tick for teammates 10 m apart."""
    R_capture: float = 100.0
    """R5 reward to every defender on a successful encirclement."""
    R_collision: float = 50.0
    """R5 penalty to each defender involved in a collision; with `collision_ends=False`, per
    second of contact (R_collision·dt per tick)."""
    collision_ends: bool = True
    """Whether a collision ends the episode. The paper defines a collision (§1.1: closer than
    d_saf) and penalizes it (Table 2) but never says it ends the episode. Ending it gives a
    team that expects a low return an exit cheaper than an intrusion (-R_collision to the two
    involved against -R_intrusion to all): False removes that exit, charging the contact per
    tick instead."""
    R_intrusion: float = 100.0
    """R5 penalty to every defender when the intruder reaches the asset."""
    r3_d_min: float = 1.0
    """R3 uses max(distance to wall, this many m), so the reward stays finite at the wall."""
    r4_spread_cap: float = 16.0
    """R4's spacing term saturates at this many m (2·d_cap: wider spacing cannot encircle)."""
    intruder_lambda: float = 0.005
    """Dense weight per m pulling an intruder agent to the asset (only when intruders_as_agents)."""

    def __post_init__(self):
        check_fields(self)
        require(self.n_defenders >= 1, self, "n_defenders", "need at least one defender")
        require(self.n_intruders >= 1, self, "n_intruders", "need at least one intruder")
        require(self.intruder_policy in ("apf", "random"), self, "intruder_policy", 'expected "apf" or "random"')
        require(self.obs_teammates >= -1, self, "obs_teammates", "expected -1 (= n_defenders - 1) or a slot count >= 0")
        require(self.own_frame in ("world", "asset"), self, "own_frame", 'expected "world" or "asset"')
        require(self.obs_range >= 0, self, "obs_range", "expected 0 (linear scales) or a range in m > 0")
        require(
            self.obs_intruders == -1 or self.obs_intruders >= 1,
            self,
            "obs_intruders",
            "expected -1 (= n_intruders) or a slot count >= 1",
        )
        for name in ("arena_size", "d_safe_zone", "d_cap", "d_saf", "r_asset", "dt"):
            require(getattr(self, name) > 0, self, name, "must be > 0")
        require(self.max_steps >= 1, self, "max_steps", "must be >= 1")
        require(self.d_saf < self.d_cap, self, "d_saf", "must be smaller than d_cap")
        half = self.arena_size / 2
        for team in ("defender", "intruder"):
            require(getattr(self, f"{team}_v_max") > 0, self, f"{team}_v_max", "must be > 0")
            require(getattr(self, f"{team}_a_max") > 0, self, f"{team}_a_max", "must be > 0")
            require(
                getattr(self, f"{team}_a_min") < getattr(self, f"{team}_a_max"),
                self,
                f"{team}_a_min",
                "must be < a_max",
            )
            require(getattr(self, f"{team}_alpha_max") > 0, self, f"{team}_alpha_max", "must be > 0")
            om = getattr(self, f"{team}_omega_max")
            require(0 < om * self.dt < _PI, self, f"{team}_omega_max", "needs 0 < omega_max*dt < pi")
        require(
            0 < self.defender_spawn_r_min <= self.defender_spawn_r_max,
            self,
            "defender_spawn_r_min",
            "needs 0 < r_min <= r_max",
        )
        require(
            self.intruder_spawn_r_min <= self.intruder_spawn_r_max,
            self,
            "intruder_spawn_r_min",
            "must be <= intruder_spawn_r_max",
        )
        require(self.intruder_spawn_r_max < half, self, "intruder_spawn_r_max", f"must be inside the arena (< {half})")
        require(
            self.intruder_spawn_r_min - self._defender_r_lo() >= 2 * self.d_saf,
            self,
            "intruder_spawn_r_min",
            "intruders must spawn at least 2*d_saf beyond the defenders' ring",
        )
        require(self.defender_spawn_r_max < half, self, "defender_spawn_r_max", f"must be inside the arena (< {half})")
        require(self.intruder_spawn_speed_max >= 0, self, "intruder_spawn_speed_max", "must be >= 0")
        require(self.intruder_spawn_heading_noise >= 0, self, "intruder_spawn_heading_noise", "must be >= 0")
        for name in (
            "apf_k_attr",
            "apf_k_rep",
            "apf_d_rep",
            "apf_k_bound",
            "apf_k_heading",
            "apf_k_omega",
            "apf_d_min",
            "r3_d_min",
        ):
            require(getattr(self, name) > 0, self, name, "must be > 0")
        for name in (
            "lambda1",
            "lambda2",
            "lambda3",
            "lambda4",
            "lambda5",
            "R_capture",
            "R_collision",
            "R_intrusion",
            "intruder_lambda",
            "r4_spread_cap",
        ):
            require(getattr(self, name) >= 0, self, name, "must be >= 0")

    def _defender_r_lo(self) -> float:
        """Inner spawn radius that keeps sector-spawned defenders >= 2*d_saf apart."""
        sep = self.d_saf / np.sin(_PI / (2 * self.n_defenders)) if self.n_defenders > 1 else 0.0
        return max(self.defender_spawn_r_min, float(sep))


class Geometry:
    """What the referee, the observations and the APF read of one World, computed once
    (`Encircle.geometry` caches it on the World).

    Every quantity is a list over entities of lane values (`fedmarl.sim.lanes`: Python floats for one
    world, `[W]` arrays for W worlds): position `x, y`, speed `v`, heading `psi` with its
    cosine and sine `c, s`, turn rate `om`, velocity `vx, vy`, squared and plain distance to
    the asset `r2, r`, distance to the nearest wall `gap`, and whether the entity is active,
    `act`. `d[i][j]` is the distance of a pair (symmetric: the same bits both ways). `L` is the
    lanes, `rows` the entity rows split by them, `all_act` whether every entity is active.
    """

    __slots__ = ("L", "rows", "x", "y", "v", "psi", "om", "c", "s", "vx", "vy", "d", "r2", "r", "gap", "act", "all_act")

    def __init__(self, world: World, half: float, pairs: list, rows: list | None = None):
        """`pairs`: every pair `(i, j)`, `i < j`, of entities; `rows`: world 0's entity rows as
        lists of Python floats, when a one-world caller already holds them (`world.ent`'s values)."""
        ent = world.ent
        self.L = L = ScalarLanes if rows is not None else lanes_for(ent.shape[0])
        if L is ArrayLanes:
            self.rows = rows = L.split(ent)
            x, y, v, psi, om = [list(col) for col in zip(*rows)]
            sqrt, biggest, ab = np.sqrt, L.maximum, np.abs
        else:  # one world: rows and columns as Python floats straight from numpy
            self.rows = rows = ent.tolist()[0] if rows is None else rows
            x, y, v, psi, om = zip(*rows)  # tuples: read-only, like every geometry list
            # The builtins inside map: C calls, selecting as ScalarLanes does (max(a, b) is a
            # unless b > a); a lane function there would be a Python call per entity.
            sqrt, biggest, ab = _sqrt, max, abs
        self.x, self.y, self.v, self.psi, self.om = x, y, v, psi, om
        E = len(x)
        self.c, self.s = c, s = L.cos_sin(psi)
        # Elementwise over entities with map (no per-entity bytecode): the same operations.
        self.vx = list(map(_mul, v, c))
        self.vy = list(map(_mul, v, s))
        self.d = d = list(map(list.copy, [[0.0] * E] * E))
        for i, j in pairs:
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            d[i][j] = d[j][i] = sqrt(dx * dx + dy * dy)
        self.r2 = r2 = list(map(_add, map(_mul, x, x), map(_mul, y, y)))  # to the asset at the origin
        self.r = list(map(sqrt, r2))
        self.gap = list(map(_sub, [half] * E, map(biggest, map(ab, x), map(ab, y))))  # to the nearest wall
        self.all_act = all_act = world.all_active
        if all_act:
            self.act = [True] * E
        elif L is ArrayLanes:
            self.act = [world.active[:, e] for e in range(E)]
        else:
            self.act = world.active[0].tolist()


def _fold_add(values):
    """Left-to-right sum (the same order for one world and for W)."""
    total = values[0]
    for v in values[1:]:
        total = total + v
    return total


def _nearest_slots(L, dists: list, known: list, k: int, feats: list, width: int) -> list:
    """`k` observation slots of `width` values from candidates in entity order (`feats[j]`).

    The nearest known candidates are kept (ties to the lower index), at most k, in entity
    order; spare slots are zeros, as an unknown candidate would be. Pure selection (no
    arithmetic on the features), so one world and W worlds pick the same bits.
    """
    inf, where = np.inf, L.where
    n = len(feats)
    key = [where(known[j], dists[j], inf) for j in range(n)]  # unknown ones count as infinitely far
    keep = []
    for j in range(n):
        ahead = 0  # candidates that come before j: nearer, or as near and earlier
        for q in range(n):
            if q != j:
                ahead = ahead + where((key[q] < key[j]) | ((key[q] == key[j]) & (q < j)), 1, 0)
        keep.append((ahead < k) & known[j])
    slots, pos = [], []
    count = 0
    for j in range(n):
        pos.append(count)
        count = count + where(keep[j], 1, 0)
    for slot in range(k):
        vals = [0.0] * width
        for j in reversed(range(n)):  # the kept candidate with `slot` kept ones before it
            pick = keep[j] & (pos[j] == slot)
            vals = [where(pick, q, p) for q, p in zip(feats[j], vals)]
        slots.append(vals)
    return slots


class Encircle(Scenario):
    """encircle_v0 as pure functions; see the module docstring for the card."""

    name = "encircle_v0"
    config_cls = EncircleConfig

    def __init__(self, config: EncircleConfig):
        super().__init__(config)
        c = config
        n, m = c.n_defenders, c.n_intruders
        E = n + m
        self.n_def, self.n_int = n, m
        self.entities = [f"defender_{i}" for i in range(n)] + [f"intruder_{j}" for j in range(m)]
        self.teams = ["defender"] * n + ["intruder"] * m
        self.learning = list(range(E)) if c.intruders_as_agents else list(range(n))
        self.entity_dim = UNICYCLE_DIM
        self.act_dim = 2
        self.dt = c.dt
        self.max_steps = c.max_steps
        self.outcome_keys = ["success", "collision", "intrusion", "timeout", "capture_time"]
        # A collision that does not end the episode is reported as "one at any tick".
        self.episode_peak_keys = () if c.collision_ends else ("collision",)
        self.info_keys = ["success", "collision", "intrusion", "timeout", "captured", "r1", "r2", "r3", "r4", "r5"]

        self.half = c.arena_size / 2
        self.diag = c.arena_size * np.sqrt(2.0)
        # The observation's scales (diag is a numpy float: its inverse as a Python float).
        self._inv_h, self._inv_diag, self._inv_pi = 1.0 / self.half, float(1.0 / self.diag), 1.0 / _PI
        d_lim = (c.defender_v_max, c.defender_a_min, c.defender_a_max, c.defender_omega_max, c.defender_alpha_max)
        i_lim = (c.intruder_v_max, c.intruder_a_min, c.intruder_a_max, c.intruder_omega_max, c.intruder_alpha_max)
        self.lim = UnicycleLimits.of([d_lim] * n + [i_lim] * m)
        self.limit_rows = self.lim.rows()
        self._vmax = [float(v) for v in self.lim.v_max]
        self._omax = [float(v) for v in self.lim.omega_max]
        self._asset_frame = c.own_frame == "asset"
        self._range = float(c.obs_range)
        self.def_idx = list(range(n))
        self.int_idx = list(range(n, E))
        # Who each entity observes: teammates (entity order, self skipped), then opponents.
        self._mates = [[j for j in (self.def_idx if e < n else self.int_idx) if j != e] for e in range(E)]
        self._opps = [self.int_idx if e < n else self.def_idx for e in range(E)]
        self._seen = [self._mates[e] + self._opps[e] for e in range(E)]

        box = lambda k: spaces.Box(-1.0, 1.0, (k,), np.float32)  # noqa: E731
        # Observation slots per observer: (teammates, opponents); defenders' may differ from N-1, M.
        k_mates = n - 1 if c.obs_teammates == -1 else c.obs_teammates
        k_opps = m if c.obs_intruders == -1 else c.obs_intruders
        self._slots = [(k_mates, k_opps) if e < n else (m - 1, n) for e in range(E)]
        # An observer needs the slot logic when its slot counts differ from what it sees.
        self._slotted = [self._slots[e] != (len(self._mates[e]), len(self._opps[e])) for e in range(E)]
        self._vn = [[self._vmax[e] + self._vmax[j] for j in self._opps[e]] for e in range(E)]
        self._obs_plans: dict = {}
        self._n_def_f = float(n)  # the referee's defender count with everyone active
        obs_def, obs_int = box(5 + 3 * k_mates + 4 * k_opps + 1), box(5 + 3 * (m - 1) + 4 * n + 1)
        act_def, act_int = box(2), box(2)
        self._obs_spaces = [obs_def] * n + [obs_int] * m
        self._act_spaces = [act_def] * n + [act_int] * m
        self.state_space = box(7 * E)
        self._pairs = [(i, j) for i in range(E) for j in range(i + 1, E)]
        self._ego_order = [[e] + [j for j in range(E) if j != e] for e in range(E)]
        self.apf = ApfParams(
            half_extent=self.half,
            k_attr=c.apf_k_attr,
            k_rep=c.apf_k_rep,
            d_rep=c.apf_d_rep,
            k_bound=c.apf_k_bound,
            d_min=c.apf_d_min,
            a_min=c.intruder_a_min,
            a_max=c.intruder_a_max,
            omega_max=c.intruder_omega_max,
            alpha_max=c.intruder_alpha_max,
            k_heading=c.apf_k_heading,
            k_omega=c.apf_k_omega,
        )

    # -- reset ---------------------------------------------------------------------------------
    def reset(self, seed: int, worlds, episodes) -> World:
        """Fresh episodes for worlds `worlds[k]` at episode numbers `episodes[k]` (vectorized)."""
        c, n, m = self.config, self.n_def, self.n_int
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        episodes = np.broadcast_to(np.asarray(episodes, dtype=np.int64), worlds.shape)
        keys = _rng.world_keys(seed, worlds, episodes)
        u = _rng.uniforms(keys, 2 + 3 * n + 4 * m)
        k = len(worlds)
        ent = np.zeros((k, n + m, UNICYCLE_DIM))

        r_lo = c._defender_r_lo()
        r_hi = max(c.defender_spawn_r_max, r_lo)
        sector = _TWO_PI / n
        jitter = (u[:, 1 : 1 + n] - 0.5) * (0.5 * sector)  # |jitter| <= sector/4: sectors never overlap
        theta = u[:, :1] * _TWO_PI + np.arange(n) * sector + jitter
        r = r_lo + u[:, 1 + n : 1 + 2 * n] * (r_hi - r_lo)
        ent[:, :n, X] = r * np.cos(theta)
        ent[:, :n, Y] = r * np.sin(theta)
        ent[:, :n, PSI] = u[:, 1 + 2 * n : 1 + 3 * n] * _TWO_PI - _PI

        o = 1 + 3 * n
        sector = _TWO_PI / m
        phi = u[:, o : o + 1] * _TWO_PI + np.arange(m) * sector + (u[:, o + 1 : o + 1 + m] - 0.5) * (0.5 * sector)
        r = c.intruder_spawn_r_min + u[:, o + 1 + m : o + 1 + 2 * m] * (c.intruder_spawn_r_max - c.intruder_spawn_r_min)
        ent[:, n:, X] = r * np.cos(phi)
        ent[:, n:, Y] = r * np.sin(phi)
        head = phi + _PI + (2 * u[:, o + 1 + 2 * m : o + 1 + 3 * m] - 1) * c.intruder_spawn_heading_noise
        ent[:, n:, PSI] = np.mod(head + _PI, _TWO_PI) - _PI
        ent[:, n:, V] = u[:, o + 1 + 3 * m : o + 1 + 4 * m] * c.intruder_spawn_speed_max
        return World(ent, np.zeros(k, dtype=np.int64), {"key": keys}, np.ones((k, n + m), dtype=bool))

    # -- dynamics ------------------------------------------------------------------------------
    def step_entities(self, ent: np.ndarray, idx, actions: np.ndarray, world: World) -> np.ndarray:
        """Own dynamics of entities `idx`: `ent [W, k, 5]`, `actions [W, k, 2]` -> `[W, k, 5]`."""
        lims = self.limit_rows if idx is self._all_idx else [self.limit_rows[int(i)] for i in idx]
        g = world.cache.get("encircle") if ent is world.ent and idx is self._all_idx else None
        if g is not None:  # the same rows as the world's: reuse its cos/sin (same values)
            return step_rows(g.L, g.rows, actions, lims, self.dt, self.half, g.c, g.s)
        return step_unicycle(ent, actions, lims, self.dt, self.half)

    def one_world_stepper(self, groups):
        """The one-world fast path (`fedmarl.sim.scenarios.encircle_one`); None with observation slots."""
        return None if any(self._slotted) else EncircleOneWorld(self, groups)

    def geometry(self, world: World, rows: list | None = None) -> Geometry:
        """The `Geometry` of `world`, computed on first use and cached on it (`rows`: see
        `Geometry`)."""
        g = world.cache.get("encircle")
        if g is None:
            g = world.cache["encircle"] = Geometry(world, self.half, self._pairs, rows)
        return g

    # -- referee -------------------------------------------------------------------------------
    def judge(self, prev: World, now: World, actions: np.ndarray) -> Judgement:
        """Rewards, events and ends on the joint truth `now` (after the tick from `prev`)."""
        g = now.cache.get("encircle") or self.geometry(now)
        t = now.t if g.L is ArrayLanes else int(now.t[0])
        rew, terminated, truncated, outcome, rows = self.referee(g, t)
        info = list(map(list, zip(*rows)))  # per info key
        return Judgement.from_lanes(
            now, g.L, rew, terminated, truncated, outcome, info, self.outcome_keys, self.info_keys
        )

    def referee(self, g: Geometry, t):
        """The referee's decision on the state `g` at tick `t` (`[W]` ints, an int for one world):
        `(rewards [E], terminated, truncated, outcome [O], info_rows [E][K])` as lane values,
        outcome in `outcome_keys` order, each entity's info row in `info_keys` order (events
        as 1.0 / 0.0).

        One body for both lane kinds; for one world it runs as `_referee_one_world`, the same
        code with its selections inline (`fedmarl.sim.lanes.inline_selections`).
        """
        return (self._referee_one_world if g.L is ScalarLanes else self._referee)(g, t)

    def _referee(self, g: Geometry, t):
        """`referee`, in lanes. Inactive entities are masked out; with everyone active the
        masks are skipped (a mask of True selects the same value, so both give the same bits:
        the `if masked` lines). Sums start from 0.0: every term is >= +0, so `0.0 + q` is q."""
        c, L, d, act = self.config, g.L, g.d, g.act
        D, I, n, m = self.def_idx, self.int_idx, self.n_def, self.n_int
        d_saf, d_cap, inf = c.d_saf, c.d_cap, _INF
        minimum, maximum, where, not_ = L.minimum, L.maximum, L.where, L.not_
        masked = not g.all_act
        dk = d  # distances, an inactive entity's at +inf: no one's nearest, in no collision
        if masked:
            dk = [[where(a, q, inf) for q, a in zip(row, act)] for row in d]
            gone = list(map(not_, act))
        # Per defender: R1 (nearest intruder), the spacing part of R4 (nearest teammate), its
        # collision (the nearer of the two closer than d_saf) and the test d_saf <= d <= d_cap
        # against each intruder, folded into "in the ring of every intruder" (ringcap) and, per
        # intruder, "within reach of every defender" (captured). Folds run left to right, the
        # nearest ones from +inf (skipping NaN, as `q < d_saf` does).
        coll, r1s, spreads, ringcap, captured = [], [], [], [], [True] * m
        lam1, lam5, cap, mates = -c.lambda1, c.lambda5, c.r4_spread_cap, self._mates
        for i in D:
            di, dki, nearest, spread, ring = d[i], dk[i], inf, inf, True
            for k, a in enumerate(I):
                q = di[a]
                inside = (q >= d_saf) & (q <= d_cap)
                if masked:  # an inactive defender or intruder spoils no capture
                    inside = inside | gone[i] | gone[a]
                ring = ring & inside
                captured[k] = captured[k] & inside
                nearest = minimum(nearest, dki[a])
            for j in mates[i]:
                spread = minimum(spread, dki[j])
            coll.append((nearest < d_saf) | (spread < d_saf))
            ringcap.append(ring)
            r1s.append(where(nearest < inf, nearest, 0.0) * lam1)
            spreads.append(where(spread < inf, minimum(spread, cap), 0.0) * lam5)
        for a in I:  # an intruder's collision: with its nearest defender (intruders do not collide)
            dka, near = dk[a], inf
            for i in D:
                near = minimum(near, dka[i])
            coll.append(near < d_saf)
        if masked:  # in collision / in the ring / captured: active, with someone on the other side
            any_d, any_i = L.any_([act[i] for i in D]), L.any_([act[a] for a in I])
            coll = [q & a for q, a in zip(coll, act)]
            ringcap = [q & act[i] & any_i for q, i in zip(ringcap, D)]
            captured = [q & act[a] & any_d for q, a in zip(captured, I)]
            success_cap = L.all_([q | gone[a] for q, a in zip(captured, I)]) & any_i
            cnt = maximum(_fold_add([where(act[i], 1.0, 0.0) for i in D]), 1.0)  # active defenders
        else:
            success_cap, cnt = L.all_(captured), self._n_def_f
        ringcap += captured
        # Intrusion, and the team terms summed over intruders: R2, R3 and R4's variance part
        # (the variance of the defenders' distances to each intruder).
        intrusion = False
        r2 = r3 = var = 0.0
        zone, r3_min, r_asset, r, gaps = c.d_safe_zone, c.r3_d_min, c.r_asset, g.r, g.gap
        for a in I:
            da, ra, total, var_a = d[a], r[a], 0.0, 0.0  # d[a][i] is d[i][a]
            for i in D:
                total = total + (where(act[i], da[i], 0.0) if masked else da[i])
            mean = total / cnt
            for i in D:
                dev = da[i] - mean
                var_a = var_a + (where(act[i], dev * dev, 0.0) if masked else dev * dev)
            var_a = var_a / cnt
            hit = ra <= r_asset
            deep = zone - ra
            deep = maximum(deep, 0.0)
            gap = maximum(gaps[a], r3_min)
            drive = where(ra > zone, 1.0 / gap, 0.0)
            if masked:
                a_on = act[a]
                hit, var_a, deep, drive = (
                    hit & a_on,
                    where(a_on, var_a, 0.0),
                    where(a_on, deep, 0.0),
                    where(a_on, drive, 0.0),
                )
            intrusion = intrusion | hit
            var, r2, r3 = var + var_a, r2 + deep, r3 + drive

        # Events, then per entity the reward terms r1 ... r5, their sum and the info row.
        collision = L.any_(coll[:n])
        success = success_cap & not_(collision | intrusion)
        if c.collision_ends:
            terminated = success | collision | intrusion
        else:  # a contact is charged per tick (r_coll below) and the episode goes on
            terminated = success | intrusion
        truncated = (t >= self.max_steps) & not_(terminated)
        r2 = r2 * -c.lambda2
        r3 = r3 * c.lambda3
        r4_team = var * -c.lambda4
        r_coll, as_agents, as_float = c.R_collision, c.intruders_as_agents, L.as_float
        if not c.collision_ends:
            r_coll = r_coll * self.dt
        team5 = where(success, c.R_capture, 0.0) - where(intrusion, c.R_intrusion, 0.0)
        fs, fi, ft = as_float(success), as_float(intrusion), as_float(truncated)
        rew, rows = [], []
        for i in D:
            q1, q4, q5 = r1s[i], r4_team + spreads[i], team5 - where(coll[i], r_coll, 0.0)
            rew.append((((q1 + r2) + r3) + q4) + q5)
            rows.append([fs, as_float(coll[i]), fi, ft, as_float(ringcap[i]), q1, r2, r3, q4, q5])
        q1 = q5 = 0.0  # a scripted intruder's terms
        if as_agents:
            team5i = where(intrusion, c.R_intrusion, 0.0) - where(success, c.R_capture, 0.0)
            lam_i = -c.intruder_lambda
        for a in I:
            if as_agents:
                q1, q5 = r[a] * lam_i, team5i - where(coll[a], r_coll, 0.0)
            rew.append((((q1 + 0.0) + 0.0) + 0.0) + q5)
            rows.append([fs, as_float(coll[a]), fi, ft, as_float(ringcap[a]), q1, 0.0, 0.0, 0.0, q5])
        if masked:  # an inactive entity's terms are 0 (and so is their sum: 0 + 0 + ... is 0)
            rew = [where(a, q, 0.0) for a, q in zip(act, rew)]
            rows = [row[:5] + [where(a, q, 0.0) for q in row[5:]] for a, row in zip(act, rows)]
        outcome = [fs, as_float(collision), fi, ft, where(success, t * self.dt, np.nan)]
        return rew, terminated, truncated, outcome, rows

    _referee_one_world = inline_selections(_referee)

    # -- observation ---------------------------------------------------------------------------
    def observe(self, view: World, e: int, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, obs_dim_e]` float32: what entity `e` sees, from `view` only (see the card)."""
        return self.observe_many(view, [e], age)[:, 0]

    def observe_many(self, view: World, es, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, k, obs_dim]` for entities `es` of one team, all from the same `view`."""
        key = es if type(es) is tuple else tuple(es)
        es = self._obs_plans.get(key)
        if es is None:
            es = [int(e) for e in key]
            if len({e < self.n_def for e in es}) != 1:
                raise ValueError("observe_many needs entities of one team")
            self._obs_plans[key] = es
        g = view.cache.get("encircle") or self.geometry(view)
        L, known = g.L, None
        if age is not None:
            age = np.asarray(age)
            heard = [age[:, j] >= 0 for j in range(age.shape[1])] if L is ArrayLanes else (age[0] >= 0).tolist()
            known = [k & h for k, h in zip(g.act, heard)]
        ys, xs = self.bearing_args(g, es)
        return self.observations(g, es, iter(L.arctan2(ys, xs)), known)

    def bearing_args(self, g: Geometry, es) -> tuple[list, list]:
        """The arguments `(ys, xs)` of the arctan2 of every bearing that `observations(g, es, ...)`
        reads, in its order (per observer: teammates, then opponents): the other entity's
        lateral and forward offset in the observer's frame (with `own_frame = "asset"`, the
        asset's first). The caller batches the arctan2."""
        x, y, c, s = g.x, g.y, g.c, g.s
        ys, xs = [], []
        y_add, x_add, seen, asset = ys.append, xs.append, self._seen, self._asset_frame
        for i in es:
            ci, si, xi, yi = c[i], s[i], x[i], y[i]
            if asset:  # the asset at the origin, first: (0 - x_i, 0 - y_i) in i's frame
                y_add(si * xi - ci * yi)
                x_add(-(ci * xi) - si * yi)
            for j in seen[i]:
                dx = x[j] - xi
                dy = y[j] - yi
                y_add(ci * dy - si * dx)
                x_add(ci * dx + si * dy)
        return ys, xs

    def observations(self, g: Geometry, es, bearing, known: list | None = None) -> np.ndarray:
        """`[W, k, obs_dim]` float32: the observations of entities `es` (one team) in the state `g`.

        `bearing` iterates over the arctan2 of `bearing_args(g, es)` (it is consumed); `known[j]`
        says whether the observers know of entity j (None: every active entity is known).
        """
        L, x, y, c, s, v, vx, vy, d, psi, gap = g.L, g.x, g.y, g.c, g.s, g.v, g.vx, g.vy, g.d, g.psi, g.gap
        inv_h, inv_diag, inv_pi = self._inv_h, self._inv_diag, self._inv_pi
        vmaxs, mates, opps, vns, slotted = self._vmax, self._mates, self._opps, self._vn, self._slotted
        masked = known is not None or not g.all_act  # with everyone known, masks select the same value
        if known is None:
            known = g.act
        rows, asset, r, om, omaxs, near = [], self._asset_frame, g.r, g.om, self._omax, self._range
        for i in es:
            ci, si, vmax, di, vi, vxi, vyi = c[i], s[i], vmaxs[i], d[i], v[i], vx[i], vy[i]
            if near:  # squashed (obs_range): d/(d + R), and a position p as p/(|p| + R)
                own = 1.0 / (r[i] + near)
                far = [dj / (dj + near) for dj in di]
                if asset:
                    f = [r[i] * own, next(bearing) * inv_pi, vi / vmax, om[i] / omaxs[i], psi[i] * inv_pi]
                else:
                    f = [x[i] * own, y[i] * own, vxi / vmax, vyi / vmax, psi[i] * inv_pi]
            else:
                far = [dj * inv_diag for dj in di]
                if asset:
                    f = [r[i] * inv_h, next(bearing) * inv_pi, vi / vmax, om[i] / omaxs[i], psi[i] * inv_pi]
                else:
                    f = [x[i] * inv_h, y[i] * inv_h, vxi / vmax, vyi / vmax, psi[i] * inv_pi]
            # Teammates: distance, bearing, speed difference; opponents: distance, bearing and
            # their velocity relative to i in i's body frame. (zip stops at its first argument:
            # it takes from `bearing` only what the block reads.)
            for j, b in zip(mates[i], bearing):
                f += (far[j], b * inv_pi, (v[j] - vi) / vmax)
            for j, vn, b in zip(opps[i], vns[i], bearing):
                dvx = vx[j] - vxi
                dvy = vy[j] - vyi
                f += (far[j], b * inv_pi, (ci * dvx + si * dvy) / vn, (ci * dvy - si * dvx) / vn)
            if masked or slotted[i]:
                f = self._select_blocks(L, i, f, di, known, masked)
            f.append(gap[i] * inv_h)
            rows.append(f)
        # Rounding to float32 is monotonic and keeps ±1, so clipping after it is the same.
        out = L.pack_rows(rows, _F32)
        np.minimum(out, _ONE_F32, out=out)
        return np.maximum(out, _MINUS_ONE_F32, out=out)

    def _select_blocks(self, L, i: int, f: list, di: list, known: list, masked: bool) -> list:
        """Observer `i`'s features `f` (own part, then a block per teammate and per opponent)
        with the blocks of unknown entities zeroed (`masked`) and the blocks fitted to its
        slots; `di` its distances. Pure selection, so one world and W worlds pick the same bits."""
        mates, opps = self._mates[i], self._opps[i]
        o = 5 + 3 * len(mates)
        in_mates = [f[5 + 3 * k : 8 + 3 * k] for k in range(len(mates))]
        in_opps = [f[o + 4 * k : o + 4 * k + 4] for k in range(len(opps))]
        if masked:
            where = L.where
            in_mates = [[where(known[j], q, 0.0) for q in b] for j, b in zip(mates, in_mates)]
            in_opps = [[where(known[j], q, 0.0) for q in b] for j, b in zip(opps, in_opps)]
        if self._slotted[i]:
            k_mates, k_opps = self._slots[i]
            in_mates = _nearest_slots(L, [di[j] for j in mates], [known[j] for j in mates], k_mates, in_mates, 3)
            in_opps = _nearest_slots(L, [di[j] for j in opps], [known[j] for j in opps], k_opps, in_opps, 4)
        return f[:5] + [q for block in in_mates + in_opps for q in block]

    def global_state(self, world: World, ego: int | None = None) -> np.ndarray:
        """`[W, 7E]` float32, per entity `x/h, y/h, vx/v_max, vy/v_max, cos ψ, sin ψ, ω/ω_max`.

        Entity `ego` comes first, then the others in entity order (ego=None: entity order).
        Inactive entities are zeros.
        """
        g = self.geometry(world)
        L, inv_h, near = g.L, 1.0 / self.half, self._range
        order = range(len(self.entities)) if ego is None else self._ego_order[ego]
        f = []
        for e in order:
            a = g.act[e]
            scale = 1.0 / (g.r[e] + near) if near else inv_h  # as the observations scale positions
            f += [
                L.where(a, q, 0.0)
                for q in (
                    g.x[e] * scale,
                    g.y[e] * scale,
                    g.vx[e] / self._vmax[e],
                    g.vy[e] / self._vmax[e],
                    g.c[e],
                    g.s[e],
                    g.om[e] / self._omax[e],
                )
            ]
        out = L.pack(f)
        return np.minimum(np.maximum(out, -1.0), 1.0).astype(_F32)

    # -- scripted intruder ---------------------------------------------------------------------
    def scripted_policy(self, view: World, e: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """The intruder's action `[W, 2]` from its view: APF (§1.3) or uniform random.

        The APF senses the defenders that are active in the view. The random policy draws
        from `rng` when given, else from the world's key and the tick (counter-based:
        identical in one process or many).
        """
        if self.config.intruder_policy == "random":
            if rng is not None:
                return rng.uniform(-1.0, 1.0, (view.ent.shape[0], self.act_dim)).astype(_F32)
            return random_action(view.static["key"], view.t, e, self.act_dim)
        g = self.geometry(view)
        L, p, threats = g.L, self.apf, self.apf_threats(g, e)
        if L is not ArrayLanes:
            return np.array(
                [apf_action_scalar(g.x[e], g.y[e], g.r2[e], threats, g.c[e], g.s[e], g.om[e], p)], dtype=_F32
            )
        fx, fy = apf_force(L, g.x[e], g.y[e], g.r2[e], threats, p)
        u0, u1 = force_to_action(L, fx, fy, g.c[e], g.s[e], g.om[e], p)
        return L.pack([u0, u1], dtype=_F32)

    def apf_threats(self, g: Geometry, e: int) -> list:
        """What the APF of intruder `e` senses in the state `g`: per defender `(dx, dy, d,
        known)` (`fedmarl.sim.policies.apf_force`), known meaning active in the view."""
        x, y, d, act = g.x, g.y, g.d, g.act
        return [(x[e] - x[i], y[e] - y[i], d[i][e], act[i]) for i in self.def_idx]

    # -- drawing -------------------------------------------------------------------------------
    def render_info(self, world: World, w: int) -> dict[str, np.ndarray]:
        c, h = self.config, self.half
        circles = [(0.0, 0.0, c.d_safe_zone), (0.0, 0.0, c.r_asset)]
        kinds = ["zone", "asset"]
        for j in self.int_idx:
            if world.active[w, j]:
                circles.append((world.ent[w, j, X], world.ent[w, j, Y], c.d_cap))
                kinds.append("capture")
        return {
            "arena": np.array([-h, -h, h, h]),
            "circles": np.array(circles, dtype=np.float64),
            "circle_kind": np.array(kinds),
        }

"""dogfight_v0: swarm air combat with missiles and a sensor model (paper 002_8da7a8cd05468b8f).

| | |
|---|---|
| Agents | `blue_0 … blue_{N-1}` and `red_0 … red_{M-1}`; by default blue learns and red is scripted (`blue_agents`, `red_agents`, `blue_policy`, `red_policy`) |
| Entities | N blue then M red fighters (defaults 5v5; 1v1 … 10v10 run), then `missiles_per_fighter` missile slots per fighter, `missile_blue_0_0 …`, in fighter order |
| Entity row | `x, y, v, psi, omega, health, alive, cool, target, fired, slot, shots, hits, kills, collisions`, then the sensor delay line (4 columns per tick of `sensor_delay`); float64, arena centred on the origin; a missile row keeps its seeker's `dud` flag in `fired` and the launch off-boresight angle in `slot` |
| Action | `Box(-1, 1, (3,), float32)`: `[throttle, turn, fire]` → `a = u0·a_max`, `ω = u1·ω_max`, fire when `u2 > 0` |
| Observation | `Box(-1, 1, (8 + 7·k_hostiles + 3·k_missiles + 3·k_mates,), float32)`, 41 with the defaults (the paper's size) |
| State | `Box(-1, 1, (9F + 5S,), float32)` over F fighters and S missile slots, ego fighter first |
| Episode | ends when a team is eliminated (terminated) or after 600 ticks, 60 s (truncated: a draw) |

Distances are in the paper's "units" (u); its d_opt = 6 u and d_min = 1.6 u fix the scale, the
rest is ours (the paper gives no arena, speeds or weapon numbers): a 40 u square arena,
Δt = 0.1 s.

**Kinematics** (planar, speed and turn-rate limits, explicit Euler like `fedmarl.sim.kinematics`):
`x += v cos ψ Δt`, `y += v sin ψ Δt` (clamped to the walls), `ψ += ω Δt` with the commanded
`ω = u1·ω_max`, `v = clip(v + u0·a_max Δt, v_min, v_max)`. A dead fighter stays where it fell
with v = ω = 0.

**Weapon and missiles**. A fighter is *ready* when alive, its cooldown is over and one of its
missile slots is free. Firing (`u2 > 0` while ready) always starts the cooldown and counts as a
shot. If a hostile is in the weapon envelope (alive, `min_range ≤ d ≤ max_range`, within
`weapon_cone_deg` of the nose, and inside the sensor's range and field of view) the fighter
locks the one nearest its nose and writes the launch into its own row (`fired = 2`, `slot`,
`target`); otherwise the shot is wasted (`fired = 1`, Algorithm 1's firing out of range).
On the next step the missile slot reads its owner's row from the world and leaves from the
owner's position and heading, so a missile is in flight one tick after the shot. At that
first step its **seeker** acquires the target with probability `2^-(θ/θ½)²`, θ the target's
angle off the missile's nose (the launcher's heading) and θ½ = `seeker_half_angle_deg`
(ours; the paper gives no weapon model): 1 dead ahead, 1/2 at θ½, so a wide firing
tolerance trades hits for volume of fire. The draw is counter-based, from (world key,
`SEEKER_STREAM`, tick, missile entity), so any process stepping the slot draws the same; the
result (`DUD`) and θ (`OFF_BORESIGHT`) stay in the missile's row for its flight. A guided
missile flies at `missile_speed`, turning toward its target at most `missile_omega_max`
(pure pursuit; the position uses the new heading); a dud flies straight on (it can still hit
a target dead ahead). The turn rate is a fighter's, so at 2.7 times the speed the missile
turns 2.7 times as wide, and a fighter that turns across its path in time can make it miss.
The referee scores a **hit** when the target came within `hit_radius` of the missile during
the tick (closest approach of the relative segment, so a fast missile cannot jump through),
and **expires** a missile whose flight reached `missile_life_s`, whose target is dead or
gone, or that left the arena. A missile step reads other rows of the world (its owner, its target) but never reduces across the
rows being stepped, so the shooter's process steps its fighter and slots alone
(`owned_rows`) with the same bits as one process stepping everything. The slot rows'
actions are ignored (the launch travels through the owner's row instead).

**Referee** (`judge`, on the joint truth): missile damage (a kill is credited to the missile
whose hit brought the health to 0, in entity order), collisions between any two alive
fighters closer than `collision_radius` (`collision_damage` each, per partner), deaths,
missile expiry, the per-fighter episode counters in the fighter rows (shots, hits, kills,
collision partners), rewards and ends. Winner: +1 when red is eliminated and blue is not, -1
the other way, 0 for both at once or the time limit.

**Sensing** (`fedmarl.sim.sensors`): a fighter senses hostile fighters within `detection_range` and
`fov_deg`, with Gaussian range and bearing noise drawn from (seed, world, episode, tick,
observer), as they were `sensor_delay` ticks ago (their delay line). Defaults see everything
without noise or delay, as the paper's main runs; the ablations change them. Incoming
missiles (hostile missiles locked on the observer) are sensed within the detection range all
around, without noise or delay (a missile warner). Teammates come from the team's data link:
exact, nearest first.

**Observation of fighter i** (clipped to [-1, 1]; h = arena half-size, diag = arena diagonal):
own `x/h, y/h, vx/v_max, vy/v_max, sin ψ, cos ψ, health/H, readiness` (readiness = 0 with no
free slot, else the fraction of the cooldown elapsed, 1 = ready); for the `k_hostiles` nearest
sensed hostiles (measured range order) `1, Δx/diag, Δy/diag, sin β, cos β, Δvx/2v_max,
Δvy/2v_max` (measured offset and bearing β off the nose; velocity difference); for the
`k_missiles` nearest incoming missiles `1, range/(missile_speed·life), closing/(missile_speed
+ v_max)`; for the `k_mates` nearest teammates `1, Δx/diag, Δy/diag`. Anything not sensed
(out of range or field of view, dead, inactive, never heard of) is all zeros, as is the whole
observation of a dead fighter.

**Rewards** (Table 2), per fighter alive at the start of the referee's tick, summed; each
weight in the config, 0 switches a term off (Table 6's ablations):
hit `rew_hit` per hit by its missiles; kill `rew_kill` per kill; survival `rew_survival` to
every fighter alive when the episode ends; wasted shot `rew_wasted_shot` per shot without a
lock and per own missile that expired while its target lived (a miss); out of bounds
`rew_out_of_bounds` each tick it is on the wall; step `rew_step` each tick; alignment
`rew_alignment · max(0, cos β)` to the nearest alive hostile; standoff `rew_standoff ·
min(((d − d_opt)/d_opt)², standoff_cap)` (eq. 6, capped so a far target does not dominate);
evasion `rew_evasion` per hostile missile locked on it that expired. Team terms from the joint
truth: with N fighters of a team locking the same hostile (the target their weapon would pick
now), each of them gets focus fire `rew_focus_fire·(N − 1)` (eq. 3) and target share
`rew_target_share·(N − 2)` for the agents beyond the pair (our reading of "additional bonus
scaling with extra agents"); spread `rew_spread · d_min · Σ_j (d_min − d_ij)` over teammates
nearer than d_min (eq. 4). `rew_collision` per collision partner is ours and 0 by default.

**Team terms need the team's data link** (`team_rewards_need_link`, on by default): the paper's
GroupTactics computes the collective signals (focus fire bonus, dispersion penalty) centrally
and "omits collective reward signals during link failures". So `judge(..., cut_off=)` takes a
`[W, E]` mask of the fighters cut off from their team this tick and gives them focus fire,
target share and spread as 0 (in the rewards and in their `r_` info columns). The distributed
runtime decides the mask with its fault model, in simulated time (`fedmarl.agents.team_link`: cut off
when none of the fighter's alive teammates' state messages of the tick reach it over the
`team` link); the ParallelEnv and `make_vec` pass none: every link up. Evasion stays: it pays
for a hostile missile locked on the fighter itself, the fighter's own outcome, which needs
nothing from its team (as do hit, kill, alignment, standoff and the rest).

**Info per entity** (keys fixed): `winner, died, shot, hit, kill, wasted, evaded, collided,
out_of_bounds` and every reward term `r_<term>`. **Outcome per episode**: `winner`,
`success` (1 where blue won, as `episode_success`), `duration` (s), `timeout`, per team `shots,
hits, accuracy` (hits/shots, NaN without shots), `kills, survivors`, and `collisions` (pairs).

**Spawn**: the teams face each other across the centre along a random axis, each on a line
across it (4 u apart, narrower for big teams) with jitter, heading at the enemy ± 0.3 rad at
cruise speed; all inside the arena's inscribed circle. Deterministic from (seed, world,
episode) through `fedmarl.sim.rng`.

**Runtime**: a fighter's process owns its row and its missile slots (`owned_rows`);
`process_entities` lists the fighters, the only entities that are processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fedmarl.sim import opponents as _opp
from fedmarl.sim import rng as _rng
from fedmarl.sim import sensors as _sensors
from fedmarl.sim.core import Judgement, Scenario, World, check_fields, require
from fedmarl.sim.kinematics import OMEGA, PSI, V, X, Y
from fedmarl.sim.policies import random_action
from gymnasium import spaces

_PI = np.pi
_TWO_PI = 2.0 * np.pi
_F32 = np.float32

# Entity row columns after the unicycle ones. Fighters and missile slots share the layout;
# a column means what its comment says for the kind of row.
HEALTH = 5  # fighter: health in [0, max_health]
ALIVE = 6  # fighter: 1 alive, 0 shot down; missile: 1 in flight, 0 free slot
COOL = 7  # fighter: steps to wait before the next shot; missile: ticks in flight
TARGET = 8  # fighter: locked target of this tick's launch (-1 none); missile: its target's entity index
FIRED = 9  # fighter: 0 no shot this tick, 1 wasted shot, 2 launch
SLOT = 10  # fighter: slot number of this tick's launch (-1 none)
SHOTS, HITS, KILLS, COLLS = 11, 12, 13, 14  # fighter: episode counters (kept by the referee)
HIST = 15  # first column of the sensor delay line: (x, y, v, psi) per tick of delay
# Missile-only meanings of two fighter columns (free in a missile row):
DUD = FIRED  # missile: 1 its seeker did not acquire the target at launch (it flies straight), 0 guided
OFF_BORESIGHT = SLOT  # missile: the target's angle off the missile's nose at launch, rad (0 for a free slot)
SEEKER_STREAM = 0x5345454B  # "SEEK": the seeker's draws, apart from the random policy's (key, t, e) and the sensor's
_HIST_COLS = (X, Y, V, PSI)

REWARD_TERMS = (
    "hit",
    "kill",
    "survival",
    "wasted_shot",
    "out_of_bounds",
    "step",
    "alignment",
    "standoff",
    "focus_fire",
    "target_share",
    "spread",
    "evasion",
    "collision",
)
TEAM_TERMS = ("focus_fire", "target_share", "spread")  # the collective signals: withheld while cut off
POLICIES = ("easy", "medium", "hard", "random")


@dataclass(frozen=True, kw_only=True)
class DogfightConfig:
    """Every keyword `fedmarl.sim.make("dogfight_v0", ...)` accepts. Reward numbers are Table 2's."""

    n_blue: int = 5
    """Blue fighters (the paper trains 5v5 and tests 1v1, 2v2, 7v7, 10v10)."""
    n_red: int = 5
    """Red fighters."""
    blue_agents: bool = True
    """Blue fighters are agents (`blue_i`, driven from outside); False: scripted by `blue_policy`."""
    red_agents: bool = False
    """Red fighters are agents; False (default): scripted by `red_policy`."""
    blue_policy: str = "medium"
    """Scripted controller of blue when not agents: "easy", "medium", "hard" (rule-based) or "random";
    several joined by "+" (e.g. "random+medium+easy+medium") take turns over the worlds: world w
    flies the (w mod n)-th, so one training sees every level at once (a level named twice gets
    twice the worlds)."""
    red_policy: str = "medium"
    """Scripted controller of red when not agents: "easy", "medium", "hard" or "random", or several
    joined by "+" (a mix over the worlds, as `blue_policy`)."""
    missiles_per_fighter: int = 2
    """Missile slots per fighter: at most this many of its missiles fly at once (life 2 s / cooldown 2 s needs 2)."""

    arena_size: float = 40.0
    """Side of the square arena in units; ours: ~7 standoff distances, crossed in 13 s at top speed."""
    dt: float = 0.1
    """Seconds per tick (ours: 10 decisions per second)."""
    max_steps: int = 600
    """Episode limit in ticks: the paper's 60 s; a draw on timeout."""

    v_max: float = 3.0
    """Top speed in units/s (ours: twice the turn radius per second at full turn rate)."""
    v_min: float = 1.0
    """Lowest speed in units/s: fixed-wing fighters cannot hover."""
    a_max: float = 1.5
    """Throttle authority in units/s² (from v_min to v_max in 1.3 s)."""
    omega_max: float = 1.5
    """Turn-rate limit in rad/s: a 2 unit turn radius at top speed."""
    spawn_speed: float = 2.0
    """Speed at spawn in units/s (cruise, between v_min and v_max)."""
    spawn_distance: float = 11.0
    """Each team's line starts this many units from the centre (22 u apart: beyond weapon range)."""

    max_health: float = 1.0
    """Health of a fresh fighter (observations show health / max_health)."""
    missile_damage: float = 0.5
    """Health a hit removes: two hits kill, so focus fire pays."""
    weapon_min_range: float = 2.0
    """Nearest target a missile can be launched at, units (the paper names a min range)."""
    weapon_max_range: float = 10.0
    """Farthest target a missile can be launched at, units (the standoff d_opt = 6 sits inside)."""
    weapon_cone_deg: float = 45.0
    """Largest angle off the nose of a lockable target, degrees (easy's 30° tolerance fits inside)."""
    cooldown_s: float = 2.0
    """Seconds between two shots of one fighter (rounded to ticks, at least 2)."""
    missile_speed: float = 8.0
    """Missile speed in units/s (2.7× a fighter's top speed)."""
    missile_omega_max: float = 1.5
    """Missile turn-rate limit in rad/s, a fighter's (ours): 2.7× as fast, it turns 2.7× as wide, so a beam turn in time can defeat it (at 4 rad/s none did)."""
    seeker_half_angle_deg: float = 15.0
    """Seeker acquires at launch with probability 2^-(θ/this)², θ the target's angle off the nose, degrees (ours: 1 dead ahead, 0.5 at medium's 15°, 0.06 at easy's 30°); 180 nearly always."""
    missile_life_s: float = 2.0
    """Seconds a missile flies before it expires (16 units of flight)."""
    hit_radius: float = 0.5
    """A missile hits when its target comes this close during a tick, units."""
    collision_radius: float = 0.5
    """Two alive fighters closer than this collide, units."""
    collision_damage: float = 1.0
    """Health each loses per collision partner: a collision destroys both by default (a safety violation)."""

    detection_range: float = 60.0
    """Sensor range in units; the default exceeds the arena's diagonal (full observability, as the paper's main runs)."""
    fov_deg: float = 360.0
    """Sensor field of view, full angle in degrees (the paper's default 360)."""
    range_noise_std: float = 0.0
    """Standard deviation of the measured range, units (paper: distanceNoiseStd; 0 = exact)."""
    bearing_noise_std_deg: float = 0.0
    """Standard deviation of the measured bearing, degrees (paper: angleNoiseStd)."""
    sensor_delay: int = 0
    """Observation delay of hostiles in ticks (paper: observationDelay); adds 4 columns per tick to each row."""
    k_hostiles: int = 3
    """Nearest sensed hostiles in the observation (§2.3: k = 3)."""
    k_missiles: int = 2
    """Nearest incoming missiles in the observation (§2.3: k = 2)."""
    k_mates: int = 2
    """Nearest teammates in the observation (ours: what the spread term needs; brings the size to the paper's 41)."""

    rew_hit: float = 1.2
    """Reward per hit scored by the fighter's missiles."""
    rew_kill: float = 3.0
    """Reward per kill (the hit that brought a hostile's health to 0)."""
    rew_survival: float = 0.5
    """Reward to each fighter alive at the end of the episode."""
    rew_wasted_shot: float = -0.15
    """Per shot fired without a lock and per own missile that missed (expired with its target alive)."""
    rew_out_of_bounds: float = -1.0
    """Per tick on the arena's wall (positions are clamped to it)."""
    rew_step: float = -0.001
    """Per tick, to every alive fighter: finish sooner."""
    rew_alignment: float = 0.02
    """Times max(0, cos β) of the nearest alive hostile: keep the nose on a target."""
    rew_standoff: float = -0.02
    """Times ((d − d_opt)/d_opt)², d the distance to the nearest alive hostile (eq. 6)."""
    standoff_d_opt: float = 6.0
    """The ideal firing range d_opt in units (the paper's 6.0)."""
    standoff_cap: float = 4.0
    """The squared standoff deviation is capped here (ours): a far target costs at most 0.08 per tick."""
    rew_focus_fire: float = 0.003
    """Times (N − 1) to each of N ≥ 2 teammates locking the same hostile (eq. 3)."""
    rew_target_share: float = 0.0015
    """Times (N − 2) to each of N ≥ 3 teammates locking the same hostile (the additional share)."""
    rew_spread: float = -0.002
    """k_sep of eq. 4: times d_min·(d_min − d_ij) for each teammate j nearer than d_min."""
    spread_d_min: float = 1.6
    """The safe separation d_min between teammates in units (the paper's 1.6)."""
    rew_evasion: float = 0.1
    """Per hostile missile locked on the fighter that expired without hitting."""
    rew_collision: float = 0.0
    """Per collision partner (not in Table 2: 0 keeps the paper's table; the collision itself is lethal)."""
    team_rewards_need_link: bool = True
    """Withhold the team terms (focus fire, target share, spread) from a fighter cut off from its team's data link (the paper's GroupTactics; the runtime's `faults.team` decides); False: always given."""

    def __post_init__(self):
        check_fields(self)
        require(self.n_blue >= 1, self, "n_blue", "need at least one blue fighter")
        require(self.n_red >= 1, self, "n_red", "need at least one red fighter")
        for name in ("blue_policy", "red_policy"):
            levels = getattr(self, name).split("+")
            require(
                all(lv in POLICIES for lv in levels),
                self,
                name,
                f'expected one of {POLICIES}, or several of them joined by "+"',
            )
        require(1 <= self.missiles_per_fighter <= 16, self, "missiles_per_fighter", "expected 1 to 16")
        for name in (
            "arena_size",
            "dt",
            "v_max",
            "v_min",
            "a_max",
            "omega_max",
            "max_health",
            "missile_damage",
            "weapon_max_range",
            "weapon_cone_deg",
            "cooldown_s",
            "missile_speed",
            "missile_omega_max",
            "seeker_half_angle_deg",
            "missile_life_s",
            "hit_radius",
            "detection_range",
            "fov_deg",
            "standoff_d_opt",
            "spread_d_min",
        ):
            require(getattr(self, name) > 0, self, name, "must be > 0")
        require(self.max_steps >= 1, self, "max_steps", "must be >= 1")
        require(self.v_min <= self.v_max, self, "v_min", "must be <= v_max")
        require(self.v_min <= self.spawn_speed <= self.v_max, self, "spawn_speed", "must be in [v_min, v_max]")
        require(0 < self.omega_max * self.dt < _PI, self, "omega_max", "needs 0 < omega_max*dt < pi")
        require(
            0 < self.missile_omega_max * self.dt < _PI, self, "missile_omega_max", "needs 0 < missile_omega_max*dt < pi"
        )
        require(
            0 <= self.weapon_min_range < self.weapon_max_range,
            self,
            "weapon_min_range",
            "needs 0 <= min < weapon_max_range",
        )
        require(self.weapon_cone_deg <= 180, self, "weapon_cone_deg", "must be <= 180")
        require(self.seeker_half_angle_deg <= 180, self, "seeker_half_angle_deg", "must be in (0, 180] degrees")
        require(self.fov_deg <= 360, self, "fov_deg", "must be <= 360")
        require(
            round(self.cooldown_s / self.dt) >= 2, self, "cooldown_s", "must be at least 2 ticks (a launch takes one)"
        )
        require(round(self.missile_life_s / self.dt) >= 1, self, "missile_life_s", "must be at least one tick")
        require(
            self.collision_radius >= 0 and self.collision_damage >= 0,
            self,
            "collision_radius",
            "collision_radius and collision_damage must be >= 0",
        )
        require(self.range_noise_std >= 0, self, "range_noise_std", "must be >= 0")
        require(self.bearing_noise_std_deg >= 0, self, "bearing_noise_std_deg", "must be >= 0")
        require(0 <= self.sensor_delay <= 100, self, "sensor_delay", "expected 0 to 100 ticks")
        for name in ("k_hostiles", "k_missiles", "k_mates"):
            require(0 <= getattr(self, name) <= 32, self, name, "expected 0 to 32")
        require(self.standoff_cap >= 0, self, "standoff_cap", "must be >= 0")
        half = self.arena_size / 2
        require(
            0 < self.spawn_distance < 0.8 * half,
            self,
            "spawn_distance",
            f"must be in (0, {0.8 * half}) to spawn inside the arena",
        )


def _nearest(key: np.ndarray, feats: np.ndarray, k: int) -> np.ndarray:
    """`feats [W, a, n, f]` at the `k` smallest `key [W, a, n]` along n (stable: ties in entity order)."""
    order = np.argsort(key, axis=-1, kind="stable")[..., :k]
    W, a = order.shape[:2]
    return feats[np.arange(W)[:, None, None], np.arange(a)[None, :, None], order]


def _pad(a: np.ndarray, k: int, axis: int = -1) -> np.ndarray:
    """`a` zero-padded along `axis` to length at least `k` (fewer candidates than slots)."""
    n = a.shape[axis]
    if n >= k:
        return a
    width = [(0, 0)] * a.ndim
    width[axis] = (0, k - n)
    return np.pad(a, width)


class Dogfight(Scenario):
    """dogfight_v0 as pure functions; see the module docstring for the card."""

    name = "dogfight_v0"
    config_cls = DogfightConfig
    mortal = True

    def __init__(self, config: DogfightConfig):
        super().__init__(config)
        c = config
        nb, nr, M = c.n_blue, c.n_red, c.missiles_per_fighter
        F = nb + nr
        self.n_blue, self.n_red, self.n_fighters, self.n_slots = nb, nr, F, M
        names = [f"blue_{i}" for i in range(nb)] + [f"red_{i}" for i in range(nr)]
        self.entities = names + [f"missile_{n}_{s}" for n in names for s in range(M)]
        tf = ["blue"] * nb + ["red"] * nr
        self.teams = tf + [t for t in tf for _ in range(M)]
        self.blue_idx, self.red_idx = list(range(nb)), list(range(nb, F))
        self.learning = (self.blue_idx if c.blue_agents else []) + (self.red_idx if c.red_agents else [])
        self.process_entities = list(range(F))
        self.team_link_rewards = c.team_rewards_need_link
        self.act_dim = 3
        self.dt = c.dt
        self.max_steps = c.max_steps
        self.entity_dim = HIST + 4 * c.sensor_delay
        self.outcome_keys = (
            ["winner", "success", "duration", "timeout"]
            + [f"{t}_{k}" for t in ("blue", "red") for k in ("shots", "hits", "accuracy", "kills", "survivors")]
            + ["collisions"]
        )
        self.info_keys = ["winner", "died", "shot", "hit", "kill", "wasted", "evaded", "collided", "out_of_bounds"] + [
            f"r_{k}" for k in REWARD_TERMS
        ]

        E = len(self.entities)
        self.half = c.arena_size / 2
        self.diag = c.arena_size * np.sqrt(2.0)
        team = np.array([0] * nb + [1] * nr)
        self._team = team
        self._hostile = team[:, None] != team[None, :]  # [F, F]
        self._mate = (team[:, None] == team[None, :]) & ~np.eye(F, dtype=bool)
        self._owner = np.concatenate([np.arange(F), np.repeat(np.arange(F), M)])  # [E]
        self._slotno = np.concatenate([np.full(F, -1), np.tile(np.arange(M), F)])  # [E]
        self._slots = F + np.arange(F * M).reshape(F, M)  # [F, M] entity index of each slot
        self._cool_ticks = float(round(c.cooldown_s / c.dt))
        self._life_ticks = float(round(c.missile_life_s / c.dt))
        self._seeker_half = np.deg2rad(c.seeker_half_angle_deg)
        self._cone = min(np.deg2rad(c.weapon_cone_deg), 0.5 * np.deg2rad(c.fov_deg))
        self._lock_range = min(c.weapon_max_range, c.detection_range)
        self._sensor = _sensors.SensorParams(
            detection_range=c.detection_range,
            fov=np.deg2rad(c.fov_deg),
            range_std=c.range_noise_std,
            bearing_std=np.deg2rad(c.bearing_noise_std_deg),
            delay=c.sensor_delay,
        )
        self._rule = _opp.RuleParams(
            half_extent=self.half,
            dt=c.dt,
            omega_max=c.omega_max,
            min_range=c.weapon_min_range,
            max_range=self._lock_range,
            d_opt=c.standoff_d_opt,
        )
        self._policy = {0: tuple(c.blue_policy.split("+")), 1: tuple(c.red_policy.split("+"))}
        self._zero_act = np.zeros(3, dtype=_F32)

        box = lambda k: spaces.Box(-1.0, 1.0, (k,), np.float32)  # noqa: E731
        self.obs_size = 8 + 7 * c.k_hostiles + 3 * c.k_missiles + 3 * c.k_mates
        obs_blue, obs_red, obs_missile = box(self.obs_size), box(self.obs_size), box(self.obs_size)
        act_blue, act_red, act_missile = box(3), box(3), box(3)
        # One space object per team: the wrappers batch observe_many over agents sharing one.
        self._obs_spaces = [obs_blue] * nb + [obs_red] * nr + [obs_missile] * (F * M)
        self._act_spaces = [act_blue] * nb + [act_red] * nr + [act_missile] * (F * M)
        self.state_space = box(9 * F + 5 * F * M)
        self._ego_order = [np.array([e] + [j for j in range(F) if j != e]) for e in range(F)]
        assert len(self._obs_spaces) == E

    # -- ownership -------------------------------------------------------------------------------
    def episode_success(self, outcome) -> float:
        """A won episode is one the blue team won (``winner`` +1; blue is the team that learns
        by default); a draw or a red win is not."""
        v = outcome.get("winner")
        return 0.0 if v in (None, "") else float(float(v) > 0)

    def owned_rows(self, e: int) -> np.ndarray:
        """Rows the process of entity `e` steps: a fighter and its missile slots (none for a slot)."""
        e = int(e)
        if e < self.n_fighters:
            return np.concatenate([[e], self._slots[e]])
        return np.zeros(0, dtype=np.intp)

    def alive(self, world: World) -> np.ndarray:
        """`[W, E]`: fighters not shot down; missile slots with a missile in flight."""
        return world.ent[:, :, ALIVE] > 0.5

    # -- reset -----------------------------------------------------------------------------------
    def reset(self, seed: int, worlds, episodes) -> World:
        """Fresh episodes for worlds `worlds[k]` at episode numbers `episodes[k]` (vectorized)."""
        c, nb, nr, F = self.config, self.n_blue, self.n_red, self.n_fighters
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        episodes = np.broadcast_to(np.asarray(episodes, dtype=np.int64), worlds.shape)
        keys = _rng.world_keys(seed, worlds, episodes)
        u = _rng.uniforms(keys, 1 + 3 * F)
        k = len(worlds)
        phi = u[:, :1] * _TWO_PI  # the engagement axis, blue on the -phi side
        ax, ay = np.cos(phi), np.sin(phi)
        px, py = -ay, ax  # across the axis
        along = np.zeros((k, F))
        across = np.zeros((k, F))
        head = np.zeros((k, F))
        for lo, n, sign in ((0, nb, -1.0), (nb, nr, 1.0)):
            gap = min(4.0, 1.2 * self.half / max(n - 1, 1))  # line at most 1.2 h long: inside the inscribed circle
            slots = (np.arange(n) - 0.5 * (n - 1)) * gap
            ju = u[:, 1 + lo : 1 + lo + n]
            jv = u[:, 1 + F + lo : 1 + F + lo + n]
            jh = u[:, 1 + 2 * F + lo : 1 + 2 * F + lo + n]
            across[:, lo : lo + n] = slots + (ju - 0.5) * (0.5 * gap)  # |jitter| <= gap/4: never closer than gap/2
            along[:, lo : lo + n] = sign * (c.spawn_distance + (jv - 0.5) * 2.0)
            head[:, lo : lo + n] = (phi + (_PI if sign > 0 else 0.0)) + (2.0 * jh - 1.0) * 0.3
        E = len(self.entities)
        ent = np.zeros((k, E, self.entity_dim))
        ent[:, :F, X] = along * ax + across * px
        ent[:, :F, Y] = along * ay + across * py
        ent[:, :F, V] = c.spawn_speed
        ent[:, :F, PSI] = _sensors.wrap(head)
        ent[:, :F, HEALTH] = c.max_health
        ent[:, :F, ALIVE] = 1.0
        ent[:, :, TARGET] = -1.0
        ent[:, :F, SLOT] = -1.0
        # Free slots wait at their owner's spawn (so a drawn trail starts there).
        ent[:, F:, X] = ent[:, self._owner[F:], X]
        ent[:, F:, Y] = ent[:, self._owner[F:], Y]
        ent[:, F:, PSI] = ent[:, self._owner[F:], PSI]
        for i in range(c.sensor_delay):  # the delay line starts full of the spawn state
            for q, col in enumerate(_HIST_COLS):
                ent[:, :F, HIST + 4 * i + q] = ent[:, :F, col]
        return World(ent, np.zeros(k, dtype=np.int64), {"key": keys}, np.ones((k, E), dtype=bool))

    # -- dynamics --------------------------------------------------------------------------------
    def step_entities(self, ent: np.ndarray, idx, actions: np.ndarray, world: World) -> np.ndarray:
        """Own dynamics of rows `idx` (fighters and/or missile slots): `ent [W, k, D]` -> `[W, k, D]`.

        A fighter row uses its action (throttle, turn, fire); a missile slot row ignores its
        action and reads its owner's launch and its target's position from `world`.
        """
        idx = np.asarray(idx, dtype=np.intp)
        F = self.n_fighters
        is_f = idx < F
        if is_f.all():
            return self._step_fighters(ent, idx, actions, world)
        if not is_f.any():
            return self._step_missiles(ent, idx, world)
        out = np.empty_like(ent)
        out[:, is_f] = self._step_fighters(ent[:, is_f], idx[is_f], actions[:, is_f], world)
        out[:, ~is_f] = self._step_missiles(ent[:, ~is_f], idx[~is_f], world)
        return out

    def _lock(self, x, y, psi, wx, wy, ok):
        """The weapon's choice for shooters at `(x, y, psi) [W, k]` among fighters `(wx, wy) [W, F]`.

        `ok [W, k, F]` marks lockable candidates (alive hostiles). Returns `(has [W, k],
        target [W, k] fighter index)`: the candidate in the envelope nearest the nose (the
        first in entity order on a tie).
        """
        c = self.config
        dx, dy = wx[:, None, :] - x[..., None], wy[:, None, :] - y[..., None]
        cs, sn = np.cos(psi)[..., None], np.sin(psi)[..., None]
        fwd, lat = cs * dx + sn * dy, cs * dy - sn * dx
        d = np.sqrt(dx * dx + dy * dy)
        off = np.abs(np.arctan2(lat, fwd))
        env = ok & (d >= c.weapon_min_range) & (d <= self._lock_range) & (off <= self._cone)
        score = np.where(env, off, np.inf)
        return env.any(axis=-1), np.argmin(score, axis=-1)

    def _step_fighters(self, ent, idx, actions, world):
        c, F, M, dt = self.config, self.n_fighters, self.n_slots, self.dt
        u = np.asarray(actions, dtype=np.float64)
        u = np.where(np.isnan(u), 0.0, np.clip(u, -1.0, 1.0))
        alive = ent[..., ALIVE] > 0.5
        x, y, v, psi = ent[..., X], ent[..., Y], ent[..., V], ent[..., PSI]
        cool = ent[..., COOL]

        # The weapon, on the state of this tick (what the shooter sees now).
        wf = world.ent[:, :F]
        ok = self._hostile[idx][None] & (wf[:, None, :, ALIVE] > 0.5) & world.active[:, None, :F]
        has, tgt = self._lock(x, y, psi, wf[..., X], wf[..., Y], ok)
        slot_busy = world.ent[:, self._slots[idx], ALIVE] > 0.5  # [W, k, M]
        pending = ent[..., SLOT][..., None] == np.arange(M)  # launched last step, flies from this one
        free = ~slot_busy & ~pending
        ready = alive & (cool <= 0.0) & free.any(axis=-1)
        fire = ready & (u[..., 2] > 0.0)
        launch = fire & has

        cs, sn = np.cos(psi), np.sin(psi)
        x2 = np.clip(x + (v * cs) * dt, -self.half, self.half)
        y2 = np.clip(y + (v * sn) * dt, -self.half, self.half)
        om = u[..., 1] * c.omega_max
        psi2 = _sensors.wrap(psi + om * dt)
        v2 = np.clip(v + (u[..., 0] * c.a_max) * dt, c.v_min, c.v_max)

        out = ent.copy()
        out[..., X] = np.where(alive, x2, x)
        out[..., Y] = np.where(alive, y2, y)
        out[..., PSI] = np.where(alive, psi2, psi)
        out[..., V] = np.where(alive, v2, 0.0)
        out[..., OMEGA] = np.where(alive, om, 0.0)
        # Ticks before the next shot, counted from the next step: firing now, ready again C steps on.
        out[..., COOL] = np.where(fire, self._cool_ticks - 1.0, np.maximum(cool - 1.0, 0.0))
        out[..., FIRED] = np.where(launch, 2.0, np.where(fire, 1.0, 0.0))
        out[..., SLOT] = np.where(launch, np.argmax(free, axis=-1), -1.0)
        out[..., TARGET] = np.where(launch, tgt, -1.0)
        if c.sensor_delay:
            cur = ent[..., list(_HIST_COLS)]
            out[..., HIST:] = _sensors.push_history(ent[..., HIST:], cur)
        return out

    def _step_missiles(self, ent, idx, world):
        c, dt = self.config, self.dt
        own = world.ent[:, self._owner[idx]]  # [W, k, D] the owners' rows
        launching = (own[..., FIRED] == 2.0) & (own[..., SLOT] == self._slotno[idx])
        flying = ent[..., ALIVE] > 0.5
        go = launching | flying
        x = np.where(launching, own[..., X], ent[..., X])
        y = np.where(launching, own[..., Y], ent[..., Y])
        psi = np.where(launching, own[..., PSI], ent[..., PSI])
        tgt = np.where(launching, own[..., TARGET], ent[..., TARGET])
        flight = np.where(launching, 0.0, ent[..., COOL])

        ti = np.maximum(tgt, 0.0).astype(np.intp)
        rows = np.arange(ent.shape[0])[:, None]
        trow = world.ent[rows, ti]  # [W, k, D] each missile's target
        tx, ty = trow[..., X], trow[..., Y]
        t_ok = (trow[..., ALIVE] > 0.5) & world.active[rows, ti]
        dx, dy = tx - x, ty - y
        cs, sn = np.cos(psi), np.sin(psi)
        err = np.arctan2(cs * dy - sn * dx, cs * dx + sn * dy)
        # The seeker, once, at launch: it acquires the target with probability 2^-(θ/θ½)², θ the
        # target's angle off the missile's nose (the launcher's heading). A missile that does not
        # acquire flies straight on (it can still hit a target dead ahead). This is what a wide
        # firing tolerance trades away: a shot taken early, 30° off the nose, is mostly wasted.
        off = np.where(launching, np.abs(err), ent[..., OFF_BORESIGHT])
        key = _rng.substream(np.asarray(world.static["key"], dtype=np.uint64)[:, None], SEEKER_STREAM)
        u = _rng.uniforms(_rng.substream(key, world.t[:, None], idx[None, :]).reshape(-1), 1).reshape(key.shape[0], -1)
        acquired = u < np.exp2(-np.square(off / self._seeker_half))
        dud = np.where(launching, ~acquired, ent[..., DUD] > 0.5)
        turn_max = c.missile_omega_max * dt
        turn = np.where(t_ok & ~dud, np.clip(err, -turn_max, turn_max), 0.0)
        psi2 = _sensors.wrap(psi + turn)
        step = c.missile_speed * dt
        x2 = x + step * np.cos(psi2)
        y2 = y + step * np.sin(psi2)

        out = ent.copy()
        out[..., X] = np.where(go, x2, ent[..., X])
        out[..., Y] = np.where(go, y2, ent[..., Y])
        out[..., PSI] = np.where(go, psi2, ent[..., PSI])
        out[..., V] = np.where(go, c.missile_speed, 0.0)
        out[..., OMEGA] = np.where(go, turn / dt, 0.0)
        out[..., ALIVE] = np.where(go, 1.0, 0.0)
        out[..., COOL] = np.where(go, flight + 1.0, 0.0)
        out[..., TARGET] = np.where(go, tgt, -1.0)
        out[..., DUD] = np.where(go & dud, 1.0, 0.0)
        out[..., OFF_BORESIGHT] = np.where(go, off, 0.0)
        return out

    # -- referee ---------------------------------------------------------------------------------
    def judge(self, prev: World, now: World, actions: np.ndarray, cut_off: np.ndarray | None = None) -> Judgement:
        """Hits, damage, deaths, missile expiry, counters, rewards and ends on the joint truth `now`.

        `cut_off [W, E]` bool marks the fighters cut off from their team's data link this tick:
        they get no team terms (with `team_rewards_need_link`). None: every link up.
        """
        c, F, M = self.config, self.n_fighters, self.n_slots
        W, E = now.ent.shape[:2]
        if cut_off is not None:
            cut_off = np.asarray(cut_off, dtype=bool)
            if cut_off.shape != (W, E):
                raise ValueError(f"cut_off must be [W, E] = {(W, E)}, got {cut_off.shape}")
        ent = now.ent.copy()
        fr, mr = ent[:, :F], ent[:, F:]
        f_alive = (fr[..., ALIVE] > 0.5) & now.active[:, :F]  # alive at the start of the tick

        # Missiles: hit (closest approach to the target during the tick) or expire.
        m_fly = (mr[..., ALIVE] > 0.5) & now.active[:, F:]
        ti = np.maximum(mr[..., TARGET], 0.0).astype(np.intp)  # [W, S]
        rows = np.arange(W)[:, None]
        t_alive = f_alive[rows, ti]
        t_prev, t_now = prev.ent[rows, ti], now.ent[rows, ti]  # [W, S, D] each missile's target
        was = prev.ent[:, F:, ALIVE] > 0.5  # a missile launched this tick left from its owner's previous position
        own_prev = prev.ent[:, self._owner[F:]]
        mx0 = np.where(was, prev.ent[:, F:, X], own_prev[..., X])
        my0 = np.where(was, prev.ent[:, F:, Y], own_prev[..., Y])
        rx0, ry0 = mx0 - t_prev[..., X], my0 - t_prev[..., Y]
        rx1, ry1 = mr[..., X] - t_now[..., X], mr[..., Y] - t_now[..., Y]
        ddx, ddy = rx1 - rx0, ry1 - ry0
        tau = np.clip(-(rx0 * ddx + ry0 * ddy) / np.maximum(ddx * ddx + ddy * ddy, 1e-12), 0.0, 1.0)
        cx, cy = rx0 + tau * ddx, ry0 + tau * ddy
        hit = m_fly & t_alive & (cx * cx + cy * cy <= c.hit_radius * c.hit_radius)
        outside = np.maximum(np.abs(mr[..., X]), np.abs(mr[..., Y])) > self.half
        expire = m_fly & ~hit & ((mr[..., COOL] >= self._life_ticks) | ~t_alive | outside)
        miss = expire & t_alive

        # Damage in missile entity order; the missile that brings a health to 0 scores the kill.
        to = (ti[..., None] == np.arange(F)) & m_fly[..., None]  # [W, S, F] missile -> target
        dmg = np.where(to & hit[..., None], c.missile_damage, 0.0)
        cum = np.cumsum(dmg, axis=1)
        before = np.concatenate([np.zeros((W, 1, F)), cum[:, :-1]], axis=1)
        h0 = fr[..., HEALTH]
        h_m = h0[:, None, :]
        kill_m = hit & ((to & (h_m - before > 0.0) & (h_m - cum <= 0.0)).any(axis=-1))
        h1 = h0 - cum[:, -1]

        # Collisions between alive fighters (any teams).
        gx, gy = fr[..., X], fr[..., Y]
        dx = gx[:, None, :] - gx[:, :, None]  # [W, i, j] offset i -> j
        dy = gy[:, None, :] - gy[:, :, None]
        d = np.sqrt(dx * dx + dy * dy)
        pair_ok = f_alive[:, :, None] & f_alive[:, None, :]
        coll = pair_ok & (d < c.collision_radius) & ~np.eye(F, dtype=bool)
        n_col = coll.sum(axis=-1).astype(np.float64)
        h2 = np.maximum(h1 - c.collision_damage * n_col, 0.0)
        died = f_alive & (h2 <= 0.0)
        alive2 = f_alive & ~died

        # Per-fighter tallies of this tick.
        per = lambda a: a.reshape(W, F, M).sum(axis=-1).astype(np.float64)  # noqa: E731  (counts: exact)
        shot = (fr[..., FIRED] > 0.0) & now.active[:, :F]
        dry = (fr[..., FIRED] == 1.0) & now.active[:, :F]
        hits_f, kills_f, miss_f = per(hit), per(kill_m), per(miss)
        evaded = (to & miss[..., None]).sum(axis=1).astype(np.float64)  # [W, F] by target

        # Ends.
        blue_any, red_any = alive2[:, : self.n_blue].any(axis=-1), alive2[:, self.n_blue :].any(axis=-1)
        terminated = ~(blue_any & red_any)
        truncated = (now.t >= self.max_steps) & ~terminated
        done = terminated | truncated
        winner = np.where(terminated & blue_any, 1.0, 0.0) - np.where(terminated & red_any, 1.0, 0.0)

        # Dense terms on the geometry after the tick, over fighters alive at its start.
        cs, sn = np.cos(fr[..., PSI]), np.sin(fr[..., PSI])
        fwd = cs[..., None] * dx + sn[..., None] * dy
        hmask = self._hostile[None] & f_alive[:, None, :]
        dh = np.where(hmask, d, np.inf)
        jn = np.argmin(dh, axis=-1)
        has_h = hmask.any(axis=-1)
        cols = np.arange(F)[None, :]
        dn = d[rows, cols, jn]
        cos_b = fwd[rows, cols, jn] / np.maximum(dn, 1e-9)
        align = np.where(has_h, np.maximum(cos_b, 0.0), 0.0)
        dev = (dn - c.standoff_d_opt) / c.standoff_d_opt
        standoff = np.where(has_h, np.minimum(dev * dev, c.standoff_cap), 0.0)
        has_l, tgt_l = self._lock(gx, gy, fr[..., PSI], gx, gy, hmask)
        has_l = has_l & f_alive
        lock_to = (tgt_l[..., None] == np.arange(F)) & has_l[..., None]  # [W, i, target]
        n_on = lock_to.sum(axis=1).astype(np.float64)  # [W, target] lockers per hostile
        n_mine = np.where(has_l, n_on[rows, tgt_l], 0.0)
        focus = np.where(n_mine >= 2.0, n_mine - 1.0, 0.0)
        share = np.where(n_mine >= 3.0, n_mine - 2.0, 0.0)
        dmin = c.spread_d_min
        spread = np.zeros((W, F))
        for j in range(F):  # a left-to-right fold over teammates (same bits for any W)
            close = self._mate[None, :, j] & f_alive[:, j : j + 1] & (d[:, :, j] < dmin)
            spread = spread + np.where(close, dmin - d[:, :, j], 0.0)
        wall = np.maximum(np.abs(gx), np.abs(gy)) >= self.half

        terms = {
            "hit": c.rew_hit * hits_f,
            "kill": c.rew_kill * kills_f,
            "survival": np.where(alive2 & done[:, None], c.rew_survival, 0.0),
            "wasted_shot": c.rew_wasted_shot * (dry + miss_f),
            "out_of_bounds": np.where(wall, c.rew_out_of_bounds, 0.0),
            "step": np.full((W, F), c.rew_step),
            "alignment": c.rew_alignment * align,
            "standoff": c.rew_standoff * standoff,
            "focus_fire": c.rew_focus_fire * focus,
            "target_share": c.rew_target_share * share,
            "spread": (c.rew_spread * dmin) * spread,
            "evasion": c.rew_evasion * evaded,
            "collision": c.rew_collision * n_col,
        }
        if cut_off is not None and self.team_link_rewards:
            heard = ~cut_off[:, :F]  # GroupTactics omits the collective signals during link failures
            for k in TEAM_TERMS:
                terms[k] = np.where(heard, terms[k], 0.0)
        rew = np.zeros((W, F))
        for k in REWARD_TERMS:
            terms[k] = np.where(f_alive, terms[k], 0.0)
            rew = rew + terms[k]

        # The world after the referee: health, deaths, counters, spent missiles.
        fr[..., HEALTH] = np.where(f_alive, h2, h0)
        fr[..., ALIVE] = np.where(died, 0.0, fr[..., ALIVE])
        fr[..., V] = np.where(died, 0.0, fr[..., V])
        fr[..., OMEGA] = np.where(died, 0.0, fr[..., OMEGA])
        fr[..., SHOTS] += shot
        fr[..., HITS] += hits_f
        fr[..., KILLS] += kills_f
        fr[..., COLLS] += n_col
        gone = hit | expire
        for col, val in (
            (ALIVE, 0.0),
            (V, 0.0),
            (OMEGA, 0.0),
            (COOL, 0.0),
            (TARGET, -1.0),
            (DUD, 0.0),
            (OFF_BORESIGHT, 0.0),
        ):
            mr[..., col] = np.where(gone, val, mr[..., col])
        world = now.replace(ent=ent)

        out: dict[str, np.ndarray] = {
            "winner": winner,
            "success": (winner > 0).astype(np.float64),  # blue won: the rate every table reports
            "duration": now.t * self.dt,
            "timeout": truncated.astype(np.float64),
        }
        for name, sl in (("blue", slice(0, self.n_blue)), ("red", slice(self.n_blue, F))):
            shots = fr[:, sl, SHOTS].sum(axis=-1)
            hits = fr[:, sl, HITS].sum(axis=-1)
            out[f"{name}_shots"] = shots
            out[f"{name}_hits"] = hits
            out[f"{name}_accuracy"] = np.where(shots > 0, hits / np.maximum(shots, 1.0), np.nan)
            out[f"{name}_kills"] = fr[:, sl, KILLS].sum(axis=-1)
            out[f"{name}_survivors"] = alive2[:, sl].sum(axis=-1).astype(np.float64)
        out["collisions"] = fr[..., COLLS].sum(axis=-1) * 0.5

        rewards = np.zeros((W, E))
        rewards[:, :F] = rew
        facts = [
            np.broadcast_to(winner[:, None], (W, F)),
            died,
            shot,
            hits_f,
            kills_f,
            dry + miss_f,
            evaded,
            n_col,
            wall & f_alive,
        ] + [terms[k] for k in REWARD_TERMS]
        info_arr = np.zeros((len(self.info_keys), W, E))
        info_arr[:, :, :F] = np.stack([np.asarray(a, dtype=np.float64) for a in facts])
        return Judgement(world, rewards, terminated, truncated, out, dict(zip(self.info_keys, info_arr)), info_arr)

    # -- sensing and observation -----------------------------------------------------------------
    def _picture(self, view: World, es, age: np.ndarray | None = None) -> dict:
        """What fighters `es` know, from `view` (own row truth, the others as heard), raw units.

        Own `x, y, psi, v, alive, health, readiness, ready` `[W, k]`; blocks nearest first:
        `h [W, k, <=K, 7]` hostiles (flag, dx, dy, range, bearing, vx, vy), `m [W, k, <=Km, 5]`
        incoming missiles (flag, dx, dy, range, closing), `t [W, k, <=Kt, 3]` teammates (flag,
        dx, dy). Rows not sensed are zeros.
        """
        key = ("picture", tuple(int(e) for e in es))
        if age is None and key in view.cache:
            return view.cache[key]
        c, F = self.config, self.n_fighters
        es = np.asarray(es, dtype=np.intp)
        own = view.ent[:, es]  # [W, k, D]
        ox, oy, opsi, ov = own[..., X], own[..., Y], own[..., PSI], own[..., V]
        me_alive = (own[..., ALIVE] > 0.5) & view.active[:, es]
        known = view.active & (view.ent[..., ALIVE] > 0.5)
        if age is not None:
            known = known & (np.asarray(age) >= 0)
        known = known[:, None, :] & me_alive[..., None]  # [W, k, E]
        fl = view.ent[:, :F]
        ocx, ocy = ox[..., None], oy[..., None]

        # Hostile fighters through the sensor, as they were `sensor_delay` ticks ago.
        hs = _sensors.delayed(fl[..., HIST:], fl[..., list(_HIST_COLS)], c.sensor_delay)[:, None]  # [W, 1, F, 4]
        zr = zb = None
        if self._sensor.noisy:
            zr, zb = _sensors.normals(_sensors.noise_keys(view.static["key"], view.t, es), F)
        cand = known[..., :F] & self._hostile[es][None]
        r = _sensors.sense(self._sensor, ocx, ocy, opsi[..., None], hs[..., 0], hs[..., 1], cand, zr, zb)
        hv = np.where(r.detected, hs[..., 2], 0.0)
        feats = np.stack(
            [
                r.detected.astype(np.float64),
                r.dx,
                r.dy,
                r.range,
                r.bearing,
                hv * np.cos(hs[..., 3]),
                hv * np.sin(hs[..., 3]),
            ],
            axis=-1,
        )
        h = _nearest(np.where(r.detected, r.range, np.inf), feats, c.k_hostiles)

        # Incoming missiles: hostile missiles in flight locked on the observer, within range.
        mr = view.ent[:, None, F:]
        inc = known[..., F:] & (mr[..., TARGET] == es[None, :, None])
        mdx, mdy = mr[..., X] - ocx, mr[..., Y] - ocy
        mrng = np.sqrt(mdx * mdx + mdy * mdy)
        inc = inc & (mrng <= c.detection_range)
        mvx = mr[..., V] * np.cos(mr[..., PSI]) - (ov * np.cos(opsi))[..., None]
        mvy = mr[..., V] * np.sin(mr[..., PSI]) - (ov * np.sin(opsi))[..., None]
        closing = -(mdx * mvx + mdy * mvy) / np.maximum(mrng, 1e-9)
        feats = np.where(inc[..., None], np.stack([np.ones_like(mrng), mdx, mdy, mrng, closing], axis=-1), 0.0)
        m = _nearest(np.where(inc, mrng, np.inf), feats, c.k_missiles)

        # Teammates over the data link: exact, nearest first.
        mate = known[..., :F] & self._mate[es][None]
        tdx, tdy = fl[:, None, :, X] - ocx, fl[:, None, :, Y] - ocy
        feats = np.where(mate[..., None], np.stack([np.ones_like(tdx), tdx, tdy], axis=-1), 0.0)
        t = _nearest(np.where(mate, tdx * tdx + tdy * tdy, np.inf), feats, c.k_mates)

        # Own weapon state.
        busy = view.ent[:, self._slots[es], ALIVE] > 0.5
        pending = own[..., SLOT][..., None] == np.arange(self.n_slots)
        has_slot = (~busy & ~pending).any(axis=-1) & me_alive
        cool = own[..., COOL]
        pic = {
            "x": ox,
            "y": oy,
            "psi": opsi,
            "v": ov,
            "alive": me_alive,
            "h": h,
            "m": m,
            "t": t,
            "readiness": np.where(has_slot, 1.0 - cool / self._cool_ticks, 0.0),
            "ready": has_slot & (cool <= 0.0),
            "health": np.where(me_alive, own[..., HEALTH] / c.max_health, 0.0),
        }
        if age is None:
            view.cache[key] = pic
        return pic

    def _opponent_picture(self, p: dict) -> _opp.Picture:
        h, m, t = p["h"], p["m"], p["t"]
        return _opp.Picture(
            x=p["x"],
            y=p["y"],
            psi=p["psi"],
            v=p["v"],
            health=p["health"],
            ready=p["ready"],
            alive=p["alive"],
            h_flag=_pad(h[..., 0] > 0.5, 1),
            h_dx=_pad(h[..., 1], 1),
            h_dy=_pad(h[..., 2], 1),
            h_range=_pad(h[..., 3], 1),
            h_bearing=_pad(h[..., 4], 1),
            h_vx=_pad(h[..., 5], 1),
            h_vy=_pad(h[..., 6], 1),
            m_flag=_pad(m[..., 0] > 0.5, 1),
            m_dx=_pad(m[..., 1], 1),
            m_dy=_pad(m[..., 2], 1),
            m_range=_pad(m[..., 3], 1),
            m_closing=_pad(m[..., 4], 1),
            t_flag=_pad(t[..., 0] > 0.5, 1),
            t_dx=_pad(t[..., 1], 1),
            t_dy=_pad(t[..., 2], 1),
        )

    def observe(self, view: World, e: int, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, obs_dim]` float32: what entity `e` sees, from `view` only (see the card)."""
        return self.observe_many(view, [e], age)[:, 0]

    def observe_many(self, view: World, es, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, k, obs_dim]` for entities `es`, all from the same `view` (missile slots: zeros)."""
        es = np.asarray([int(e) for e in es], dtype=np.intp)
        W, F = view.ent.shape[0], self.n_fighters
        out = np.zeros((W, len(es), self.obs_size), dtype=_F32)
        fpos = np.flatnonzero(es < F)
        if len(fpos) == 0:
            return out
        p = self._picture(view, es[fpos], age)
        c, h, diag = self.config, self.half, self.diag
        vm = c.v_max
        al = p["alive"]
        cs, sn = np.cos(p["psi"]), np.sin(p["psi"])
        vx, vy = p["v"] * cs, p["v"] * sn
        own = np.stack([p["x"] / h, p["y"] / h, vx / vm, vy / vm, sn, cs, p["health"], p["readiness"]], axis=-1)
        cols = [np.where(al[..., None], own, 0.0)]
        hb, flag = p["h"], p["h"][..., 0]
        on = flag > 0.5
        brg = hb[..., 4]
        hostiles = np.stack(
            [
                flag,
                hb[..., 1] / diag,
                hb[..., 2] / diag,
                np.where(on, np.sin(brg), 0.0),
                np.where(on, np.cos(brg), 0.0),
                np.where(on, (hb[..., 5] - vx[..., None]) / (2 * vm), 0.0),
                np.where(on, (hb[..., 6] - vy[..., None]) / (2 * vm), 0.0),
            ],
            axis=-1,
        )
        mb = p["m"]
        reach = c.missile_speed * c.missile_life_s
        missiles = np.stack([mb[..., 0], mb[..., 3] / reach, mb[..., 4] / (c.missile_speed + vm)], axis=-1)
        tb = p["t"]
        mates = np.stack([tb[..., 0], tb[..., 1] / diag, tb[..., 2] / diag], axis=-1)
        for block, k in ((hostiles, c.k_hostiles), (missiles, c.k_missiles), (mates, c.k_mates)):
            block = _pad(block, k, axis=-2)
            cols.append(block.reshape(block.shape[:-2] + (-1,)))
        obs = np.concatenate(cols, axis=-1)
        # Float32 rounding is monotonic and keeps ±1, so clipping after it gives the same.
        out[:, fpos] = obs
        np.minimum(out, 1.0, out=out)
        return np.maximum(out, -1.0, out=out)

    def global_state(self, world: World, ego: int | None = None) -> np.ndarray:
        """`[W, 9F + 5S]` float32: per fighter `x/h, y/h, vx/v_max, vy/v_max, cos ψ, sin ψ, health,
        readiness, alive` (ego first, then entity order), then per missile slot in entity order
        `in flight, x/h, y/h, cos ψ, sin ψ`. Dead fighters, free slots and inactive rows are zeros."""
        c, F, h = self.config, self.n_fighters, self.half
        order = np.arange(F) if ego is None or int(ego) >= F else self._ego_order[int(ego)]
        fr = world.ent[:, order]
        al = (fr[..., ALIVE] > 0.5) & world.active[:, order]
        cs, sn = np.cos(fr[..., PSI]), np.sin(fr[..., PSI])
        ready = 1.0 - fr[..., COOL] / self._cool_ticks
        f = np.stack(
            [
                fr[..., X] / h,
                fr[..., Y] / h,
                fr[..., V] * cs / c.v_max,
                fr[..., V] * sn / c.v_max,
                cs,
                sn,
                fr[..., HEALTH] / c.max_health,
                ready,
                np.ones_like(cs),
            ],
            axis=-1,
        )
        f = np.where(al[..., None], f, 0.0)
        mr = world.ent[:, F:]
        mal = (mr[..., ALIVE] > 0.5) & world.active[:, F:]
        m = np.stack(
            [np.ones_like(mr[..., X]), mr[..., X] / h, mr[..., Y] / h, np.cos(mr[..., PSI]), np.sin(mr[..., PSI])],
            axis=-1,
        )
        m = np.where(mal[..., None], m, 0.0)
        W = world.ent.shape[0]
        out = np.concatenate([f.reshape(W, -1), m.reshape(W, -1)], axis=-1)
        return np.clip(out, -1.0, 1.0).astype(_F32)

    # -- scripted fighters -----------------------------------------------------------------------
    def scripted_policy(self, view: World, e: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """The action `[W, 3]` of entity `e` from its view: rule-based or random (`*_policy`).

        A missile slot and a dead fighter get zeros. The rule-based
        controller senses like an agent (`fedmarl.sim.opponents`); it is computed for the whole team
        in one batch per view (each row depends only on that fighter's own row and the others
        as heard, so the bits are those of computing it alone). The random policy draws from
        `rng` when given, else from the world's key, the tick and `e` (counter-based).
        """
        e = int(e)
        W = view.ent.shape[0]
        if e >= self.n_fighters:
            return np.zeros((W, 3), dtype=_F32)
        team = int(self._team[e])
        levels = self._policy[team]
        if len(levels) == 1:
            return self._scripted_level(levels[0], view, e, team, rng)
        # A mix: world w flies levels[w % n]; each level is worked out over every world (its rows
        # depend on their own world only) and each world keeps its own level's row.
        which = np.asarray(levels)[np.arange(W) % len(levels)]
        out = np.empty((W, 3), dtype=_F32)
        for level in dict.fromkeys(levels):  # each level once, in the order named
            rows = which == level
            out[rows] = self._scripted_level(level, view, e, team, rng)[rows]
        return out

    def _scripted_level(self, level: str, view: World, e: int, team: int, rng) -> np.ndarray:
        W = view.ent.shape[0]
        alive = (view.ent[:, e, ALIVE] > 0.5)[:, None]
        if level == "random":
            if rng is not None:
                a = rng.uniform(-1.0, 1.0, (W, 3)).astype(_F32)
            else:
                a = random_action(view.static["key"], view.t, e, 3)
            return np.where(alive, a, 0.0).astype(_F32)
        members = self.blue_idx if team == 0 else self.red_idx
        key = ("scripted", team, level)
        acts = view.cache.get(key)
        if acts is None:
            pic = self._opponent_picture(self._picture(view, members))
            acts = view.cache[key] = _opp.rule_based(level, pic, self._rule)
        return acts[:, members.index(e)].copy()

    # -- drawing ---------------------------------------------------------------------------------
    def render_info(self, world: World, w: int) -> dict[str, np.ndarray]:
        """The arena and `entity_kind [E]` ("fighter" / "missile"; a free slot has `alive` False)."""
        h = self.half
        kind = ["fighter"] * self.n_fighters + ["missile"] * (self.n_fighters * self.n_slots)
        return {
            "arena": np.array([-h, -h, h, h]),
            "circles": np.zeros((0, 3)),
            "circle_kind": np.array([], dtype=str),
            "entity_kind": np.array(kind),
        }

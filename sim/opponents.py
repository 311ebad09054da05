"""Rule-based dogfight opponents (paper 002, §2.2): easy, medium, hard.

A finite-state pursue-and-engage controller that acts only on what the fighter senses (its
`Picture`, built by the scenario through `fedmarl.sim.sensors`, so it is subject to the same
detection range, field of view, noise and delay as a learning agent). Pure numpy over any
leading axes (`[W, k]` fighters); the state is re-derived every tick from the picture, so
the controller needs no memory and any process computes the same action.

| level | fires when the sensed target is | extra |
|---|---|---|
| easy | within 30° of the nose and in weapon range | pure pursuit at full throttle, no evasion |
| medium | within 15° | retreats from an incoming missile closer than `retreat_missile_range`: turns away from it until it is on the beam (90° off the nose) |
| hard | within 8° | range optimization: throttle holding `d_opt` to the target; beams (turns across) an incoming missile closer than `evade_range` |

Every level flies pure pursuit (nose on the sensed target), turns back toward the centre when
its nose points out of the arena within `wall_lookahead`, breaks hard away from a fighter
(hostile or teammate) closer than `avoid_range` ahead of it, and flies toward the centre when
it senses no hostile.

Why these and not more (the paper gives only the tolerances, "retreating maneuvers" and "range
optimization"; the rest is ours, chosen so that the levels are ordered by strength, issue 13,
measured by `scripts/dogfight/roundrobin.py`): the missile's seeker acquires less often
the farther the target is off the nose at launch (`seeker_half_angle_deg`), so a wide firing
tolerance buys volume of fire with duds; and a missile turns no faster than a fighter, so a
beam turn started in time defeats it some of the time. A retreat that turns the tail to a
missile (2.7 times a fighter's speed) never outruns it and is measured worse than flying on,
so medium's retreat stops at the beam; medium no longer retreats from a hostile nearer than 3 u
(turning the tail to a pursuer hands it the shot: with that retreat easy beat medium 73-26 in
100 games, without it 43-40, before the beam). Hard aims at the target, not a lead point: the
missile flies pure pursuit and its seeker is keyed to the target's angle off the nose, so a
lead angle is an off-boresight launch (hard beat easy 45-33 leading, 57-21 not). The figures
and the rest of what was tried: docs/notebook/dogfight.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

LEVELS = ("easy", "medium", "hard")
TOLERANCE_DEG = {"easy": 30.0, "medium": 15.0, "hard": 8.0}


class Picture(NamedTuple):
    """What a fighter knows, arrays over leading axes `[...]` (hostiles / missiles add one axis).

    Own: `x, y, psi, v, health` (fraction of full), `ready` (bool: it may fire now), `alive`.
    Hostiles, nearest first (`[..., K]`): `h_flag` (bool), `h_dx, h_dy` (measured offset),
    `h_range, h_bearing` (measured; bearing off the nose), `h_vx, h_vy` (their velocity).
    Incoming missiles, nearest first (`[..., Km]`): `m_flag`, `m_dx, m_dy`, `m_range`, `m_closing`.
    Teammates, nearest first (`[..., Kt]`): `t_flag`, `t_dx, t_dy`.
    """

    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    health: np.ndarray
    ready: np.ndarray
    alive: np.ndarray
    h_flag: np.ndarray
    h_dx: np.ndarray
    h_dy: np.ndarray
    h_range: np.ndarray
    h_bearing: np.ndarray
    h_vx: np.ndarray
    h_vy: np.ndarray
    m_flag: np.ndarray
    m_dx: np.ndarray
    m_dy: np.ndarray
    m_range: np.ndarray
    m_closing: np.ndarray
    t_flag: np.ndarray
    t_dx: np.ndarray
    t_dy: np.ndarray


@dataclass(frozen=True)
class RuleParams:
    """The fighter's limits and the controller's few constants (from the scenario's config)."""

    half_extent: float
    dt: float
    omega_max: float
    min_range: float
    max_range: float
    d_opt: float
    wall_lookahead: float = 5.0
    """Distance ahead of the nose (arena units) that must stay inside the arena, else turn to the centre."""
    wall_margin: float = 2.0
    """The look-ahead point must stay this far inside the walls."""
    retreat_missile_range: float = 6.0
    """Medium turns away from an incoming missile nearer than this, onto the beam (measured: a later turn is hit more often)."""
    evade_range: float = 5.0
    """Hard beams an incoming missile nearer than this."""
    range_gain: float = 0.5
    """Hard's throttle per unit of range error to `d_opt`."""
    avoid_range: float = 2.5
    """Every level breaks away from a fighter (hostile or teammate) nearer than this ahead of it."""


def _wrap(a):
    return a - 2.0 * np.pi * np.rint(a * (0.5 / np.pi))


def rule_based(level: str, pic: Picture, p: RuleParams) -> np.ndarray:
    """Actions `[..., 3]` float32 in [-1, 1] (throttle, turn, fire) of `level` for `pic`."""
    if level not in LEVELS:
        raise ValueError(f"unknown rule-based level {level!r}; expected one of {LEVELS}")
    tol = np.deg2rad(TOLERANCE_DEG[level])
    has = pic.h_flag[..., 0]
    rng, brg = pic.h_range[..., 0], pic.h_bearing[..., 0]
    # Aim point: the target itself (pure pursuit; see the module docstring for why hard does not lead).
    want = np.where(has, np.arctan2(pic.h_dy[..., 0], pic.h_dx[..., 0]), np.arctan2(-pic.y, -pic.x))
    throttle = np.ones_like(pic.x)
    if level == "hard":
        throttle = np.where(has, np.clip((rng - p.d_opt) * p.range_gain, -1.0, 1.0), 1.0)

    m_has, m_rng = pic.m_flag[..., 0], pic.m_range[..., 0]
    # Beam: put the nearest incoming missile on the wing (90° off its line of sight), on the side
    # we already face, so the missile (no more agile than a fighter) has to turn hardest.
    to_m = np.arctan2(pic.m_dy[..., 0], pic.m_dx[..., 0])
    side = np.where(_wrap(pic.psi - to_m) >= 0.0, 1.0, -1.0)
    beam = to_m + side * (0.5 * np.pi)
    if level in ("medium", "hard"):
        reach = p.retreat_missile_range if level == "medium" else p.evade_range
        evade = m_has & (m_rng < reach)
        want = np.where(evade, beam, want)
        throttle = np.where(evade, 1.0, throttle)

    # The walls win over the target: look ahead along the nose.
    c, s = np.cos(pic.psi), np.sin(pic.psi)
    lx, ly = pic.x + p.wall_lookahead * c, pic.y + p.wall_lookahead * s
    lim = p.half_extent - p.wall_margin
    out = (np.abs(lx) > lim) | (np.abs(ly) > lim)
    want = np.where(out, np.arctan2(-pic.y, -pic.x), want)

    err = _wrap(want - pic.psi)
    turn = np.clip(err / (p.omega_max * p.dt), -1.0, 1.0)  # dead-beat up to the turn-rate limit
    # And a fighter about to be rammed wins over the walls: hard turn away from it.
    t_rng = np.sqrt(pic.t_dx[..., 0] ** 2 + pic.t_dy[..., 0] ** 2)
    use_t = pic.t_flag[..., 0] & (~has | (t_rng < rng))
    near = np.where(use_t, t_rng, np.where(has, rng, np.inf))
    n_dx = np.where(use_t, pic.t_dx[..., 0], pic.h_dx[..., 0])
    n_dy = np.where(use_t, pic.t_dy[..., 0], pic.h_dy[..., 0])
    n_brg = _wrap(np.arctan2(n_dy, n_dx) - pic.psi)
    avoid = (near < p.avoid_range) & (np.abs(n_brg) < 0.5 * np.pi)
    turn = np.where(avoid, np.where(n_brg >= 0.0, -1.0, 1.0), turn)
    fire = pic.ready & has & (np.abs(brg) <= tol) & (rng >= p.min_range) & (rng <= p.max_range)
    act = np.stack([throttle, turn, np.where(fire, 1.0, -1.0)], axis=-1)
    return np.where(pic.alive[..., None], act, 0.0).astype(np.float32)

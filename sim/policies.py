"""Scripted controllers: the artificial-potential-field intruder (paper 000, §1.3) and random.

Both are pure functions of what the controlled entity senses (its own state and the
positions of the others it knows of), written in lanes (`fedmarl.sim.lanes`) so one world and W
worlds agree bit for bit, and the process that owns a scripted UAV computes exactly what
the one-process simulator computes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fedmarl.sim import rng as _rng


@dataclass(frozen=True)
class ApfParams:
    """Gains of the APF (§1.3) and of the loop that turns its force into a unicycle action.

    Attraction `k_attr Δ/|Δ|²` pulls toward the asset at the origin; each defender nearer
    than `d_rep` pushes with `k_rep Δ/|Δ|³`; the nearest wall pushes with `k_bound Δ/|Δ|³`
    along its normal. Distances are floored at `d_min` so no force is infinite.
    """

    half_extent: float
    k_attr: float
    k_rep: float
    d_rep: float
    k_bound: float
    d_min: float
    a_min: float
    a_max: float
    omega_max: float
    alpha_max: float
    k_heading: float
    k_omega: float


def apf_force(L, x, y, r2, threats, p: ApfParams):
    """The APF resultant force `(fx, fy)` on an intruder at `(x, y)`.

    Args:
        L: the lanes (`fedmarl.sim.lanes.ScalarLanes` or `ArrayLanes`).
        x, y: the intruder's position; `r2` its squared distance to the asset.
        threats: per sensed defender `(dx, dy, d, known)`: the offset from the defender to
            the intruder, its length, and whether the defender is sensed at all.
        p: the gains.

    The nearest wall is the one with the smaller gap; at an exact tie (the diagonal) both
    push, the corner being the nearest boundary point's two sides.
    """
    inv = -p.k_attr / L.maximum(r2, p.d_min * p.d_min)
    fx, fy = x * inv, y * inv
    for dx, dy, d, known in threats:
        d = L.maximum(d, p.d_min)
        coef = L.where(known & (d < p.d_rep), p.k_rep / (d * d * d), 0.0)
        fx = fx + coef * dx
        fy = fy + coef * dy
    gx = L.maximum(p.half_extent - L.absolute(x), p.d_min)
    gy = L.maximum(p.half_extent - L.absolute(y), p.d_min)
    fx = fx - L.where(gx <= gy, L.sign(x) * (p.k_bound / (gx * gx)), 0.0)
    fy = fy - L.where(gy <= gx, L.sign(y) * (p.k_bound / (gy * gy)), 0.0)
    return fx, fy


def force_to_action(L, fx, fy, c, s, omega, p: ApfParams):
    """A desired planar acceleration as a normalized unicycle action `(u0, u1)` in [-1, 1].

    `c, s` are the cosine and sine of the heading and `omega` the turn rate. The unicycle
    cannot accelerate sideways, so the force's component along the heading is the linear
    acceleration, and its direction is a heading set-point tracked by a cascade:
    `omega_ref = clip(k_heading * heading_error, ±omega_max)`,
    `alpha = k_omega * (omega_ref - omega)`; both normalized as the action space of §2.3.
    """
    along = fx * c + fy * s
    across = fy * c - fx * s
    err = L.arctan2([across], [along])[0]  # heading error in [-pi, pi], no wrap needed
    om_ref = L.clip(err * p.k_heading, -p.omega_max, p.omega_max)
    u0 = (along - p.a_min) * (2.0 / (p.a_max - p.a_min)) - 1.0
    u1 = (om_ref - omega) * (p.k_omega / p.alpha_max)
    return L.clip(u0, -1.0, 1.0), L.clip(u1, -1.0, 1.0)


def random_action(keys: np.ndarray, t: np.ndarray, e: int, act_dim: int) -> np.ndarray:
    """Uniform actions in [-1, 1] `[W, act_dim]` float32, a function of (world key, tick, entity)."""
    u = _rng.uniforms(_rng.substream(keys, t, e), act_dim)
    return (2.0 * u - 1.0).astype(np.float32)


def apf_action_scalar(x, y, r2, threats, c, s, omega, p: ApfParams):
    """`force_to_action(apf_force(...))` for one world (Python floats), lane operations inlined.

    The same operations in the same order as the two functions with `ScalarLanes` (so the
    same bits; the W-world tests hold them together); the one-world ParallelEnv calls this
    every tick, where the lane calls would cost more than the arithmetic. It is
    `apf_heading_scalar`, the arctan2, then `apf_finish_scalar`: split so that a caller can
    batch the arctan2 with others (`fedmarl.sim.scenarios.encircle_one`).
    """
    along, across = apf_heading_scalar(x, y, r2, threats, c, s, p)
    return apf_finish_scalar(along, float(np.arctan2(across, along)), omega, p)


def apf_heading_scalar(x, y, r2, threats, c, s, p: ApfParams) -> tuple[float, float]:
    """The APF force's components `(along, across)` the heading `(c, s)`, one world."""
    d_min = p.d_min
    q = d_min * d_min
    inv = -p.k_attr / (r2 if not q > r2 else q)
    fx, fy = x * inv, y * inv
    for dx, dy, d, known in threats:
        d = d if not d_min > d else d_min
        coef = p.k_rep / (d * d * d) if known and d < p.d_rep else 0.0
        fx = fx + coef * dx
        fy = fy + coef * dy
    gx = p.half_extent - abs(x)
    gx = gx if not d_min > gx else d_min
    gy = p.half_extent - abs(y)
    gy = gy if not d_min > gy else d_min
    sx = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    sy = 1.0 if y > 0.0 else (-1.0 if y < 0.0 else 0.0)
    fx = fx - (sx * (p.k_bound / (gx * gx)) if gx <= gy else 0.0)
    fy = fy - (sy * (p.k_bound / (gy * gy)) if gy <= gx else 0.0)
    return fx * c + fy * s, fy * c - fx * s


def apf_finish_scalar(along: float, err: float, omega: float, p: ApfParams) -> tuple[float, float]:
    """The action `(u0, u1)` from `along`, the heading error `err = arctan2(across, along)`
    and the turn rate, one world (the tail of `force_to_action`)."""
    om_max = p.omega_max
    om_ref = err * p.k_heading
    om_ref = -om_max if om_ref < -om_max else (om_max if om_ref > om_max else om_ref)
    u0 = (along - p.a_min) * (2.0 / (p.a_max - p.a_min)) - 1.0
    u1 = (om_ref - omega) * (p.k_omega / p.alpha_max)
    return (-1.0 if u0 < -1.0 else (1.0 if u0 > 1.0 else u0)), (-1.0 if u1 < -1.0 else (1.0 if u1 > 1.0 else u1))

"""Planar unicycle with acceleration inputs (paper 000, §1.2), Euler-integrated.

State columns of an entity row: `x, y, v, psi, omega` (m, m, m/s, rad, rad/s). Inputs: linear
acceleration `a` and angular acceleration `alpha`. One step of length `dt`:

    a'     = clip(a, a_min, a_max)            alpha' = clip(alpha, -alpha_max, alpha_max)
    x     += v cos(psi) dt                    y     += v sin(psi) dt      (then clamped to the walls)
    psi   += omega dt  (wrapped to [-pi, pi])
    v      = clip(v + a' dt, 0, v_max)        omega  = clip(omega + alpha' dt, -omega_max, omega_max)

This is explicit (forward) Euler: position uses the speed and heading at the start of the
tick, as the paper's "Euler integration" says. Each entity is stepped on its own, in float64,
with no reduction across entities, so stepping entities one at a time or all together gives
the same bits; that is what lets one process step only its own UAV. The math is written once
in "lanes" (`fedmarl.sim.lanes`), so one world (Python floats) and W worlds (arrays) agree too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fedmarl.sim.lanes import ScalarLanes, lanes_for

X, Y, V, PSI, OMEGA = 0, 1, 2, 3, 4
UNICYCLE_DIM = 5
_PI = np.pi
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class UnicycleLimits:
    """Per-entity limits, each a float64 array `[k]`."""

    v_max: np.ndarray
    a_min: np.ndarray
    a_max: np.ndarray
    omega_max: np.ndarray
    alpha_max: np.ndarray

    @staticmethod
    def of(rows) -> UnicycleLimits:
        """From a list of `(v_max, a_min, a_max, omega_max, alpha_max)`, one per entity."""
        a = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
        return UnicycleLimits(*(np.ascontiguousarray(a[:, i]) for i in range(5)))

    def take(self, idx) -> UnicycleLimits:
        """The limits of entities `idx` (same order)."""
        return UnicycleLimits(*(getattr(self, f)[np.asarray(idx, dtype=np.intp)] for f in _FIELDS))

    def rows(self) -> list[tuple[float, float, float, float, float]]:
        """Per entity `(v_max, a_min, a_max, omega_max, alpha_max)` as Python floats."""
        return [tuple(r) for r in np.stack([getattr(self, f) for f in _FIELDS], axis=-1).tolist()]


_FIELDS = ("v_max", "a_min", "a_max", "omega_max", "alpha_max")
_INV_TWO_PI = 1.0 / _TWO_PI
_RINT_MAGIC = 6755399441055744.0  # 1.5 * 2**52: adding it rounds to an integer (half to even)
_RINT_LIMIT = 2251799813685248.0  # 2**51


def unicycle_row(L, row, u0, u1, lim: tuple, dt: float, half_extent: float | None, c, s) -> list:
    """One entity's Euler step in lanes `L` (see `fedmarl.sim.lanes`): returns the new row.

    Args:
        L: `ScalarLanes` or `ArrayLanes`.
        row: `[x, y, v, psi, omega]` lane values.
        u0, u1: the normalized action in [-1, 1] (clipped; NaN reads as 0).
        lim: `(v_max, a_min, a_max, omega_max, alpha_max)` of this entity.
        dt: the tick in seconds.
        half_extent: half-size of the walled square arena at the origin, or None.
        c, s: `cos(psi)`, `sin(psi)` (computed by the caller in one batched call).
    """
    x, y, v, psi, om = row
    v_max, a_min, a_max, om_max, al_max = lim
    # §2.3: u0 in [-1, 1] onto [a_min, a_max], u1 onto [-alpha_max, alpha_max].
    a = L.clip(a_min + (L.clip_unit(u0) + 1.0) * (0.5 * (a_max - a_min)), a_min, a_max)
    alpha = L.clip(L.clip_unit(u1) * al_max, -al_max, al_max)
    x2 = x + (v * c) * dt
    y2 = y + (v * s) * dt
    if half_extent is not None:
        x2 = L.clip(x2, -half_extent, half_extent)
        y2 = L.clip(y2, -half_extent, half_extent)
    psi2 = psi + om * dt
    psi2 = psi2 - _TWO_PI * L.rint(psi2 * _INV_TWO_PI)  # wrap to [-pi, pi]
    return [x2, y2, L.clip(v + a * dt, 0.0, v_max), psi2, L.clip(om + alpha * dt, -om_max, om_max)]


def step_unicycle(
    ent: np.ndarray,
    actions: np.ndarray,
    lim,
    dt: float,
    half_extent: float | None = None,
) -> np.ndarray:
    """One Euler step of `ent [W, k, >=5]` (unicycle columns first) under normalized
    `actions [W, k, 2]`; returns a new `[W, k, 5]` array. Entities never interact here.

    `half_extent`, when given, is the half-size of a square arena centred at the origin: the
    position is clamped to it (a wall), keeping the speed, so the entity slides along it.
    `lim` is a `UnicycleLimits` or its `rows()` (one tuple per entity).
    """
    L = lanes_for(ent.shape[0])
    rows = L.split(ent)
    cs, sn = L.cos_sin([rows[e][PSI] for e in range(ent.shape[1])])
    return step_rows(L, rows, actions, lim.rows() if isinstance(lim, UnicycleLimits) else lim, dt, half_extent, cs, sn)


def step_rows_scalar(rows, us, lims, dt: float, half_extent: float | None, cs, sn) -> list:
    """`unicycle_row` over every row of one world (Python floats), the lane operations inlined.

    The same operations in the same order as `unicycle_row` with `ScalarLanes` (so the same
    bits); it exists because the one-world ParallelEnv spends most of its time in calls.
    """
    new = []
    lo = None if half_extent is None else -half_extent
    # `if not lo <= q <= hi` is the in-range test of a clip; inside it the same selections as
    # `ScalarLanes.clip` (NaN, which fails every comparison, reads as 0 for the inputs).
    for row, u, (v_max, a_min, a_max, om_max, al_max), c, s in zip(rows, us, lims, cs, sn):
        x, y, v, psi, om = row[:5]
        u0, u1 = u[0], u[1]
        if not -1.0 <= u0 <= 1.0:
            u0 = -1.0 if u0 < -1.0 else (1.0 if u0 > 1.0 else 0.0)
        if not -1.0 <= u1 <= 1.0:
            u1 = -1.0 if u1 < -1.0 else (1.0 if u1 > 1.0 else 0.0)
        a = a_min + (u0 + 1.0) * (0.5 * (a_max - a_min))
        if not a_min <= a <= a_max:
            a = a_min if a < a_min else (a_max if a > a_max else a)
        alpha = u1 * al_max
        if not -al_max <= alpha <= al_max:
            alpha = -al_max if alpha < -al_max else (al_max if alpha > al_max else alpha)
        x2 = x + (v * c) * dt
        y2 = y + (v * s) * dt
        if lo is not None:
            if not lo <= x2 <= half_extent:
                x2 = lo if x2 < lo else (half_extent if x2 > half_extent else x2)
            if not lo <= y2 <= half_extent:
                y2 = lo if y2 < lo else (half_extent if y2 > half_extent else y2)
        psi2 = psi + om * dt
        q = psi2 * _INV_TWO_PI
        # float(round(q)) (half to even) by the 1.5 * 2**52 trick, exact for |q| < 2**51.
        k = (q + _RINT_MAGIC) - _RINT_MAGIC if -_RINT_LIMIT < q < _RINT_LIMIT else float(round(q))
        psi2 = psi2 - _TWO_PI * k  # wrap to [-pi, pi]
        v2 = v + a * dt
        if not 0.0 <= v2 <= v_max:
            v2 = 0.0 if v2 < 0.0 else (v_max if v2 > v_max else v2)
        om2 = om + alpha * dt
        if not -om_max <= om2 <= om_max:
            om2 = -om_max if om2 < -om_max else (om_max if om2 > om_max else om2)
        new.append([x2, y2, v2, psi2, om2])
    return new


def step_rows(L, rows, actions: np.ndarray, lims, dt: float, half_extent: float | None, cs, sn) -> np.ndarray:
    """`step_unicycle` on rows already split into lanes, with their cos/sin of psi given."""
    us = L.split_f64(actions)
    if L is ScalarLanes:
        new = step_rows_scalar(rows, us, lims, dt, half_extent, cs, sn)
    else:
        new = [
            unicycle_row(L, rows[e], us[e][0], us[e][1], lims[e], dt, half_extent, cs[e], sn[e])
            for e in range(len(lims))
        ]
    return L.pack(new)

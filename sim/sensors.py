"""A sensor model: detection range, field of view, Gaussian range/bearing noise, delay (paper 002, §2.2).

What one observer measures of a set of targets, vectorized over any leading axes
(typically `[W, k observers, n targets]`), in pure numpy:

* **Detection** uses the true geometry: a target is detected when it is a candidate (alive,
  known to the observer), within `detection_range` and within the field of view, i.e. its
  bearing off the observer's nose satisfies `|β| <= fov/2` (360° sees everything).
* **Noise**: the measured range is `max(r + σ_r z_r, 0)` and the measured bearing
  `wrap(β + σ_β z_β)`; the relative position the observer reports is rebuilt from them,
  `r̃ (cos(ψ + β̃), sin(ψ + β̃))`. With both σ zero the true offsets are returned as they are.
* **Randomness** is counter-based (`fedmarl.sim.rng`): the normals of observer `o` at tick `t` come
  from `substream(world_key, SENSOR_STREAM, t, o)`, the pair of target `j` being always draws
  `2j, 2j+1`. The same reading is therefore drawn in any process and in any batch, and does
  not depend on which other targets are present.
* **Delay**: a target is seen as it was `delay` ticks ago. The past is kept where the
  runtime can see it, in the target's own state row: a block of `delay` snapshots of a few
  columns, shifted by the entity's own step (`push_history`), read by `delayed`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from fedmarl.sim import rng as _rng

SENSOR_STREAM = 0x53454E53  # "SENS": keeps sensor draws apart from the random policy's (key, t, e)
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class SensorParams:
    """The sensor of one observer type.

    Attributes:
        detection_range: targets farther than this are not detected (same unit as positions).
        fov: full field of view in rad (2π: all around).
        range_std: standard deviation of the range noise.
        bearing_std: standard deviation of the bearing noise in rad.
        delay: observation delay in ticks (0: the present).
    """

    detection_range: float
    fov: float = _TWO_PI
    range_std: float = 0.0
    bearing_std: float = 0.0
    delay: int = 0

    @property
    def noisy(self) -> bool:
        return self.range_std > 0.0 or self.bearing_std > 0.0


class Reading(NamedTuple):
    """What the observer measures of each target (all arrays of one shape).

    `detected` bool; `range` and `bearing` (rad, off the nose, in [-π, π]) as measured;
    `dx`, `dy` the measured offset target − observer in the world frame. Undetected targets
    hold zeros.
    """

    detected: np.ndarray
    range: np.ndarray
    bearing: np.ndarray
    dx: np.ndarray
    dy: np.ndarray


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-π, π] (the same rule as `fedmarl.sim.kinematics`)."""
    return a - _TWO_PI * np.rint(a * (1.0 / _TWO_PI))


def noise_keys(world_keys: np.ndarray, t: np.ndarray, observers) -> np.ndarray:
    """`[W, k]` uint64 keys of the sensor draws of observers `observers [k]` at ticks `t [W]`."""
    w = np.asarray(world_keys, dtype=np.uint64).reshape(-1, 1)
    tt = np.asarray(t, dtype=np.int64).reshape(-1, 1)
    o = np.asarray(observers, dtype=np.int64).reshape(1, -1)
    k = _rng.substream(w, SENSOR_STREAM)
    return _rng.substream(k, tt, o).reshape(w.shape[0], o.shape[1])


def normals(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Two independent standard normal arrays `keys.shape + (n,)` (Box–Muller on draws 2j, 2j+1)."""
    u = _rng.uniforms(keys.reshape(-1), 2 * n).reshape(keys.shape + (n, 2))
    rho = np.sqrt(-2.0 * np.log(1.0 - u[..., 0]))  # 1 - u in (0, 1]: never log(0)
    ang = _TWO_PI * u[..., 1]
    return rho * np.cos(ang), rho * np.sin(ang)


def sense(p: SensorParams, ox, oy, opsi, tx, ty, candidate, z_range=None, z_bearing=None) -> Reading:
    """Measure targets at `(tx, ty)` from observers at `(ox, oy)` heading `opsi`.

    All inputs broadcast together (e.g. observers `[W, k, 1]`, targets `[W, 1, n]`);
    `candidate` marks the targets that can be sensed at all (alive, known). `z_range` and
    `z_bearing` are standard normals of the broadcast shape, needed only when `p.noisy`.
    """
    dx, dy = tx - ox, ty - oy
    c, s = np.cos(opsi), np.sin(opsi)
    fwd, lat = c * dx + s * dy, c * dy - s * dx
    r = np.sqrt(dx * dx + dy * dy)
    b = np.arctan2(lat, fwd)
    det = candidate & (r <= p.detection_range)
    if p.fov < _TWO_PI:
        det = det & (np.abs(b) <= 0.5 * p.fov)
    if p.noisy:
        r = np.maximum(r + p.range_std * z_range, 0.0)
        b = wrap(b + p.bearing_std * z_bearing)
        h = opsi + b
        dx, dy = r * np.cos(h), r * np.sin(h)
    z = 0.0
    return Reading(det, np.where(det, r, z), np.where(det, b, z), np.where(det, dx, z), np.where(det, dy, z))


# -- the delay line ----------------------------------------------------------------------------


def push_history(hist: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The delay line one tick later: `current [..., f]` goes in front, the oldest drops out.

    `hist [..., delay*f]` holds snapshot i (0 = one tick ago) in columns `i*f:(i+1)*f`.
    """
    f = current.shape[-1]
    if hist.shape[-1] == 0:
        return hist.copy()
    return np.concatenate([current, hist[..., : hist.shape[-1] - f]], axis=-1)


def delayed(hist: np.ndarray, current: np.ndarray, delay: int) -> np.ndarray:
    """The snapshot `delay` ticks old: `current` for 0, else block `delay - 1` of `hist`."""
    if delay == 0:
        return current
    f = current.shape[-1]
    return hist[..., (delay - 1) * f : delay * f]

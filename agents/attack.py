"""Byzantine members for robustness studies: what a poisoned update looks like.

A member named in ``fed.byzantine`` trains like the others but publishes, instead of its
parameters ``w``, one of (``g`` = the last global model it adopted, or ``w`` itself before the
first one; the FedAvg update is the step ``w − g``):

- ``scale``:     ``g + s · (w − g)``      (``fed.byzantine_scale``, default 100: a boosted update)
- ``sign_flip``: ``g − (w − g)``           (the honest step, reversed)
- ``random``:    Gaussian noise with each tensor's own mean and standard deviation (plausible
  garbage, the same size as the model)

The attack is deterministic in (run seed, UAV, round), so an attacked run is as reproducible
as an honest one, in one process or many. Pure numpy: nothing here knows the transport.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fedmarl import streams

KINDS = ("scale", "sign_flip", "random")


def poison(
    kind: str,
    params: Mapping[str, np.ndarray],
    last_global: Mapping[str, np.ndarray] | None,
    scale: float,
    seed: int,
    uav_index: int,
    rnd: int,
) -> dict[str, np.ndarray]:
    """The update a Byzantine member publishes in round ``rnd`` in place of ``params``."""
    if kind not in KINDS:
        raise ValueError(f"unknown attack {kind!r}; expected one of {KINDS}")
    out = {}
    rng = streams.generator(seed, streams.BYZANTINE, uav_index, rnd)
    for name in sorted(params):
        w = np.asarray(params[name], dtype=np.float32)
        g = np.asarray(last_global[name], dtype=np.float32) if last_global and name in last_global else w
        if kind == "scale":
            p = g + np.float32(scale) * (w - g)
        elif kind == "sign_flip":
            p = g - (w - g)
        else:
            p = rng.normal(float(w.mean()), float(w.std()) + 1e-8, size=w.shape)
        out[name] = np.ascontiguousarray(p, dtype=np.float32)
    return out

"""Helpers for the sim tests: hand-built worlds of encircle_v0 (a unique module name on purpose)."""

from __future__ import annotations

import numpy as np
from fedmarl.sim.core import World


def world_of(core, rows, *, t=0, active=None, key=0) -> World:
    """A one-world World from per-entity rows `(x, y, v, psi, omega)` (missing tail = 0)."""
    ent = np.zeros((1, core.n_entities, core.entity_dim))
    for e, r in enumerate(rows):
        ent[0, e, : len(r)] = r
    act = None if active is None else np.asarray(active, dtype=bool).reshape(1, -1)
    return World(ent, np.array([t]), {"key": np.array([key], dtype=np.uint64)}, act)


def judge_rows(core, rows, *, t=1, active=None):
    """Judge the hand-built state `rows` (prev = the same state one tick earlier)."""
    now = world_of(core, rows, t=t, active=active)
    prev = world_of(core, rows, t=t - 1, active=active)
    acts = np.zeros((1, core.n_entities, core.act_dim), dtype=np.float32)
    return core.judge(prev, now, acts)

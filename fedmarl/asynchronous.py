"""Asynchronous aggregation: FedAsync's staleness-weighted mixing and FedBuff's buffered steps.

``fed.mode = "async"`` (Xie, Koyejo, Gupta 2019, "Asynchronous Federated Optimization"): an
update ``x_m`` that reaches the server while the global model is at version ``t``, computed from
version ``τ_0``, is mixed in at once: ``x ← (1 - α s(τ)) x + α s(τ) x_m`` with ``τ = t - τ_0``
and ``s`` the staleness function (:func:`staleness_factor`); every fold is a new version.

``fed.mode = "buffered"`` (Nguyen et al. 2022, "Federated Learning with Buffered Asynchronous
Aggregation"): each arrival's step ``Δ_m = x_m - x_{τ_0}`` (from the version it started from) is
added to a buffer with weight ``s(τ)``; every ``K`` arrivals the server applies
``x ← x + η Σ s(τ_i) Δ_i / K`` and makes a new version. Before any global model exists the
members started from models of their own, so there is no common origin for a step: the first
``K`` arrivals are averaged instead.

Pure functions of arrays (no transport, no clock): the coordinator decides the order of
arrivals in simulated time and calls these in that order, so ``run`` and ``debug`` agree.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

STALENESS = ("constant", "polynomial", "hinge")


def staleness_factor(staleness: int, kind: str = "polynomial", a: float = 0.5, b: int = 4) -> float:
    """FedAsync's s(τ): ``constant`` 1; ``polynomial`` (τ + 1)^-a; ``hinge`` 1 for τ <= b, else
    1 / (a (τ - b) + 1). Equal to 1 at τ = 0 and non-increasing in τ for every kind."""
    if staleness < 0:
        raise ValueError(f"staleness must be >= 0, got {staleness}")
    if kind == "constant":
        return 1.0
    if kind == "polynomial":
        return float((staleness + 1.0) ** (-a))
    if kind == "hinge":
        return 1.0 if staleness <= b else 1.0 / (a * (staleness - b) + 1.0)
    raise ValueError(f"unknown staleness function {kind!r}; expected one of {STALENESS}")


def _same_layout(x: Mapping[str, np.ndarray], y: Mapping[str, np.ndarray]) -> bool:
    return sorted(x) == sorted(y) and all(np.shape(x[k]) == np.shape(y[k]) for k in x)


def mix(current: Mapping[str, np.ndarray], update: Mapping[str, np.ndarray], weight: float) -> dict[str, np.ndarray]:
    """FedAsync's fold: ``(1 - weight) current + weight update`` per tensor (float64, then float32)."""
    if not _same_layout(current, update):
        raise ValueError("an update's tensors differ from the global model's")
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"a mixing weight is in [0, 1], got {weight}")
    return {
        k: ((1.0 - weight) * np.asarray(current[k], np.float64) + weight * np.asarray(update[k], np.float64)).astype(
            np.float32
        )
        for k in sorted(current)
    }


@dataclass
class StepBuffer:
    """FedBuff's buffer of one group: the weighted sum of the steps (or, before any global, of
    the models) since the last version, and how many arrivals it holds."""

    sums: dict[str, np.ndarray] = field(default_factory=dict)  # float64
    weights: float = 0.0  # Σ s(τ_i) (what a first model's average divides by)
    count: int = 0

    def add(self, values: Mapping[str, np.ndarray], weight: float) -> None:
        if self.sums and not _same_layout(self.sums, values):
            raise ValueError("an update's tensors differ from the buffered ones")
        for k in sorted(values):
            v = weight * np.asarray(values[k], np.float64)
            self.sums[k] = self.sums[k] + v if k in self.sums else v
        self.weights += weight
        self.count += 1

    def clear(self) -> None:
        self.sums, self.weights, self.count = {}, 0.0, 0


def buffer_arrival(
    buf: StepBuffer,
    current: Mapping[str, np.ndarray] | None,
    update: Mapping[str, np.ndarray],
    base: Mapping[str, np.ndarray] | None,
    weight: float,
    k: int,
    server_lr: float = 1.0,
) -> dict[str, np.ndarray] | None:
    """One arrival in ``buffered`` mode: the new global model when it fills the buffer to ``k``
    (the buffer then empties), else ``None``. ``base`` is the version the update started from
    (``None`` with no global yet: the models themselves are averaged, weighted by ``weight``)."""
    if current is None:
        buf.add(update, weight)
    else:
        if base is None or not _same_layout(base, update) or not _same_layout(current, update):
            raise ValueError("a buffered step needs the update's base version, of the global model's layout")
        buf.add({n: np.asarray(update[n], np.float64) - np.asarray(base[n], np.float64) for n in update}, weight)
    if buf.count < k:
        return None
    if current is None:
        out = {n: (s / buf.weights).astype(np.float32) for n, s in buf.sums.items()}
    else:
        out = {
            n: (np.asarray(current[n], np.float64) + server_lr * buf.sums[n] / buf.count).astype(np.float32)
            for n in sorted(current)
        }
    buf.clear()
    return out

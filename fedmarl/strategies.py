"""Aggregation strategies: pure functions over named float32 arrays with sample weights.

Each strategy takes ``list[Update]`` and returns an :class:`Aggregate` ``(params, accepted,
rejected, state)``. Every update is first checked against a reference layout (the current
global model if given, else the most common layout among the updates): a missing or extra
tensor, a shape or dtype mismatch, NaN/Inf, or a bad weight rejects that update with a reason;
it is never averaged in. Accepted updates are combined in order of ``(sender, index)``, so the
result is bit-identical whatever order they arrived in. ``params`` is ``None`` when nothing was
accepted (keep the previous global model).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "Update",
    "Aggregate",
    "validate",
    "fedavg",
    "fedavgm",
    "median",
    "trimmed_mean",
    "aggregate",
    "STRATEGIES",
    "Strategy",
    "strategy_knobs",
    "Screened",
    "screen_norms",
    "screen_directions",
    "update_distance",
]

_F32 = np.dtype(np.float32)


@dataclass(frozen=True)
class Update:
    """One member's contribution."""

    params: Mapping[str, np.ndarray]
    """Named float32 tensors."""
    weight: float
    """Sample count (or staleness-discounted count); must be finite and > 0."""
    sender: str = ""
    """Who sent it; fixes the order of summation."""


class Aggregate(NamedTuple):
    params: dict[str, np.ndarray] | None
    """The new global parameters (float32), or ``None`` if no update was accepted."""
    accepted: list[int]
    """Indices (into the input list) of the updates used, in the order they were combined."""
    rejected: list[tuple[int, str]]
    """``(index, reason)`` of every update left out."""
    state: dict[str, np.ndarray] | None = None
    """Server state carried to the next round (FedAvgM velocity), else ``None``."""


def _layout(p: Mapping[str, np.ndarray]) -> tuple:
    return tuple(sorted((k, tuple(np.shape(v))) for k, v in p.items()))


def _problem(u: Any, ref: dict[str, tuple]) -> str | None:
    """Why update ``u`` cannot be averaged against layout ``ref``, or ``None``."""
    if not isinstance(u, Update):
        return f"not an Update ({type(u).__name__})"
    w = u.weight
    if (
        isinstance(w, bool)
        or not isinstance(w, (int, float, np.integer, np.floating))
        or not math.isfinite(w)
        or w <= 0
    ):
        return f"weight must be a finite number > 0, got {w!r}"
    names = set(u.params)
    missing, extra = sorted(set(ref) - names), sorted(names - set(ref))
    if missing:
        return f"missing tensors: {', '.join(missing)}"
    if extra:
        return f"unexpected tensors: {', '.join(extra)}"
    for k in sorted(ref):
        a = u.params[k]
        if not isinstance(a, np.ndarray):
            return f"tensor {k!r} is {type(a).__name__}, not a numpy array"
        if a.dtype != _F32:
            return f"tensor {k!r} has dtype {a.dtype}, expected float32"
        if a.shape != ref[k]:
            return f"tensor {k!r} has shape {a.shape}, expected {ref[k]}"
        if not np.isfinite(a).all():
            return f"tensor {k!r} has NaN or Inf values"
    return None


def validate(
    updates: list[Update], reference: Mapping[str, np.ndarray] | None = None
) -> tuple[list[int], list[tuple[int, str]]]:
    """Accepted indices in summation order ``(sender, index)``, and ``(index, reason)`` of the rejected."""
    if reference is not None:
        ref = {k: tuple(np.shape(v)) for k, v in reference.items()}
    else:
        layouts = Counter(_layout(u.params) for u in updates if isinstance(u, Update))
        if not layouts:
            ref = {}
        else:
            # Most common layout; ties go to the layout of the first in summation order.
            order = sorted(
                (i for i, u in enumerate(updates) if isinstance(u, Update)), key=lambda i: (updates[i].sender, i)
            )
            best = max(layouts.values())
            first = next(_layout(updates[i].params) for i in order if layouts[_layout(updates[i].params)] == best)
            ref = dict(first)
    accepted, rejected = [], []
    for i, u in enumerate(updates):
        why = _problem(u, ref)
        if why is None and not ref:
            why = "no tensors"
        (rejected.append((i, why)) if why else accepted.append(i))
    accepted.sort(key=lambda i: (updates[i].sender, i))
    return accepted, rejected


def _stack(updates: list[Update], idx: list[int], name: str) -> np.ndarray:
    return np.stack([updates[i].params[name] for i in idx])


def fedavg(updates: list[Update], reference: Mapping[str, np.ndarray] | None = None) -> Aggregate:
    """Sample-weighted mean (McMahan et al.): Σ wᵢ xᵢ / Σ wᵢ, accumulated in float64."""
    acc, rej = validate(updates, reference)
    if not acc:
        return Aggregate(None, acc, rej)
    w = np.array([float(updates[i].weight) for i in acc])
    w = w / w.sum()
    out = {}
    for name in sorted(updates[acc[0]].params):
        total = np.zeros(updates[acc[0]].params[name].shape, dtype=np.float64)
        for wi, i in zip(w, acc):
            total += wi * updates[i].params[name]
        out[name] = total.astype(np.float32)
    return Aggregate(out, acc, rej)


def fedavgm(
    updates: list[Update],
    current: Mapping[str, np.ndarray],
    velocity: Mapping[str, np.ndarray] | None = None,
    server_lr: float = 1.0,
    momentum: float = 0.9,
) -> Aggregate:
    """FedAvg with server momentum (Hsu et al. 2019).

    Δ = current − fedavg(updates); v ← momentum·v + Δ; new = current − server_lr·v. With
    ``momentum = 0`` and ``server_lr = 1`` this is FedAvg. ``state`` is the new velocity.
    """
    avg = fedavg(updates, current)
    if avg.params is None:
        return Aggregate(None, avg.accepted, avg.rejected, dict(velocity) if velocity is not None else None)
    new, vel = {}, {}
    for name in sorted(current):
        cur = np.asarray(current[name], dtype=np.float64)
        delta = cur - avg.params[name].astype(np.float64)
        v = (
            delta
            if velocity is None or name not in velocity
            else momentum * np.asarray(velocity[name], np.float64) + delta
        )
        vel[name] = v.astype(np.float32)
        new[name] = (cur - server_lr * v).astype(np.float32)
    return Aggregate(new, avg.accepted, avg.rejected, vel)


def median(updates: list[Update], reference: Mapping[str, np.ndarray] | None = None) -> Aggregate:
    """Coordinate-wise median (unweighted; robust to a minority of bad updates)."""
    acc, rej = validate(updates, reference)
    if not acc:
        return Aggregate(None, acc, rej)
    out = {
        name: np.median(_stack(updates, acc, name), axis=0).astype(np.float32)
        for name in sorted(updates[acc[0]].params)
    }
    return Aggregate(out, acc, rej)


def trimmed_mean(
    updates: list[Update], trim_ratio: float = 0.1, reference: Mapping[str, np.ndarray] | None = None
) -> Aggregate:
    """Coordinate-wise trimmed mean: drop ``floor(trim_ratio·n)`` lowest and highest values, average the rest."""
    if not 0.0 <= trim_ratio < 0.5:
        raise ValueError(f"trim_ratio must be in [0, 0.5), got {trim_ratio}")
    acc, rej = validate(updates, reference)
    if not acc:
        return Aggregate(None, acc, rej)
    n = len(acc)
    k = int(math.floor(trim_ratio * n))
    out = {}
    for name in sorted(updates[acc[0]].params):
        s = np.sort(_stack(updates, acc, name).astype(np.float64), axis=0)
        out[name] = s[k : n - k].mean(axis=0).astype(np.float32)
    return Aggregate(out, acc, rej)


def update_distance(params: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray]) -> float:
    """The L2 distance between two models over every tensor of ``reference`` (float64)."""
    total = 0.0
    for k in sorted(reference):
        d = np.asarray(params[k], dtype=np.float64) - np.asarray(reference[k], dtype=np.float64)
        total += float(np.dot(d.ravel(), d.ravel()))
    return math.sqrt(total)


def _l2(params: Mapping[str, np.ndarray]) -> float:
    return math.sqrt(
        sum(float(np.dot(np.ravel(v).astype(np.float64), np.ravel(v).astype(np.float64))) for v in params.values())
    )


class Screened(NamedTuple):
    updates: list[Update]
    """The updates that go on to the strategy (clipped ones replaced), in input order."""
    kept: list[int]
    """Input index of each of ``updates``."""
    rejected: list[tuple[int, str]]
    """``(index, reason)`` of the updates left out for their distance."""
    clipped: list[tuple[int, float]]
    """``(index, distance)`` of the updates pulled back onto the bound."""
    bound: float
    """The bound used (absolute L2 distance)."""


def screen_norms(
    updates: list[Update],
    reference: Mapping[str, np.ndarray] | None,
    max_norm: float,
    norm: str = "relative",
    action: str = "clip",
) -> Screened:
    """Bound each update's L2 distance from ``reference`` (the current global model).

    ``norm`` (``fed.update_norm``): ``relative``: the bound is ``max_norm · ‖reference‖``;
    ``absolute``: ``max_norm`` itself; ``median_step``: ``max_norm`` times the median of the
    round's distances from the reference — the honest majority's step sets the scale, so a persistent minority
    cannot move the global by more than a few honest steps per round (a bound relative to the
    model's size lets one of three members double the model every round). An update
    beyond it is pulled back onto the sphere around the reference (``clip``: reference +
    (x − reference)·bound/distance, a norm-clipped FedAvg) or left out (``reject``). With no
    global model yet, the reference is the coordinate-wise median of the updates and a
    relative bound is ``max_norm`` times the median of their norms (the members' first models
    start apart, each as far from the median as its own size; a minority moves neither).
    Updates whose layout does not fit are passed on untouched for :func:`validate` to reject.
    ``max_norm <= 0`` turns the screen off.
    """
    if action not in ("clip", "reject"):
        raise ValueError(f"action must be 'clip' or 'reject', got {action!r}")
    if norm not in ("relative", "absolute", "median_step"):
        raise ValueError(f"norm must be 'relative', 'absolute' or 'median_step', got {norm!r}")
    if max_norm <= 0 or not updates:
        return Screened(list(updates), list(range(len(updates))), [], [], math.inf)
    acc, _ = validate(updates, reference)
    if not acc:
        return Screened(list(updates), list(range(len(updates))), [], [], math.inf)
    if reference is None:
        reference = {
            k: np.median(np.stack([updates[i].params[k] for i in acc]).astype(np.float64), axis=0)
            for k in updates[acc[0]].params
        }
        scale = float(np.median([_l2(updates[i].params) for i in acc]))
    else:
        scale = _l2(reference)
    dists = {i: update_distance(updates[i].params, reference) for i in acc}
    if norm == "median_step":
        bound = max_norm * float(np.median(list(dists.values())))
    else:
        bound = max_norm * scale if norm == "relative" else float(max_norm)
    out, kept, rejected, clipped = [], [], [], []
    for i, u in enumerate(updates):
        if i in dists:
            dist = dists[i]
            if dist > bound:
                if action == "reject":
                    rejected.append((i, f"distance {dist:.4g} from the global model beyond {bound:.4g}"))
                    continue
                f = bound / dist
                u = Update(
                    params={
                        k: (
                            np.asarray(reference[k], np.float64)
                            + (np.asarray(u.params[k], np.float64) - reference[k]) * f
                        ).astype(np.float32)
                        for k in sorted(u.params)
                    },
                    weight=u.weight,
                    sender=u.sender,
                )
                clipped.append((i, dist))
        out.append(u)
        kept.append(i)
    return Screened(out, kept, rejected, clipped, bound)


def screen_directions(updates: list[Update], reference: Mapping[str, np.ndarray] | None, min_cosine: float) -> Screened:
    """Leave out each update whose step from ``reference`` points away from the round's
    coordinate-wise median step: cosine similarity below ``min_cosine`` (``fed.min_step_cosine``).

    A sign-flipped update has an honest step's norm, so no norm bound sees it; its direction
    does. Measured on avoid_v0 (3 members, 1,000 FedAvg rounds): honest steps lie at cosine
    0.47-0.98 (5th-95th percentile) to the median step and never below 0, a sign-flipped one
    below 0 in 94 % of the rounds. Needs a global model and at least 3 updates (a median of
    two is their mean); ``min_cosine <= -1`` turns the screen off. Updates whose layout does
    not fit are passed on for :func:`validate` to reject.
    """
    keep_all = Screened(list(updates), list(range(len(updates))), [], [], -1.0)
    if min_cosine <= -1.0 or reference is None or len(updates) < 3:
        return keep_all
    acc, _ = validate(updates, reference)
    if len(acc) < 3:
        return keep_all
    names = sorted(reference)
    steps = {
        i: np.concatenate(
            [
                (np.asarray(updates[i].params[k], np.float64) - np.asarray(reference[k], np.float64)).ravel()
                for k in names
            ]
        )
        for i in acc
    }
    med = np.median(np.stack([steps[i] for i in acc]), axis=0)
    med_norm = float(np.linalg.norm(med))
    if med_norm == 0.0:
        return keep_all
    out, kept, rejected = [], [], []
    for i, u in enumerate(updates):
        if i in steps:
            n = float(np.linalg.norm(steps[i]))
            cos = float(steps[i] @ med) / (n * med_norm) if n > 0 else 1.0
            if cos < min_cosine:
                rejected.append((i, f"step at cosine {cos:.3f} to the round's median step, below {min_cosine:g}"))
                continue
        out.append(u)
        kept.append(i)
    return Screened(out, kept, rejected, [], -1.0)


def _fedavgm_round(updates, current, state, server_lr: float, momentum: float) -> Aggregate:
    if current is None:  # no global model yet: nothing to move from, plain FedAvg
        return fedavg(updates)
    return fedavgm(updates, current, state, server_lr=server_lr, momentum=momentum)


@dataclass(frozen=True)
class Strategy:
    """One aggregation rule: ``round(updates, current, state, **knobs)`` and the ``[fed]`` keys
    it reads as its knobs (``fedmarl.config.FedConfig``)."""

    round: Callable[..., Aggregate]
    knobs: tuple[str, ...] = ()


STRATEGIES: dict[str, Strategy] = {
    "fedavg": Strategy(lambda ups, cur, state: fedavg(ups, cur)),
    "fedavgm": Strategy(_fedavgm_round, ("server_lr", "momentum")),
    "median": Strategy(lambda ups, cur, state: median(ups, cur)),
    "trimmed_mean": Strategy(lambda ups, cur, state, trim_ratio: trimmed_mean(ups, trim_ratio, cur), ("trim_ratio",)),
}
"""Every ``fed.strategy``: the one table the coordinator and the config read."""


def strategy_knobs(strategy: str, fed: Any) -> dict[str, Any]:
    """The knobs ``strategy`` reads, from a ``[fed]`` config (or anything with those attributes)."""
    return {k: getattr(fed, k) for k in _strategy(strategy).knobs}


def _strategy(name: str) -> Strategy:
    try:
        return STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; expected one of {', '.join(STRATEGIES)}") from None


_DEFAULT_KNOBS = {"server_lr": 1.0, "momentum": 0.9, "trim_ratio": 0.1}


def aggregate(
    strategy: str,
    updates: list[Update],
    current: Mapping[str, np.ndarray] | None = None,
    state: Mapping[str, np.ndarray] | None = None,
    **knobs: float,
) -> Aggregate:
    """One round with the strategy named in ``fed.strategy`` (``knobs`` as in ``[fed]``; those it
    does not read are refused, the missing ones take the config's defaults).

    ``current`` is the previous global model (the reference layout; FedAvgM needs it — with
    none yet, FedAvgM falls back to FedAvg); ``state`` the previous round's ``Aggregate.state``.
    """
    s = _strategy(strategy)
    extra = sorted(set(knobs) - set(s.knobs))
    if extra:
        raise TypeError(f"strategy {strategy!r} takes the knobs {list(s.knobs)}, not {extra}")
    return s.round(updates, current, state, **{k: knobs.get(k, _DEFAULT_KNOBS[k]) for k in s.knobs})

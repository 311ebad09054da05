"""Small statistics for experiment tables: Student's t intervals, moving averages, episode metrics.

No scipy: the t quantile is computed from the regularized incomplete beta function
(continued fraction, Lentz's method) and inverted by bisection, exact to ~1e-12.

Episode metrics are scenario-generic: every outcome column of ``episodes.csv`` whose values
are all 0 or 1 is a rate (``success`` → ``success_rate``); any other column (``capture_time``,
NaN where it does not apply) is averaged over the episodes where it is finite.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# --------------------------------------------------------------------------- Student's t


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b)."""
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc: x must be in [0, 1], got {x}")
    if x in (0.0, 1.0):
        return x
    ln_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    front = math.exp(ln_front)
    if x < (a + 1.0) / (a + b + 2.0):  # where the continued fraction converges fast
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom."""
    if df <= 0:
        raise ValueError(f"t_cdf: df must be positive, got {df}")
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


@lru_cache(maxsize=1024)
def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom (``t_quantile(0.975, 4)`` = 2.776…)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"t_quantile: df must be positive, got {df}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    if p == 0.5:
        return 0.0
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, hi * 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------- intervals


@dataclass(frozen=True)
class Interval:
    """Mean of ``n`` values with the half-width of its confidence interval (NaN when n < 2)."""

    mean: float
    half_width: float
    n: int
    std: float

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def mean_ci(values: Iterable[float], confidence: float = 0.95) -> Interval:
    """Mean and Student-t confidence interval over the finite ``values`` (e.g. one per seed).

    ``half_width = t_{(1+confidence)/2, n-1} * s / sqrt(n)`` with ``s`` the sample standard
    deviation (ddof = 1). Non-finite values (a failed seed, a metric that does not apply) are
    left out; with fewer than two values the half-width is NaN.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    x = np.asarray([float(v) for v in values], dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Interval(math.nan, math.nan, 0, math.nan)
    mean = float(x.mean())
    if n == 1:
        return Interval(mean, math.nan, 1, math.nan)
    s = float(x.std(ddof=1))
    hw = t_quantile(0.5 + confidence / 2.0, n - 1) * s / math.sqrt(n)
    return Interval(mean, hw, n, s)


# --------------------------------------------------------------------------- curves


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start), same length as ``x``."""
    if window < 1:
        raise ValueError(f"moving_average: window must be >= 1, got {window}")
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return a.copy()
    c = np.concatenate([[0.0], np.cumsum(a)])
    idx = np.arange(1, a.size + 1)
    start = np.maximum(idx - window, 0)
    return (c[idx] - c[start]) / (idx - start)


def convergence_episode(x: Sequence[float], window: int, last: int, tol: float = 0.1) -> int | None:
    """Episodes until the moving average settles: the first episode (1-based) from which the
    moving average stays within ``tol`` × (its range) of the final level (the mean of the last
    ``last`` values). ``None`` for an empty series."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return None
    ma = moving_average(a, window)
    level = float(a[-min(last, a.size) :].mean())
    span = float(ma.max() - ma.min())
    band = tol * span if span > 0 else 0.0
    outside = np.nonzero(np.abs(ma - level) > band + 1e-12)[0]
    return 1 if outside.size == 0 else int(min(outside[-1] + 2, a.size))


# --------------------------------------------------------------------------- episode metrics


def _floats(rows: Sequence[Mapping], key: str) -> np.ndarray:
    out = np.empty(len(rows), dtype=np.float64)
    for i, r in enumerate(rows):
        v = r.get(key)
        try:
            out[i] = float(v) if v not in (None, "") else math.nan
        except (TypeError, ValueError):
            out[i] = math.nan
    return out


def outcome_kinds(rows: Sequence[Mapping], keys: Sequence[str]) -> dict[str, str]:
    """``{key: "rate" | "mean"}``: a column of only 0s and 1s is a rate, anything else a mean."""
    kinds = {}
    for k in keys:
        v = _floats(rows, k)
        kinds[k] = "rate" if v.size == 0 or np.all((v == 0.0) | (v == 1.0)) else "mean"
    return kinds


def metric_name(key: str, kind: str) -> str:
    """The table column of an outcome key: ``success`` → ``success_rate``, ``capture_time`` as is."""
    return f"{key}_rate" if kind == "rate" else key


def episode_metrics(rows: Sequence[Mapping], keys: Sequence[str], kinds: Mapping[str, str] | None = None) -> dict:
    """Per-episode rows (``episodes.csv`` dicts, done episodes only) → one dict of metrics.

    ``episodes``, ``mean_return``, ``std_return`` (population std over episodes),
    ``mean_length`` and one entry per outcome key (a rate, or a mean over finite values).
    """
    kinds = dict(kinds) if kinds is not None else outcome_kinds(rows, keys)
    ret = _floats(rows, "mean_return")
    length = _floats(rows, "length")
    out: dict[str, float] = {
        "episodes": len(rows),
        "mean_return": float(ret.mean()) if ret.size else math.nan,
        "std_return": float(ret.std()) if ret.size else math.nan,
        "mean_length": float(np.nanmean(length)) if np.isfinite(length).any() else math.nan,
    }
    for k in keys:
        v = _floats(rows, k)
        fin = v[np.isfinite(v)]
        out[metric_name(k, kinds.get(k, "mean"))] = float(fin.mean()) if fin.size else math.nan
    return out


def json_safe(obj):
    """``obj`` with NaN and infinities replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


# --------------------------------------------------------------------------- run rows


def done_in_order(rows: Sequence[Mapping]) -> list[Mapping]:
    """The ``done`` rows of ``episodes.csv`` in the order they finished (end tick, then world).

    The file is in arrival order, which a resumed or parallel run may interleave; the end tick
    is simulated time, so this order is the same for ``run`` and ``debug``.
    """
    done = [r for r in rows if r.get("status", "done") == "done"]

    def key(r):
        try:
            return (float(r.get("end_tick") or 0), int(float(r.get("world") or 0)), int(float(r.get("episode") or 0)))
        except (TypeError, ValueError):
            return (0.0, 0, 0)

    return sorted(done, key=key)


def parse_last(text: str | float | int | None, default: float = 0.2) -> float | int:
    """``--last``: a fraction of the episodes (``0.2``, ``20%``) or a count (``50``)."""
    if text is None or text == "":
        return default
    s = str(text).strip()
    try:
        v = float(s[:-1]) / 100.0 if s.endswith("%") else float(s)
    except ValueError:
        raise ValueError(f"--last: expected a fraction (0.2, 20%) or an episode count (50), got {text!r}") from None
    if not v > 0 or not math.isfinite(v):
        raise ValueError(f"--last: must be > 0, got {text!r}")
    if s.endswith("%") or v < 1.0 or (v == 1.0 and "." in s):
        return min(v, 1.0)  # a fraction (1.0 = every episode)
    if v != int(v):
        raise ValueError(f"--last: an episode count must be whole, got {text!r}")
    return int(v)


def tail(rows: Sequence, last: float | int) -> list:
    """The last ``last`` rows: a count (int) or a fraction of them (float in (0, 1]; at least one)."""
    n = len(rows)
    if n == 0:
        return []
    k = max(1, math.ceil(last * n - 1e-9)) if isinstance(last, float) else max(1, int(last))
    return list(rows[-min(k, n) :])


# --------------------------------------------------------------------------- federation rounds

ROUND_METRICS = (
    "fed_rounds",
    "fed_accepted_per_round",
    "fed_dropped_per_round",
    "fed_late_per_round",
    "fed_quorum_rate",
    "fed_stale_per_round",
    "fed_recovered_per_round",
    "fed_staleness_mean",
)


def staleness_values(rows: Sequence[Mapping]) -> list[int]:
    """Every aggregated update's staleness (versions of the global model made after the one it
    started from), from the ``staleness`` column of ``rounds.csv`` (``member:τ`` entries)."""
    out = []
    for r in rows:
        for item in str(r.get("staleness") or "").split():
            out.append(int(item.rsplit(":", 1)[1]))
    return out


def round_metrics(rows: Sequence[Mapping]) -> dict:
    """``rounds.csv`` rows (every group, the whole run) → the federation's side of a run.

    ``fed_rounds`` rounds done; per round, the mean number of member updates ``accepted`` into
    the average, ``dropped`` by the fed link, ``late`` (past the deadline), ``stale`` (rejected
    for their staleness) and ``recovered`` by a retransmission; ``fed_quorum_rate`` the fraction
    of rounds that produced a global model; ``fed_staleness_mean`` the mean staleness of the
    updates that were aggregated. NaN means where no round was done (or a run before the
    columns existed).
    """

    def mean(key):
        v = _floats(rows, key)
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else math.nan

    tau = staleness_values(rows)
    return {
        "fed_rounds": len(rows),
        "fed_accepted_per_round": mean("accepted"),
        "fed_dropped_per_round": mean("dropped"),
        "fed_late_per_round": mean("late"),
        "fed_quorum_rate": mean("quorum_met"),
        "fed_stale_per_round": mean("stale"),
        "fed_recovered_per_round": mean("recovered"),
        "fed_staleness_mean": float(np.mean(tau)) if tau else math.nan,
    }

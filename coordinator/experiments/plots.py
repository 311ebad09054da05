"""PNG figures for sweeps and reports, with matplotlib's Agg canvas (imported lazily, no pyplot).

Every figure has a fixed size in pixels (``size_px``), never cropped (no ``bbox_inches``), so
a file's size is what was asked for. Learning curves are drawn as TensorBoard does: the raw
per-episode values as a faint band behind their moving average.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from fedmarl.coordinator.experiments.stats import moving_average

CURVE_SIZE = (960, 480)
METRIC_SIZE = (720, 480)
DPI = 100
_COLORS = [
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
]


def color(i: int) -> str:
    return _COLORS[i % len(_COLORS)]


def _figure(size_px: tuple[int, int]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: matplotlib, only when something is drawn
    from matplotlib.figure import Figure  # lazy: matplotlib, only when something is drawn

    fig = Figure(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png", dpi=DPI)
    tmp.replace(path)  # a reader never sees half a PNG
    return path


def png_size(path) -> tuple[int, int]:
    """(width, height) from a PNG file's IHDR header; ValueError if it is not a PNG."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG file")
    return struct.unpack(">II", head[16:24])


def learning_curves(
    path,
    panels: Sequence[tuple[str, Sequence[tuple[str, Sequence[float]]]]],
    window: int,
    title: str = "",
    xlabel: str = "episode",
    size_px: tuple[int, int] = CURVE_SIZE,
) -> Path:
    """One subplot per panel ``(ylabel, [(label, values), ...])``: each series' moving average
    (``window`` episodes) over its raw values drawn faintly."""
    fig = _figure(size_px)
    axes = fig.subplots(1, max(1, len(panels)), squeeze=False)[0]
    for ax, (ylabel, series) in zip(axes, panels):
        for i, (label, values) in enumerate(series):
            y = np.asarray(values, dtype=np.float64)
            if y.size == 0:
                continue
            x = np.arange(1, y.size + 1)
            band = _quartile_band(y, window)
            if band is not None:  # the spread of the raw values around the average
                ax.fill_between(x, band[0], band[1], color=color(i), alpha=0.18, linewidth=0)
            ax.plot(x, moving_average(y, window), color=color(i), linewidth=1.6, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if any(len(v) for _, v in series) and len(series) <= 12:
            ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(f"{title}  (moving average over {window} episodes; band: quartiles of the raw values)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _quartile_band(y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray] | None:
    """25th and 75th percentiles of the trailing ``window`` raw values at each point; ``None``
    for 0/1 series (a rate's quartiles are 0 and 1: the average says it all) or too few values."""
    finite = y[np.isfinite(y)]
    if y.size < 2 or finite.size == 0 or np.isin(finite, (0.0, 1.0)).all():
        return None
    w = max(1, min(int(window), y.size))
    padded = np.concatenate([np.full(w - 1, np.nan), y])
    windows = np.lib.stride_tricks.sliding_window_view(padded, w)
    with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore", RuntimeWarning)  # all-NaN leading windows
        lo, hi = np.nanpercentile(windows, [25, 75], axis=1)
    return lo, hi


def _numeric(values: Sequence) -> bool:
    try:
        [float(v) for v in values]
    except (TypeError, ValueError):
        return False
    return True


def metric_vs_param(
    path,
    param: str,
    metric: str,
    x_values: Sequence,
    lines: Mapping[str, Sequence[tuple]],
    size_px: tuple[int, int] = METRIC_SIZE,
    note: str = "",
) -> Path:
    """``metric`` against ``param``: one line per label, each point ``(mean, half_width)`` at
    the matching entry of ``x_values``, with its 95 % CI as error bars. A non-numeric parameter
    (a preset name) is drawn on evenly spaced ticks."""
    fig = _figure(size_px)
    ax = fig.add_subplot(1, 1, 1)
    numeric = _numeric(x_values)
    xs = np.asarray([float(v) for v in x_values]) if numeric else np.arange(len(x_values), dtype=np.float64)
    drawn = 0
    for i, (label, points) in enumerate(lines.items()):
        mean = np.asarray([p[0] for p in points], dtype=np.float64)
        hw = np.asarray([p[1] for p in points], dtype=np.float64)
        ok = np.isfinite(mean)
        if not ok.any():
            continue
        err = np.where(np.isfinite(hw), hw, 0.0)
        # Dodge the lines sideways a little so equal values do not hide each other.
        span = float(xs.max() - xs.min()) if xs.size > 1 else 1.0
        dx = (i - (len(lines) - 1) / 2.0) * 0.012 * span if len(lines) > 1 else 0.0
        ax.errorbar(
            xs[ok] + dx,
            mean[ok],
            yerr=err[ok],
            color=color(i),
            marker="o",
            capsize=3,
            linewidth=1.4,
            label=label or metric,
        )
        drawn += 1
    if not drawn:  # e.g. capture_time when nothing was ever captured
        ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center", va="center", color="0.4")
    if not numeric:
        ax.set_xticks(xs)
        ax.set_xticklabels([str(v) for v in x_values])
    ax.set_xlabel(param)
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)
    if drawn and len(lines) <= 12:
        ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{metric} vs {param}" + (f"  ({note})" if note else ""), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)

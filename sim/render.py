"""Drawing snapshots with matplotlib's Agg backend (imported here only, never by `import sim`).

A snapshot is the dict `env.snapshot()` returns (`pos`, `heading`, `team`, `active`, and
the scenario's `arena`, `circles`, `circle_kind`). A list of them, one per tick, is an
episode: `render_frame` draws its last state with every entity's trail so far, and
`save_episode_png` writes that picture of the whole episode to a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TEAM_COLORS = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
_CIRCLE_STYLE = {
    "zone": dict(color="tab:green", fill=False, linestyle="--", linewidth=1.2),
    "asset": dict(color="black", fill=True, alpha=0.8),
    "capture": dict(color="tab:orange", fill=False, linestyle=":", linewidth=1.0),
}


def _figure(size_px: tuple[int, int], dpi: int = 100):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _draw(ax, snaps: list[dict]) -> None:
    from matplotlib.patches import Circle, Rectangle

    last = snaps[-1]
    if "arena" in last:
        x0, y0, x1, y1 = (float(v) for v in last["arena"])
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="0.3", linewidth=1.5))
        pad = 0.03 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
    for (cx, cy, r), kind in zip(last.get("circles", np.zeros((0, 3))), last.get("circle_kind", [])):
        ax.add_patch(Circle((cx, cy), r, **_CIRCLE_STYLE.get(str(kind), dict(fill=False, color="0.5"))))
    teams = list(dict.fromkeys(last["team"].tolist()))
    colors = {t: _TEAM_COLORS[i % len(_TEAM_COLORS)] for i, t in enumerate(teams)}
    trail = np.stack([s["pos"] for s in snaps])  # [T, E, 2]
    active = last.get("active", np.ones(len(last["team"]), dtype=bool))
    for e, team in enumerate(last["team"].tolist()):
        col = colors[team] if active[e] else "0.6"
        ax.plot(trail[:, e, 0], trail[:, e, 1], color=col, linewidth=1.0, alpha=0.7)
        x, y = last["pos"][e]
        ax.plot([x], [y], marker="o", color=col, markersize=5)
        h = float(last["heading"][e])
        ax.arrow(x, y, 2.5 * np.cos(h), 2.5 * np.sin(h), color=col, width=0.3, length_includes_head=True)
    for team, col in colors.items():
        ax.plot([], [], color=col, label=team)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_aspect("equal")
    ax.set_title(f"t = {int(last.get('t', len(snaps) - 1))}", fontsize=9)


def render_frame(snapshots, size_px: tuple[int, int] = (480, 480)) -> np.ndarray:
    """An RGB image `[H, W, 3]` uint8 of the last snapshot with the trails of all before it."""
    snaps = [snapshots] if isinstance(snapshots, dict) else list(snapshots)
    if not snaps:
        raise ValueError("render_frame needs at least one snapshot")
    fig = _figure(size_px)
    ax = fig.add_subplot(1, 1, 1)
    _draw(ax, snaps)
    fig.tight_layout()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def save_episode_png(frames_or_snapshots, path, size_px: tuple[int, int] = (720, 720)) -> Path:
    """Save a whole episode to a PNG at `path`; returns the path.

    Args:
        frames_or_snapshots: a list of snapshots (dicts from `env.snapshot()`, one per tick):
            every entity's trajectory is drawn over the arena; or a list of RGB frames from
            `env.render()` (or one frame): the last one is written (it already holds the trails).
        path: where to write the PNG (parent directories are created).
    """
    items = frames_or_snapshots
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(items, np.ndarray) and items.ndim == 3:
        items = [items]
    items = list(items)
    if not items:
        raise ValueError("save_episode_png needs at least one frame or snapshot")
    if isinstance(items[0], dict):
        fig = _figure(size_px)
        ax = fig.add_subplot(1, 1, 1)
        _draw(ax, items)
        fig.tight_layout()
        fig.savefig(path, format="png")
        return path
    frame = np.asarray(items[-1])
    if frame.ndim != 3 or frame.shape[2] not in (3, 4):
        raise ValueError(f"expected RGB frames [H, W, 3], got shape {frame.shape}")
    from matplotlib.image import imsave

    imsave(path, frame.astype(np.uint8), format="png")
    return path

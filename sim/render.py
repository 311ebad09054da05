"""Drawing snapshots with matplotlib's Agg backend (imported here only, never by `import sim`).

A snapshot is the dict `env.snapshot()` returns (`pos`, `heading`, `team`, `active`, `alive`,
and the scenario's `render_info`: `arena`, `circles`, `circle_kind`, optionally
`circle_owner` and `entity_kind`). A list of them, one per tick, is an episode:
`render_frame` draws its last state with every entity's trail so far, and `save_episode_png`
writes that picture of the whole episode to a PNG.

Only rows that are active and alive are drawn; a trail covers the ticks an entity was both
and ends at the point where it stopped being so (where a fighter was shot down, where a
missile hit or expired). `entity_kind` "missile" rows are small markers with a short trail
(their whole flights in the episode picture); other rows are a dot with a heading arrow.

Team links (`links`: a list of `(src, dst, state)` with entity names and a state of
`LINK_STATES`) are lines between the two craft coloured by `LINK_COLORS`: the half of the
segment nearest `dst` shows what `dst` received from `src` that tick, so a pair whose two
directions differ shows both. A link with an end not drawn (inactive, shot down) is left out.

Every artist carries a `gid` naming what it shows (`body:<name>`, `trail:<name>`,
`circle:<kind>`, `arena`, `link:<src>><dst>:<state>`), so a test can check what `draw` put on
an axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TEAM_COLORS = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
_ENTITY_COLORS = [
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
]
_CIRCLE_STYLE = {
    "zone": dict(color="tab:green", fill=False, linestyle="--", linewidth=1.2),
    "asset": dict(color="black", fill=True, alpha=0.8),
    "capture": dict(color="tab:orange", fill=False, linestyle=":", linewidth=1.0),
    "obstacle": dict(facecolor="0.6", edgecolor="0.35", fill=True, linewidth=1.0),
    "goal": dict(color="tab:green", fill=False, linestyle="--", linewidth=1.2),
}
MISSILE_TAIL = 8
"""Ticks of trail behind a missile in flight in `render_frame` (the episode PNG draws whole flights)."""

LINK_STATES = ("delivered", "delayed", "lost", "partitioned")
"""What a receiver got of a teammate's state message of a tick: on time; late (the view still
holds an older message); lost (a loss, a full queue, corruption); cut by a partition or blackout."""
# Exact colours none of the team or entity colours above use, so a frame's pixels say the state.
LINK_COLORS = {"delivered": "#00b050", "delayed": "#ffb000", "lost": "#ff0000", "partitioned": "#303030"}
_LINK_STYLE = {"delivered": "-", "delayed": "--", "lost": ":", "partitioned": "-."}


def _figure(size_px: tuple[int, int], dpi: int = 100):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: matplotlib, only when something is drawn
    from matplotlib.figure import Figure  # lazy: matplotlib, only when something is drawn

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """`[(a, b)]` half-open tick ranges where `mask [T]` is True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _colors(last: dict, shown: np.ndarray) -> tuple[list[str], dict[str, str]]:
    """Colour of every entity row and the legend `{label: colour}`.

    Rows are coloured by team; a scenario with one team (avoid_v0's UAVs) colours its
    non-missile rows one by one instead, so that each can be matched with its goal.
    """
    teams = last["team"].tolist()
    names = last["name"].tolist() if "name" in last else [str(e) for e in range(len(teams))]
    kind = last.get("entity_kind")
    craft = [e for e in range(len(teams)) if kind is None or str(kind[e]) != "missile"]
    order = list(dict.fromkeys(teams))
    if len(order) == 1 and len(craft) > 1:
        col = {e: _ENTITY_COLORS[i % len(_ENTITY_COLORS)] for i, e in enumerate(craft)}
        per_row = [col.get(e, _TEAM_COLORS[0]) for e in range(len(teams))]
        legend = {names[e]: col[e] for e in craft if shown[e]} if len(craft) <= len(_ENTITY_COLORS) else {}
        return per_row, legend or {order[0]: _TEAM_COLORS[0]}
    team_col = {t: _TEAM_COLORS[i % len(_TEAM_COLORS)] for i, t in enumerate(order)}
    return [team_col[t] for t in teams], team_col


def draw(
    ax,
    snapshots,
    missile_tail: int | None = MISSILE_TAIL,
    links=None,
    caption: str | None = None,
    trail: int | None = None,
    bounds=None,
) -> None:
    """Draw an episode (a list of snapshots, or one) on matplotlib axes `ax`.

    `missile_tail`: ticks of trail behind each missile now in flight; None draws every
    flight of the episode instead (and nothing else marks a missile that is gone).
    `links`: the team links of the last snapshot's tick, `[(src, dst, state)]` (module doc);
    their legend lists every state. `caption`: the title (default `t = <tick>`).
    `trail`: ticks of trail behind every craft (None: since the episode began).
    `bounds`: `(x0, y0, x1, y1)`, the part of the plane shown (default: the arena).
    """
    from matplotlib.patches import Circle, Rectangle  # lazy: matplotlib, only when something is drawn

    snaps = [snapshots] if isinstance(snapshots, dict) else list(snapshots)
    last = snaps[-1]
    E = len(last["team"])
    scale = 1.0  # arrows were sized for encircle's 100 m arena; other arenas scale them
    if "arena" in last:
        x0, y0, x1, y1 = (float(v) for v in last["arena"])
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="0.3", linewidth=1.5, gid="arena"))
        pad = 0.03 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        scale = max(x1 - x0, y1 - y0) / 100.0

    ones = np.ones(E, dtype=bool)
    shown = np.stack([np.asarray(s.get("active", ones), bool) & np.asarray(s.get("alive", ones), bool) for s in snaps])
    row_col, legend = _colors(last, shown.any(axis=0))

    circles = np.asarray(last.get("circles", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    kinds = list(last.get("circle_kind", []))
    owners = np.asarray(last.get("circle_owner", np.full(len(circles), -1)))
    for i, ((cx, cy, r), ck) in enumerate(zip(circles, kinds)):
        style = dict(_CIRCLE_STYLE.get(str(ck), dict(fill=False, color="0.5")))
        if str(ck) == "goal" and 0 <= int(owners[i]) < E:
            style["color"] = row_col[int(owners[i])]  # the goal of that UAV
        ax.add_patch(Circle((cx, cy), r, gid=f"circle:{ck}", **style))

    names = last["name"].tolist() if "name" in last else [str(e) for e in range(E)]
    kind = last.get("entity_kind")
    track = np.stack([np.asarray(s["pos"], dtype=np.float64) for s in snaps])  # [T, E, 2]
    T = len(snaps)
    for e in range(E):
        col, missile = row_col[e], kind is not None and str(kind[e]) == "missile"
        runs = _runs(shown[:, e])
        if missile and missile_tail is not None:  # only the flight under way, its last ticks
            runs = [(max(a, b - missile_tail), b) for a, b in runs if b == T]
        elif trail is not None:
            runs = [(max(a, T - 1 - trail), b) for a, b in runs if b > T - 1 - trail]
        for a, b in runs:
            seg = track[a : min(b + 1, T), e]  # + the point where it stopped being drawn
            if missile:
                ax.plot(
                    seg[:, 0],
                    seg[:, 1],
                    color=col,
                    linewidth=0.7,
                    linestyle=(0, (2, 1)),
                    alpha=0.9,
                    gid=f"trail:{names[e]}",
                )  # dashed: not mistaken for a fighter's track
            else:
                ax.plot(seg[:, 0], seg[:, 1], color=col, linewidth=1.0, alpha=0.7, gid=f"trail:{names[e]}")
        if not shown[-1, e]:
            continue
        x, y = last["pos"][e]
        if missile:
            ax.plot([x], [y], marker="o", color=col, markersize=2.5, gid=f"body:{names[e]}")
            continue
        ax.plot([x], [y], marker="o", color=col, markersize=5, gid=f"body:{names[e]}")
        h = float(last["heading"][e])
        ax.arrow(
            x,
            y,
            2.5 * scale * np.cos(h),
            2.5 * scale * np.sin(h),
            color=col,
            width=0.3 * scale,
            length_includes_head=True,
            gid=f"body:{names[e]}",
        )
    if bounds is not None:
        x0, y0, x1, y1 = (float(v) for v in bounds)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    if links is not None:
        _draw_links(ax, last, names, shown[-1], links)
    for label, col in legend.items():
        ax.plot([], [], color=col, label=label, gid=f"legend:{label}")
    first = ax.legend(loc="upper right", fontsize=7)
    if links is not None:
        from matplotlib.lines import Line2D  # lazy: matplotlib, only when something is drawn

        handles = [Line2D([], [], color=LINK_COLORS[k], linestyle=_LINK_STYLE[k], linewidth=1.6) for k in LINK_STATES]
        ax.add_artist(first)
        ax.legend(handles, LINK_STATES, loc="lower left", fontsize=6, ncol=2, handlelength=1.6, columnspacing=0.8)
    ax.set_aspect("equal")
    ax.set_title(caption if caption is not None else f"t = {int(last.get('t', len(snaps) - 1))}", fontsize=8)


def _draw_links(ax, last: dict, names: list[str], shown: np.ndarray, links) -> None:
    """The half of each link's segment nearest its receiver, in the colour of its state."""
    row = {n: e for e, n in enumerate(names)}
    pos = np.asarray(last["pos"], dtype=np.float64)
    for src, dst, state in links:
        if state not in LINK_COLORS:
            raise ValueError(f"link {src}->{dst}: state {state!r} is not one of {LINK_STATES}")
        a, b = row.get(src), row.get(dst)
        if a is None or b is None:
            raise ValueError(f"link {src}->{dst}: no entity of that name (entities: {names})")
        if not (shown[a] and shown[b]):
            continue
        mid = (pos[a] + pos[b]) / 2.0
        ax.plot(
            [mid[0], pos[b, 0]],
            [mid[1], pos[b, 1]],
            color=LINK_COLORS[state],
            linestyle=_LINK_STYLE[state],
            linewidth=1.6,
            zorder=1.5,  # over the arena and trails, under the bodies
            gid=f"link:{src}>{dst}:{state}",
        )


def render_frame(
    snapshots,
    size_px: tuple[int, int] = (480, 480),
    links=None,
    caption: str | None = None,
    compact: bool = False,
    trail: int | None = None,
    bounds=None,
) -> np.ndarray:
    """An RGB image `[H, W, 3]` uint8 of the last snapshot with the trails of all before it.

    `links`, `caption`, `trail` and `bounds` as in `draw`. `compact=True` makes a video frame: everything in solid
    colours (under a GIF's 256 colours, so a GIF keeps them exactly and every link shows its
    exact colour), no axis ticks, fixed margins.
    """
    snaps = [snapshots] if isinstance(snapshots, dict) else list(snapshots)
    if not snaps:
        raise ValueError("render_frame needs at least one snapshot")
    from matplotlib import rc_context  # lazy: matplotlib, only when something is drawn

    # Smoothed text alone would bring hundreds of grey shades, more than a GIF's palette holds.
    flat = {"lines.antialiased": False, "patch.antialiased": False, "text.antialiased": False}
    flat = {**flat, "legend.framealpha": 1.0} if compact else {}
    with rc_context(flat):
        fig = _figure(size_px)
        ax = fig.add_subplot(1, 1, 1)
        draw(ax, snaps, links=links, caption=caption, trail=trail, bounds=bounds)
        if compact:
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_frame_on(False)  # the arena's rectangle is the frame
            title = ax.get_title()
            ax.set_title("")  # the caption goes above the axes, in a strip of its own
            fig.text(0.5, 1.0 - 2.0 / size_px[1], title, ha="center", va="top", fontsize=8, linespacing=1.1)
            lines = 1 + title.count("\n")  # the caption's lines, 11 px each
            fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=1.0 - (4.0 + 11.0 * lines) / size_px[1])
        else:
            fig.tight_layout()
        fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def extent(snapshots, margin: float = 0.08) -> tuple[float, float, float, float]:
    """A square `(x0, y0, x1, y1)` around everything an episode shows (every craft drawn at any
    tick, every circle), `margin` of its side around it, no larger than the arena: a camera
    that stays put through the episode and is close where the action is."""
    snaps = [snapshots] if isinstance(snapshots, dict) else list(snapshots)
    pts = []
    for sn in snaps:
        on = np.ones(len(sn["team"]), dtype=bool)
        on &= np.asarray(sn.get("active", on), bool) & np.asarray(sn.get("alive", on), bool)
        pts.append(np.asarray(sn["pos"], np.float64)[on])
    c = np.asarray(snaps[-1].get("circles", np.zeros((0, 3))), np.float64).reshape(-1, 3)
    pts += [c[:, :2] - c[:, 2:], c[:, :2] + c[:, 2:]]
    pts = np.concatenate([p.reshape(-1, 2) for p in pts])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = float(max(hi - lo)) * (1 + 2 * margin) or 1.0
    if "arena" in snaps[-1]:
        x0, y0, x1, y1 = (float(v) for v in snaps[-1]["arena"])
        side = min(side, 1.03 * max(x1 - x0, y1 - y0))  # (the arena's own padding in `draw`)
    mid = (lo + hi) / 2
    return (mid[0] - side / 2, mid[1] - side / 2, mid[0] + side / 2, mid[1] + side / 2)


def team_pairs(scenario) -> list[tuple[str, str]]:
    """Every directed team link `(src, dst)` of a scenario: two processes of one team."""
    names, teams = list(scenario.entities), list(scenario.teams)
    procs = list(scenario.process_entities)
    return [(names[j], names[i]) for i in procs for j in procs if j != i and teams[j] == teams[i]]


def save_episode_png(frames_or_snapshots, path, size_px: tuple[int, int] = (720, 720)) -> Path:
    """Save a whole episode to a PNG of `size_px` (width, height) pixels at `path`; returns the path.

    Args:
        frames_or_snapshots: a list of snapshots (dicts from `env.snapshot()`, one per tick):
            every entity's trajectory is drawn over the arena (missiles' whole flights); or a
            list of RGB frames from `env.render()` (or one frame): the last one is written as
            it is (it already holds the trails; `size_px` does not apply).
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
        draw(ax, items, missile_tail=None)
        fig.tight_layout()
        fig.savefig(path, format="png", dpi=fig.dpi)  # the figure's dpi: exactly size_px pixels
        return path
    frame = np.asarray(items[-1])
    if frame.ndim != 3 or frame.shape[2] not in (3, 4):
        raise ValueError(f"expected RGB frames [H, W, 3], got shape {frame.shape}")
    from matplotlib.image import imsave  # lazy: matplotlib, only when something is drawn

    imsave(path, frame.astype(np.uint8), format="png")
    return path

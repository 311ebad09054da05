"""`fedmarl eval SOURCE --video out.gif|out.mp4`: the evaluated episodes as a video.

The evaluation runs as always (``evaluate.run``) with a
:class:`~fedmarl.coordinator.experiments.evaluate.TrajectoryRecorder` that keeps the joint truth
of the episodes the video shows and, through its ``LinkRecorder``, every directed team link's
state at every tick as the receivers' views took it (delivered, delayed, lost, partitioned:
``agents.view.message_state``). Each frame is ``fedmarl.sim.render.render_frame`` of one
episode up to a tick, the team links of that tick drawn by state, the last 10 s of every
craft's trail, under a caption: the episode (and its world), the simulated time, the federation
round of the policy flown (``evaluate.policy_round``; "—" where it has none) and, on the
episode's last frame, held for a second, its outcome. The camera stays put through an
episode, close on what it shows (``fedmarl.sim.render.extent``).

Which episodes: the first ``video_episodes`` (default 4, at most ``--episodes``) of the
evaluated ones, in the order ``eval.json`` counts them ((episode, world) order), one after
another. A frame every ``every`` ticks (default: every 0.1 s of simulated time, at least every
tick), shown at 10 frames a second: encircle_v0 and dogfight_v0 play in real time, avoid_v0
(1 s ticks) ten times faster.
"""

from __future__ import annotations

import math
from pathlib import Path

from fedmarl.coordinator.experiments import evaluate
from fedmarl.sim.render import extent, render_frame
from fedmarl.sim.video import write_video

DEFAULT_EPISODES = 4
FPS = 10.0
FRAME_S = 0.1  # default simulated seconds per frame
SIZE = (320, 320)
HOLD_S = 1.0  # the last frame of an episode, with its outcome
TRAIL_S = 10.0  # simulated seconds of trail behind each craft
NO_ROUND = "—"


def wanted(episodes: int, worlds: int) -> list[tuple[int, int]]:
    """``[(world, episode)]`` of the first ``episodes`` evaluated episodes, in (episode, world) order."""
    return [(i % worlds, i // worlds) for i in range(episodes)]


def default_every(dt: float) -> int:
    """Ticks per frame: ``FRAME_S`` of simulated time, at least one tick."""
    return max(1, round(FRAME_S / dt))


def outcome(row: dict, keys) -> str:
    """How an evaluated episode ended, in words, with its mean return: the scenario's outcome
    flags it raised (success, intrusion, collision, timeout), else a duel's winner (won, defeat,
    draw), else "failure"."""

    def value(k):
        try:
            return float(row.get(k) or 0.0) if k in keys else None
        except ValueError:
            return None

    words = [k for k in ("success", "intrusion", "collision", "timeout") if value(k) == 1.0]
    if not words:
        words = [{1.0: "won", -1.0: "defeat", 0.0: "draw"}.get(value("winner"), "failure")]
    return f"{', '.join(words)}, return {float(row['mean_return']):.1f}"


def prepare_recorder(ep: evaluate.EvalPlan, video_episodes: int | None) -> tuple[evaluate.TrajectoryRecorder, int]:
    """The recorder for the episodes the video shows, and how many it shows."""
    n = min(ep.episodes, DEFAULT_EPISODES if video_episodes is None else int(video_episodes))
    want = wanted(n, ep.plan.config.scenario.worlds)
    return evaluate.TrajectoryRecorder(set(want), links=True), n


def frames(ep: evaluate.EvalPlan, res: dict, rec: evaluate.TrajectoryRecorder, n: int, every: int | None = None):
    """The video's frames (a generator of RGB arrays) from a finished evaluation."""
    dt = float(ep.plan.scenario.dt)
    trail = max(1, round(TRAIL_S / dt))
    every = default_every(dt) if every is None else int(every)
    rnd = evaluate.policy_round(ep.source)
    rnd_s = NO_ROUND if rnd is None or not res["policies"] else str(rnd)
    rows = {(int(r["world"]), int(r["episode"])): r for r in res["rows"]}
    hold = max(1, math.ceil(HOLD_S * FPS))
    for w, k in wanted(n, ep.plan.config.scenario.worlds):
        snaps, ticks = rec.snapshots(w, k), rec.ticks(w, k)
        end = outcome(rows[(w, k)], res["outcome_keys"]) if (w, k) in rows else "not finished"
        last = len(snaps) - 1
        shown = [*range(0, last, every), last]
        view = extent(snaps)  # one camera for the episode, close on what it shows
        for i in shown:
            t = int(snaps[i].get("t", i)) * dt
            cap = f"episode {k} (world {w}) · {t:.1f} s · round {rnd_s}\n{end if i == last else ''}"
            links = rec.links.at(ticks[i])
            img = render_frame(snaps[: i + 1], SIZE, links=links, caption=cap, compact=True, trail=trail, bounds=view)
            for _ in range(hold if i == last else 1):
                yield img


def write(ep: evaluate.EvalPlan, res: dict, rec, n: int, path, every: int | None = None) -> dict:
    """Write the video to ``path``; returns what was written (path, frames, episodes, bytes)."""
    count = 0

    def counted():
        nonlocal count
        for f in frames(ep, res, rec, n, every):
            count += 1
            yield f

    p = write_video(counted(), path, fps=FPS)
    return {"path": str(p), "episodes": n, "frames": count, "bytes": Path(p).stat().st_size}

"""A live progress line on a terminal, plain periodic lines elsewhere (CI logs, pipes)."""

from __future__ import annotations

import sys
import time


def _screened(p: dict) -> str:
    """What the screens refused or clipped (issue 15), shown only once there is something."""
    parts = [f"{p[k]} {k}" for k in ("refused", "clipped", "rejected") if p.get(k)]
    return (" | " + ", ".join(parts)) if parts else ""


class Progress:
    """Renders coordinator progress dicts: episodes, success rate, rounds, ticks/s.

    On a terminal one live line, redrawn every ``every_s``; elsewhere (a log, a pipe) a plain
    line each time another ``every_episodes`` world-episodes are done (``run.log_every``), or
    every ``plain_every_s`` when that is ``None``.
    """

    def __init__(
        self,
        stream=None,
        every_s: float = 0.5,
        plain_every_s: float = 5.0,
        enabled: bool = True,
        every_episodes: int | None = None,
    ):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every = every_s if self.tty else plain_every_s
        self.every_episodes = None if self.tty or not every_episodes else int(every_episodes)
        self._bucket = 0  # episodes // every_episodes at the last plain line
        self.enabled = enabled
        self._last = 0.0
        self._t0 = time.monotonic()
        self._width = 0

    def line(self, p: dict) -> str:
        budget = p.get("budget") or 0
        done = p["episodes"]
        wall = max(p.get("wall_s", time.monotonic() - self._t0), 1e-9)
        tps = p.get("ticks_this_session", p.get("tick", 0)) / wall  # a resumed run starts at a later tick
        if budget:
            frac = min(done / budget, 1.0)
            bar = "#" * int(frac * 20) + "-" * (20 - int(frac * 20))
            head = f"[{bar}] {done}/{budget} episodes"
        else:
            head = f"{done} episodes"
        return (
            f"{head} | success {100 * p['success_rate']:5.1f}% | return {p['mean_return']:8.2f} | "
            f"rounds {p['rounds']} | {tps:7.1f} ticks/s | {p.get('members', 0)} UAVs | {wall:6.1f}s" + _screened(p)
        )

    def __call__(self, p: dict, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.every_episodes is not None:
            bucket = int(p.get("episodes", 0)) // self.every_episodes
            if not force and bucket <= self._bucket:
                return
            self._bucket = max(bucket, self._bucket)
        elif not force and now - self._last < self.every:
            return
        self._last = now
        text = self.line(p)
        if self.tty:
            pad = max(self._width - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self, p: dict | None = None) -> None:
        if p is not None:
            self(p, force=True)
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()

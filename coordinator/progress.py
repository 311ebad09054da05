"""Progress of a verb: a tqdm bar on a terminal, plain periodic lines elsewhere (CI logs, pipes).

:class:`Progress` renders the coordinator's progress dicts (`run`, `debug`, `coordinator`,
`eval`): on a terminal a bar over the episode budget with its ETA, episodes/s and the success
rate over the last 100 episodes; elsewhere one line each time another ``every_episodes``
world-episodes are done (``run.log_every``), or every ``plain_every_s``. :class:`Bar` counts
the steps of a verb that runs many (`sweep`'s cells, `select`'s snapshots): a bar on a
terminal, and elsewhere nothing of its own, since those verbs say a line per step already.
Both are silent when ``enabled`` is false (``--quiet``).
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


def _screened(p: dict) -> str:
    """What the screens refused or clipped, shown only once there is something."""
    parts = [f"{p[k]} {k}" for k in ("refused", "clipped", "rejected") if p.get(k)]
    return (" | " + ", ".join(parts)) if parts else ""


def hms(s: float) -> str:
    """Seconds as ``m:ss`` or ``h:mm:ss``."""
    s = int(round(s))
    h, m = divmod(s, 3600)
    return f"{h}:{m // 60:02d}:{m % 60:02d}" if h else f"{m // 60}:{m % 60:02d}"


def _is_tty(stream) -> bool:
    return hasattr(stream, "isatty") and stream.isatty()


class Progress:
    """Renders coordinator progress dicts: episodes, success rate, rounds, speed, ETA.

    ``total`` replaces the dicts' ``budget`` (`eval`: the episodes evaluated, not the run's);
    ``unit`` names what is counted.
    """

    def __init__(
        self,
        stream=None,
        every_s: float = 0.5,
        plain_every_s: float = 5.0,
        enabled: bool = True,
        every_episodes: int | None = None,
        total: int | None = None,
        desc: str | None = None,
    ):
        self.stream = stream or sys.stderr
        self.tty = _is_tty(self.stream)
        self.every = every_s if self.tty else plain_every_s
        self.every_episodes = None if self.tty or not every_episodes else int(every_episodes)
        self._bucket = 0  # episodes // every_episodes at the last plain line
        self.enabled = enabled
        self.total = total
        self.desc = desc
        self._last = 0.0
        self._t0 = time.monotonic()
        self._bar = None  # the tqdm bar, made at the first call on a terminal

    def _budget(self, p: dict) -> int:
        return int(self.total if self.total is not None else p.get("budget") or 0)

    def _done(self, p: dict) -> int:
        budget = self._budget(p)
        return min(int(p["episodes"]), budget) if budget else int(p["episodes"])

    def _rate(self, p: dict) -> float:
        """Episodes per second of this session (a resumed run's earlier ones not counted)."""
        wall = max(p.get("wall_s", time.monotonic() - self._t0), 1e-9)
        return p.get("episodes_this_session", p["episodes"]) / wall

    def line(self, p: dict) -> str:
        """The plain line: ``[####----] 40/100 episodes | success ... | 3.1 episodes/s | ETA 0:19``."""
        budget, done = self._budget(p), self._done(p)
        wall = max(p.get("wall_s", time.monotonic() - self._t0), 1e-9)
        tps = p.get("ticks_this_session", p.get("tick", 0)) / wall  # a resumed run starts at a later tick
        rate = self._rate(p)
        if budget:
            frac = min(done / budget, 1.0)
            bar = "#" * int(frac * 20) + "-" * (20 - int(frac * 20))
            head = f"[{bar}] {done}/{budget} episodes"
        else:
            head = f"{done} episodes"
        eta = ""
        if budget and done < budget and rate > 0:
            eta = f" | ETA {hms((budget - done) / rate)}"
        return (
            f"{head} | success {100 * p['success_rate']:5.1f}% | return {p['mean_return']:8.2f} | "
            f"rounds {p['rounds']} | {rate:6.2f} episodes/s | {tps:7.1f} ticks/s | {p.get('members', 0)} UAVs | "
            f"{wall:6.1f}s{eta}" + _screened(p)
        )

    def postfix(self, p: dict) -> str:
        """What the bar shows beside its count, ETA and episodes/s."""
        return (
            f"success {100 * p['success_rate']:.1f}% (last 100), return {p['mean_return']:.2f}, "
            f"rounds {p['rounds']}, {p.get('members', 0)} UAVs" + _screened(p).replace(" | ", ", ")
        )

    def __call__(self, p: dict, force: bool = False) -> None:
        if not self.enabled:
            return
        if self.tty:
            self._draw(p, force)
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
        self.stream.write(self.line(p) + "\n")
        self.stream.flush()

    def _draw(self, p: dict, force: bool) -> None:
        done = self._done(p)
        if self._bar is None:
            start = done - int(p.get("episodes_this_session", done))
            self._bar = tqdm(
                total=self._budget(p) or None,
                initial=max(start, 0),
                unit="ep",
                desc=self.desc,
                file=self.stream,
                mininterval=self.every,
                dynamic_ncols=True,
                smoothing=0.05,
            )
        bar = self._bar
        bar.set_postfix_str(self.postfix(p), refresh=False)
        if done > bar.n:
            bar.update(done - bar.n)  # (redrawn at most every `every` seconds)
        if force:
            bar.refresh()

    def close(self, p: dict | None = None) -> None:
        if p is not None:
            self(p, force=True)
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class Bar:
    """A count of steps (`sweep`'s cells, `select`'s snapshots) as a bar on a terminal; elsewhere
    no bar, the verb's own line per step (:meth:`say`) being the plain output. ``say`` is how a
    line is written without a bar (default: to ``stream``)."""

    def __init__(self, total: int, unit: str, desc: str | None = None, stream=None, enabled: bool = True, say=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._say = say or (lambda text: print(text, file=self.stream, flush=True))
        self._bar = None
        if enabled and _is_tty(self.stream):
            self._bar = tqdm(total=total, unit=unit, desc=desc, file=self.stream, dynamic_ncols=True, smoothing=0.1)

    def update(self, n: int = 1, postfix: str | None = None) -> None:
        if self._bar is not None:
            if postfix is not None:
                self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n)

    def say(self, text: str, always: bool = False) -> None:
        """A line above the bar, or plainly; none when disabled, unless ``always`` (a failure)."""
        if not (self.enabled or always):
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            self._say(text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

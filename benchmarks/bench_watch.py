"""What the live view costs the swarm: the default run with and without `fedmarl watch` attached.

    python benchmarks/bench_watch.py [--repeats 3] [--episodes 160] [--set k=v ...]

The default config (encircle_v0 2v1, two federated MATD3 defenders, 16 worlds) under `fedmarl run`
with a shortened budget, interleaved off / on / on / off / ..., `--repeats` runs each. "On" starts
`fedmarl watch RUN_DIR --port 0` before the run (it attaches as soon as the run's processes.json
is there) with one page connected: a websocket client here that takes every frame, as a browser
tab would. The figure is each run's steady world-steps/s (`summary.json`: every UAV times its own
ticks from first to last, start-up excluded); printed are the medians, their ratio, and the
watcher's CPU time and the frames the page got, from the page's connection to the run's end.

The machine is shared and noisy: read the ratio beside the spread of the runs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Page:
    """A websocket client on the watcher, in a thread: it takes every message, counts the frames."""

    def __init__(self, url: str):
        self.url = url.replace("http://", "ws://") + "ws"
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        import websockets

        async with websockets.connect(self.url, max_size=None) as ws:
            while not self._stop.is_set():
                try:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue
                self.frames += "frame" in m

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def one_run(out: Path, sets: list[str], watched: bool) -> dict:
    cmd = [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    watch = page = None
    res = {}
    try:
        run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if watched:
            watch = subprocess.Popen(
                [sys.executable, "-m", "fedmarl", "watch", str(out), "--port", "0"],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
            line = watch.stdout.readline()
            if not line.startswith("watch: "):
                raise RuntimeError(f"fedmarl watch did not start: {line!r}")
            page = Page(line.split()[1])
            t0, cpu0 = time.monotonic(), _cpu_s(watch.pid)  # past its start-up (imports, session)
        if run.wait() != 0:
            raise RuntimeError(f"fedmarl run {out} exited {run.returncode}")
        if watched:
            res["watch_cpu_s"] = _cpu_s(watch.pid) - cpu0
            res["watch_s"] = time.monotonic() - t0
            res["frames"] = page.frames
    finally:
        if page is not None:
            page.close()
        if watch is not None:
            watch.send_signal(signal.SIGINT)
            watch.wait(timeout=30)
    summary = json.loads((out / "summary.json").read_text())
    res.update(steps=summary["steady_world_steps_per_s"], wall_s=summary["wall_s"])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs with and without the watcher, each (default 3)")
    ap.add_argument("--episodes", type=int, default=160, help="the shortened budget (default 160)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-watch-"))
    sets = [f"run.episodes={args.episodes}", *args.sets]
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for r in range(args.repeats):
        order = (False, True) if r % 2 == 0 else (True, False)
        for watched in order:
            res = one_run(tmp / f"r{r}_{'on' if watched else 'off'}", sets, watched)
            runs[watched].append(res)
            extra = (
                f", watcher {res['watch_cpu_s']:.1f} CPU s in {res['watch_s']:.0f} s, {res['frames']} frames"
                if watched
                else ""
            )
            print(
                f"  run {r} {'on ' if watched else 'off'}: {res['steps']:8.1f} world-steps/s ({res['wall_s']:.0f} s{extra})"
            )
    off = statistics.median(x["steps"] for x in runs[False])
    on = statistics.median(x["steps"] for x in runs[True])
    fmt = lambda xs: ", ".join(f"{x['steps']:.0f}" for x in xs)  # noqa: E731
    print(f"default run, {args.episodes} episodes, steady world-steps/s, median of {args.repeats}:")
    print(f"    watcher off  {off:9.1f}   (runs: {fmt(runs[False])})")
    print(f"    watcher on   {on:9.1f}   (runs: {fmt(runs[True])})   = {on / off:.3f}x")
    cpu = statistics.median(x["watch_cpu_s"] / x["watch_s"] for x in runs[True])
    fps = statistics.median(x["frames"] / x["watch_s"] for x in runs[True])
    print(
        f"    the watcher used {100 * cpu:.1f} % of a core from the page's connection to the run's end, "
        f"and the page got {fps:.1f} frames/s over it, start-up included (medians)"
    )
    print(f"(run directories under {tmp})")


if __name__ == "__main__":
    main()

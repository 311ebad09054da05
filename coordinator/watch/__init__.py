"""`fedmarl watch [RUN_DIR]`: a live view of a running swarm in the browser, read off its bus.

``model`` turns the run's messages into frames and curves (pure), ``observer`` is the
read-only Zenoh session that feeds it, ``server`` the FastAPI app and ``page.html`` the page.
The server binds 127.0.0.1 only. Needs the ``watch`` extra (FastAPI, uvicorn, websockets).
"""

from __future__ import annotations

import signal
import socket
import sys
from pathlib import Path

from fedmarl.coordinator.plan import plan_existing
from fedmarl.coordinator.watch.observer import Observer, coordinator_endpoint, newest_run, open_bus
from fedmarl.coordinator.watch.server import make_app

from fedmarl.config import ConfigError

__all__ = ["watch"]

HOST = "127.0.0.1"
NEEDS = "fedmarl watch needs FastAPI, uvicorn and websockets: pip install 'fedmarl[watch]'"


def watch(
    run_dir: str | Path | None,
    port: int = 8765,
    fps: float = 15.0,
    connect: list[str] | None = None,
    runs: str | Path = "runs",
    say=None,
) -> int:
    """Serve the live view of ``run_dir`` (default: the newest run under ``runs``) until Ctrl-C."""
    say = say or (lambda s: print(s, file=sys.stderr, flush=True))
    try:
        import fastapi  # noqa: F401  # lazy: the watch extra is optional
        import uvicorn  # lazy: the watch extra is optional
        import websockets  # noqa: F401  # lazy: the watch extra is optional (uvicorn's websocket protocol)
    except ImportError as exc:
        raise ConfigError("fedmarl watch", f"{NEEDS} ({exc})") from None
    if not 0 <= int(port) <= 65535:
        raise ConfigError("--port", f"{port} is not a TCP port (0: any free one)")
    if not fps > 0:
        raise ConfigError("--fps", f"{fps}: frames per second must be > 0")
    run_dir = Path(run_dir) if run_dir else newest_run(runs)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    plan = plan_existing(run_dir)
    endpoints = list(connect or []) or [coordinator_endpoint(run_dir)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((HOST, int(port)))
        sock.listen(128)  # now: a page opened as soon as the URL is out waits in the backlog
    except OSError as exc:
        sock.close()
        raise ConfigError("--port", f"cannot listen on {HOST}:{port}: {exc.strerror}") from None
    bus = open_bus(plan, endpoints)
    observer = Observer(plan, bus, run_dir)
    server = uvicorn.Server(
        uvicorn.Config(make_app(observer, fps=fps), log_level="warning", lifespan="on", timeout_graceful_shutdown=2)
    )
    stopped = []
    # uvicorn re-raises the signal that stopped it once it has shut down: ours only notes it.
    old = {s: signal.signal(s, lambda *a: stopped.append(a[0])) for s in (signal.SIGINT, signal.SIGTERM)}
    url = f"http://{HOST}:{sock.getsockname()[1]}/"
    print(f"watch: {url}", flush=True)
    say(f"watching run {plan.run_id} ({run_dir}) through {', '.join(endpoints)}; Ctrl-C to stop")
    try:
        server.run(sockets=[sock])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        observer.close()
        bus.close()
        sock.close()
    return 0

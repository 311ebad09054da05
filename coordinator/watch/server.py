"""The watcher's web side: a FastAPI app with one static page and a websocket of JSON frames.

``GET /`` is ``page.html`` (plain JS and a canvas: no build step, nothing fetched from
elsewhere). ``GET /api/info`` and ``GET /api/state`` answer in JSON. ``/ws`` sends the run's
``info`` once, then an ``update`` at most ``fps`` times a second: the header's figures, the
newest frame of world 0 when there is a new one, and the episode and round points the client
has not had yet (the whole history on connecting). It is sent at least once a second, so a page
sees the run end and keeps its last frame and curves.
"""

# No `from __future__ import annotations` here: FastAPI reads the handlers' annotations as
# objects (WebSocket is imported inside make_app, so a string could not be resolved).
import asyncio
import json
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

PAGE = Path(__file__).with_name("page.html")
POLL_S = 0.05  # how often the bus is drained (wall seconds)
KEEPALIVE_S = 1.0


def make_app(observer: Any, fps: float = 15.0, poll_s: float = POLL_S):
    """The app over ``observer`` (a :class:`fedmarl.coordinator.watch.observer.Observer`), which
    it polls on its event loop (one thread: nothing else touches the model)."""
    from fastapi import FastAPI, WebSocket, WebSocketDisconnect  # lazy: the watch extra is optional
    from fastapi.responses import HTMLResponse, JSONResponse  # lazy: the watch extra is optional

    model = observer.model
    page = PAGE.read_text(encoding="utf-8")
    period = 1.0 / max(float(fps), 0.1)

    @asynccontextmanager
    async def lifespan(app):
        async def pump():
            while True:
                observer.poll()
                await asyncio.sleep(poll_s)

        task = asyncio.create_task(pump())
        try:
            yield
        finally:
            task.cancel()

    app = FastAPI(title="fedmarl watch", lifespan=lifespan, docs_url=None, redoc_url=None, openapi_url=None)

    @app.get("/", response_class=HTMLResponse)
    async def index() -> str:
        return page

    @app.get("/api/info")
    async def info() -> JSONResponse:
        return JSONResponse(model.info)

    @app.get("/api/state")
    async def state() -> JSONResponse:
        return JSONResponse({"status": model.snapshot(), "frame": model.frame()})

    @app.websocket("/ws")
    async def ws(sock: WebSocket) -> None:
        await sock.accept()
        loop = asyncio.get_running_loop()
        try:
            await sock.send_text(json.dumps({"type": "info", "info": model.info}))
            seq, eps, rds, sent = -1, 0, 0, -1e9
            while True:
                frame = model.frame() if model.seq != seq else None
                new_eps, eps_next = model.episodes.since(eps)
                new_rds, rds_next = model.rounds.since(rds)
                now = loop.time()
                if frame is not None or new_eps or new_rds or now - sent >= KEEPALIVE_S:
                    msg = {"type": "update", "status": model.snapshot(), "episodes": new_eps, "rounds": new_rds}
                    if frame is not None:
                        msg["frame"] = frame
                    await sock.send_text(json.dumps(msg))
                    seq, eps, rds, sent = model.seq, eps_next, rds_next, now
                await asyncio.sleep(period)
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            return  # the page went away (or the server stops)

    return app

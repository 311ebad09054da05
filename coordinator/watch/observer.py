"""The watcher's side of the bus: a session that only listens.

It subscribes to :func:`fedmarl.keys.observed` (state, episodes, updates, global models, the
coordinator's control) and watches the run's liveliness tokens. It declares no publisher and
no token of its own: membership is by the tokens of the run's UAVs, so the swarm never sees
it, and in secure mode the access control lets the ``observer`` certificate subscribe to
those keys and nothing else. Its session listens nowhere; it connects to the coordinator's
endpoint and meets the others through Zenoh's gossip.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any

from fedmarl.coordinator.watch.model import WatchModel

from fedmarl import keys, security
from fedmarl.config import ConfigError
from fedmarl.zenoh_bus import ZenohBus

SUMMARY_EVERY_S = 1.0  # how often summary.json is looked at


class Observer:
    """Feeds a :class:`WatchModel` from a bus (a ``ZenohBus``, or a ``MemoryBus`` in tests).

    ``poll()`` drains what arrived: every message but the state stream is ingested; of the
    state stream only each UAV's newest message since the last poll is decoded (a frame shows
    the newest positions), so the watcher's cost does not grow with the tick rate.
    """

    def __init__(self, plan: Any, bus: Any, run_dir: str | Path | None = None, model: WatchModel | None = None):
        self.plan = plan
        self.bus = bus
        self.model = model or WatchModel(plan)
        run = plan.run_id
        self._state_prefix = keys.state_all(run)[:-1]
        self._queue = bus.subscribe(keys.observed(run), maxlen=8192)
        self._tokens = bus.watch_tokens(keys.alive_all(run))
        self._summary = Path(run_dir) / "summary.json" if run_dir is not None else None
        self._summary_seen = self._mtime()
        self._summary_at = -1e9
        if run_dir is not None:  # (subscribed first: what is written from now on comes on the bus too)
            self.model.backfill(read_rows(Path(run_dir) / "episodes.csv"), read_rows(Path(run_dir) / "rounds.csv"))

    def _mtime(self) -> float | None:
        try:
            return self._summary.stat().st_mtime if self._summary is not None else None
        except OSError:
            return None

    def poll(self) -> int:
        """Take in everything queued now; returns how many messages were taken off the bus."""
        m, n = self.model, 0
        newest: dict[str, bytes] = {}
        while (item := self._queue.try_recv()) is not None:
            n += 1
            key, data = item
            if key.startswith(self._state_prefix):
                newest[key] = data
            else:
                m.ingest(key, data)
        for key, data in newest.items():
            m.ingest(key, data)
        m.screen.count_shed(self._queue.shed)
        while (ev := self._tokens.try_recv()) is not None:
            key, alive = ev
            m.on_token(key.rsplit("/", 1)[-1], alive)
        m.flush()
        now = time.monotonic()
        if self._summary is not None and now - self._summary_at >= SUMMARY_EVERY_S:
            self._summary_at = now
            t = self._mtime()
            if t is not None and t != self._summary_seen:  # written while we watch: the run ended
                self._summary_seen = t
                m.on_summary(_summary_status(self._summary))
            elif t is not None and not m.coordinator_alive and now - m.opened_at > 2.0 and m.summary is None:
                m.on_summary(_summary_status(self._summary))  # a run that ended before we came
        return n

    def close(self) -> None:
        for q in (self._queue, self._tokens):
            q.close()


def read_rows(path: Path) -> list[dict]:
    """The complete rows of a CSV the run is appending to (a last line still being written is left out)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return []
    return list(csv.DictReader(io.StringIO(text[: text.rfind("\n") + 1])))


def _summary_status(path: Path) -> str | None:
    try:
        return str(json.loads(path.read_text()).get("status"))
    except (OSError, ValueError, AttributeError):
        return None


# ---------------------------------------------------------------------------- finding a run


def newest_run(root: str | Path = "runs") -> Path:
    """The run directory under ``root`` whose ``processes.json`` is newest (a `fedmarl run` writes it as it starts)."""
    root = Path(root)
    found = sorted(root.glob("*/processes.json"), key=lambda p: p.stat().st_mtime) if root.is_dir() else []
    if not found:
        raise FileNotFoundError(f"no run under {root}/ (none has a processes.json): give RUN_DIR")
    return found[-1].parent


def coordinator_endpoint(run_dir: Path, wait_s: float = 30.0) -> str:
    """The coordinator's endpoint from ``processes.json`` (waited for while a run starts)."""
    path = run_dir / "processes.json"
    deadline = time.monotonic() + wait_s
    while not path.is_file():
        if time.monotonic() > deadline:
            raise FileNotFoundError(
                f"{path} not found: `fedmarl run` writes it as the run starts; "
                "for a run started with `fedmarl coordinator`, give --connect EP"
            )
        time.sleep(0.2)
    try:
        ep = json.loads(path.read_text())["coordinator_endpoint"]
    except (ValueError, KeyError, TypeError):
        raise FileNotFoundError(f"{path}: no coordinator_endpoint in it") from None
    if ep == "memory":
        raise ConfigError(
            "RUN_DIR",
            f"{run_dir} is a `fedmarl debug` run: it ran in one process on the in-memory bus, "
            "with nothing on Zenoh to watch (use `fedmarl run`)",
        )
    return str(ep)


def open_bus(plan: Any, connect: list[str]) -> Any:
    """A Zenoh session of the ``observer`` identity: no listener, connected to ``connect``;
    TLS with the observer's certificate in a secure run (made from the run CA when missing)."""
    t = plan.config.transport
    ident = None
    if t.secure:
        certs = Path(t.certs) if t.certs else Path(plan.run_dir) / "certs"
        pem, key = security.cert_files(certs, keys.OBSERVER)
        if not (pem.is_file() and key.is_file()) and (certs / "ca.key").is_file():
            security.make_certs(certs, [keys.OBSERVER])  # a run made before the observer had one
        ident = security.identity(t, plan.run_id, plan.entities, plan.groups, keys.OBSERVER, plan.run_dir)
    return ZenohBus(
        connect=connect,
        no_listen=True,
        zenoh_config=t.zenoh_config,
        shared_memory=False,
        lease_ms=t.lease_ms,
        mode=t.mode,
        identity=ident,
    )

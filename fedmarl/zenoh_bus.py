"""The bus over a real Zenoh session (eclipse-zenoh 1.10).

Peer mode on explicit endpoints, multicast scouting off (unless your own JSON5 config, passed
with ``zenoh_config``, says otherwise), shared memory switchable, a short link lease so a frozen
peer is noticed within about a second. Publishers are declared once per key with
``CongestionControl.BLOCK`` (Zenoh's default, DROP, loses large updates silently under
back-pressure); our own bounded queues do the shedding on the receiving side, so a slow
reader never stalls the Zenoh threads.

Closing: subscribers, liveliness subscribers and tokens are undeclared before the session
closes (a callback still declared then can hang the interpreter's exit), and every bus still
open at interpreter exit is closed by an ``atexit`` hook, so a process never hangs at exit.
"""

from __future__ import annotations

import atexit
import json
import socket
import threading
import time
import weakref
from collections.abc import Iterable, Sequence
from typing import Any

import zenoh

from fedmarl.bus import DEFAULT_MAXLEN, BusClosed, Subscription
from fedmarl.keyexpr import validate

__all__ = ["ZenohBus", "free_tcp_ports", "tcp_endpoint", "make_zenoh_config"]

_OPEN: weakref.WeakSet[ZenohBus] = weakref.WeakSet()


def _close_all() -> None:
    for bus in list(_OPEN):
        try:
            bus.close()
        except Exception:  # exiting anyway; never block or raise here
            pass


# zenoh-python runs callbacks on a non-daemon Python thread, and the interpreter joins those
# threads *before* it runs atexit hooks: a session left open would hang exit forever. The
# threading module's own pre-join hook runs early enough (concurrent.futures uses it too).
_register = getattr(threading, "_register_atexit", None)
if _register is not None:
    _register(_close_all)
atexit.register(_close_all)


def free_tcp_ports(n: int = 1, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports that are free on ``host`` right now (for tests and the launcher)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def tcp_endpoint(port: int, host: str = "127.0.0.1", secure: bool = False) -> str:
    """``tcp/<host>:<port>`` (``tls/...`` for a secure run), a Zenoh endpoint."""
    return f"{'tls' if secure else 'tcp'}/{host}:{port}"


def make_zenoh_config(
    *,
    listen: Iterable[str] = (),
    connect: Iterable[str] = (),
    zenoh_config: str | None = None,
    shared_memory: bool = False,
    lease_ms: int | None = 1000,
    mode: str = "peer",
    identity: Any = None,
    no_listen: bool = False,
) -> zenoh.Config:
    """The ``zenoh.Config`` a :class:`ZenohBus` opens with (exposed for inspection and tests).

    ``identity`` (a ``fedmarl.security.Identity``): secure mode, mutual TLS and the run's
    access control; every endpoint must then be a ``tls/`` one (no plain link beside it).
    ``no_listen``: listen nowhere, only connect (an observer), instead of Zenoh's default
    listener when ``listen`` is empty."""
    if zenoh_config:
        conf = zenoh.Config.from_file(str(zenoh_config))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
    listen, connect = list(listen), list(connect)
    if zenoh_config and mode != "peer":
        conf.insert_json5("mode", json.dumps(mode))
    if listen or no_listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if identity is not None:
        plain = [e for e in listen + connect if not e.startswith("tls/")]
        if plain:
            raise ValueError(f"secure mode: every link is TLS, so endpoints must be tls/HOST:PORT, not {plain}")
        identity.apply(conf)
    conf.insert_json5("transport/shared_memory/enabled", "true" if shared_memory else "false")
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    return conf


class _ZenohToken:
    def __init__(self, bus: ZenohBus, key: str, token: Any):
        self.key = key
        self._bus = bus
        self._token = token

    def undeclare(self) -> None:
        tok, self._token = self._token, None
        if tok is not None:
            self._bus._tokens.discard(self)
            if not self._bus._closed:
                tok.undeclare()


class ZenohBus:
    """A :class:`fedmarl.bus.Bus` over one Zenoh session.

    Args:
        listen: endpoints to listen on (``["tcp/127.0.0.1:7447"]``).
        connect: endpoints to connect to.
        zenoh_config: path to a Zenoh JSON5 config file; used as the base (our explicit
            ``listen``/``connect``/``shared_memory``/``lease_ms`` are applied on top).
        shared_memory: enable Zenoh shared memory for large payloads on one host.
        lease_ms: link lease (``transport/link/tx/lease``); ``None`` keeps Zenoh's (10 s).
        mode: ``peer`` (mesh) or ``client`` (through a router).
        identity: a ``fedmarl.security.Identity`` for secure mode (mutual TLS, access control).
        no_listen: listen nowhere (with ``listen`` empty), only connect: an observer's session.
    """

    def __init__(
        self,
        *,
        listen: Iterable[str] = (),
        connect: Iterable[str] = (),
        zenoh_config: str | None = None,
        shared_memory: bool = False,
        lease_ms: int | None = 1000,
        mode: str = "peer",
        identity: Any = None,
        no_listen: bool = False,
    ):
        conf = make_zenoh_config(
            listen=listen,
            connect=connect,
            zenoh_config=zenoh_config,
            shared_memory=shared_memory,
            lease_ms=lease_ms,
            mode=mode,
            identity=identity,
            no_listen=no_listen,
        )
        self._session = zenoh.open(conf)
        self._lock = threading.Lock()
        self._pubs: dict[tuple[str, bool], Any] = {}  # (key, echo) -> publisher
        self._subs: set[Subscription] = set()
        self._zsubs: dict[Subscription, Any] = {}
        self._tokens: set[_ZenohToken] = set()
        self._closed = False
        _OPEN.add(self)

    @classmethod
    def from_config(
        cls, transport: Any, *, listen: Iterable[str] | None = None, connect: Iterable[str] | None = None
    ) -> ZenohBus:
        """From a ``fedmarl.config.TransportConfig``; ``listen``/``connect`` replace its lists when given."""
        return cls(
            listen=transport.listen if listen is None else listen,
            connect=transport.connect if connect is None else connect,
            zenoh_config=transport.zenoh_config,
            shared_memory=transport.shared_memory,
            lease_ms=transport.lease_ms,
            mode=transport.mode,
        )

    # ------------------------------------------------------------------ info
    @property
    def session(self) -> Any:
        """The underlying ``zenoh.Session`` (for what the Protocol does not cover)."""
        return self._session

    def peers(self) -> list[str]:
        """Zenoh ids of the peers this session is connected to now."""
        return [str(z) for z in self._session.info.peers_zid()]

    def wait_for_peers(self, n: int, timeout: float = 10.0) -> bool:
        """Wait until at least ``n`` peers are connected; ``False`` on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.peers()) >= n:
                return True
            time.sleep(0.01)
        return len(self.peers()) >= n

    # ------------------------------------------------------------------ Bus
    def _check(self) -> None:
        if self._closed:
            raise BusClosed("this ZenohBus is closed")

    def publish(self, key: str, payload: bytes, echo: bool = True) -> None:
        pub = self._pubs.get((key, echo))
        if pub is None:
            self._check()
            validate(key)
            with self._lock:
                pub = self._pubs.get((key, echo))
                if pub is None:
                    where = zenoh.Locality.ANY if echo else zenoh.Locality.REMOTE
                    pub = self._pubs[(key, echo)] = self._session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK, express=True, allowed_destination=where
                    )
        try:
            pub.put(payload)
        except zenoh.ZError:
            if self._closed:
                raise BusClosed("this ZenohBus is closed") from None
            raise

    def subscribe(self, key_expr: str | Sequence[str], maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bytes]]:
        self._check()
        q: Subscription = Subscription(key_expr, maxlen)
        push = q._push

        def on_sample(sample: Any) -> None:  # runs on a Zenoh thread
            push((str(sample.key_expr), sample.payload.to_bytes()))

        self._register(q, [self._session.declare_subscriber(k, on_sample) for k in q.key_exprs])
        return q

    def declare_token(self, key: str) -> _ZenohToken:
        self._check()
        validate(key)
        t = _ZenohToken(self, key, self._session.liveliness().declare_token(key))
        self._tokens.add(t)
        return t

    def watch_tokens(self, key_expr: str, maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bool]]:
        self._check()
        validate(key_expr)
        q: Subscription = Subscription(key_expr, maxlen)
        push, put = q._push, zenoh.SampleKind.PUT

        def on_change(sample: Any) -> None:
            push((str(sample.key_expr), sample.kind == put))

        self._register(q, self._session.liveliness().declare_subscriber(key_expr, on_change, history=True))
        return q

    def _register(self, q: Subscription, zsubs: Any) -> None:
        zsubs = zsubs if isinstance(zsubs, list) else [zsubs]
        with self._lock:
            self._subs.add(q)
            self._zsubs[q] = zsubs

        def on_close() -> None:
            with self._lock:
                self._subs.discard(q)
                zs = self._zsubs.pop(q, None)
            if zs is not None and not self._closed:
                for z in zs:
                    z.undeclare()

        q._on_close = on_close

    def close(self) -> None:
        """Undeclare subscribers, tokens and publishers, then close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True  # from here on publish/subscribe raise BusClosed
            subs = list(self._subs)
            zsubs = [z for zs in self._zsubs.values() for z in zs]
            tokens = list(self._tokens)
            pubs = list(self._pubs.values())
            self._subs.clear()
            self._zsubs.clear()
            self._pubs.clear()
            self._tokens.clear()
        for q in subs:
            q._on_close = None
            q.close()
        # Callbacks still declared when the session closes can hang the exit: undeclare first.
        for z in zsubs:
            _quiet(z.undeclare)
        for t in tokens:
            tok, t._token = t._token, None
            if tok is not None:
                _quiet(tok.undeclare)
        for p in pubs:
            _quiet(p.undeclare)
        _quiet(self._session.close)
        _OPEN.discard(self)

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _quiet(fn: Any) -> None:
    try:
        fn()
    except Exception:  # already gone with the session; nothing to do
        pass

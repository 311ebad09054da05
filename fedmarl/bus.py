"""The bus: publish/subscribe of bytes by key, and liveliness tokens — as a Protocol with two implementations.

:class:`ZenohBus` (``fedmarl.zenoh_bus``) talks to a real Zenoh session; :class:`MemoryBus`
does the same in one process (the debug mode and fast tests). Both deliver a publication to
every subscription whose key expression intersects the key (a session hears itself, as in
Zenoh), and both put what arrives into a bounded :class:`Subscription` queue that sheds and counts what it
cannot hold, so nothing grows without limit under a flood: one key may hold only a share of the
queue (a flood on one key drops that key's newest, not the others' messages), and the whole
queue is bounded in items and in bytes (the oldest go first).

``recv(timeout)`` waits on a condition variable: it releases the GIL while it waits and a
Ctrl-C interrupts it (unlike a blocking Zenoh channel ``recv``).
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Sequence
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

from fedmarl.keyexpr import intersects, validate

__all__ = ["Bus", "Subscription", "Token", "BusClosed", "MemoryHub", "MemoryBus", "DEFAULT_MAXLEN"]

DEFAULT_MAXLEN = 4096
PER_KEY_SHARE = 4  # one key may hold at most maxlen / PER_KEY_SHARE items
PER_KEY_BYTES = 64 << 20  # ... and this many payload bytes (a large model's update fits, twice)
MAX_BYTES = 512 << 20  # the whole queue's payload bytes

T = TypeVar("T")


class BusClosed(RuntimeError):
    """An operation on a bus (or subscription) that was closed."""


def key_exprs_of(key_expr: str | Sequence[str]) -> tuple[str, ...]:
    """``key_expr`` as a non-empty tuple of validated key expressions."""
    exprs = (key_expr,) if isinstance(key_expr, str) else tuple(key_expr)
    if not exprs:
        raise ValueError("subscribe needs at least one key expression")
    for k in exprs:
        validate(k)
    return exprs


class Subscription(Generic[T]):
    """A bounded receive queue: items are ``(key, payload)`` (or ``(key, alive)`` for a token watch).

    What it cannot hold it sheds, and :attr:`shed` counts it: an item whose key already holds
    ``per_key`` items or ``per_key_bytes`` payload bytes (the newest of a flooded key goes, so a
    flood on one key cannot push out the others' messages); and when the whole queue holds
    ``maxlen`` items or ``max_bytes`` bytes, the oldest.
    """

    def __init__(
        self,
        key_expr: str | Sequence[str],
        maxlen: int = DEFAULT_MAXLEN,
        on_close: Callable[[], None] | None = None,
        per_key: int | None = None,
        per_key_bytes: int = PER_KEY_BYTES,
        max_bytes: int = MAX_BYTES,
    ):
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.per_key = max(1, maxlen // PER_KEY_SHARE) if per_key is None else int(per_key)
        if self.per_key < 1 or per_key_bytes < 1 or max_bytes < 1:
            raise ValueError(
                f"per_key, per_key_bytes and max_bytes must be >= 1, got {self.per_key}, {per_key_bytes}, {max_bytes}"
            )
        self.per_key_bytes, self.max_bytes = int(per_key_bytes), int(max_bytes)
        self._held: dict[str, list[int]] = {}  # key -> [items, bytes] queued now
        self._bytes = 0
        self.key_exprs: tuple[str, ...] = key_exprs_of(key_expr)
        """Every key expression feeding this queue (one subscriber each)."""
        self.key_expr = self.key_exprs[0]
        self.maxlen = maxlen
        self.shed = 0
        """Items dropped because the queue was full."""
        self.received = 0
        """Items that arrived (including shed ones)."""
        self._q: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._wants: list[int] = []  # min_items of each recv() waiting now (push notifies only then)
        self._wake_at = 1  # the smallest of them: the queue length that wakes someone
        self._closed = False
        self._on_close = on_close

    # The plain lock, not the Condition, guards the queue: `with self._cond` would add a Python
    # frame per call, and this runs on a transport thread for every message.
    def _push(self, item: T) -> None:
        key, payload = item
        size = len(payload) if isinstance(payload, (bytes, bytearray)) else 0
        with self._lock:
            if self._closed:
                return
            self.received += 1
            held = self._held.get(key)
            if (held is not None and held[0] >= self.per_key) or (held[1] if held else 0) + size > self.per_key_bytes:
                self.shed += 1  # this key has its share: its newest goes
                return
            if held is None:
                held = self._held[key] = [0, 0]
            while self._q and (len(self._q) >= self.maxlen or self._bytes + size > self.max_bytes):
                self._forget(self._q.popleft())
                self.shed += 1
            held[0] += 1
            held[1] += size
            self._bytes += size
            self._q.append(item)
            if self._wants and len(self._q) >= self._wake_at:
                if len(self._wants) == 1:
                    self._cond.notify()
                else:
                    self._cond.notify_all()  # each checks its own count

    def _forget(self, item: T) -> T:
        """Account for ``item`` leaving the queue (the lock is held)."""
        key, payload = item
        size = len(payload) if isinstance(payload, (bytes, bytearray)) else 0
        held = self._held[key]
        held[0] -= 1
        held[1] -= size
        self._bytes -= size
        if held[0] == 0:
            del self._held[key]  # the table holds only keys with items queued: bounded by maxlen
        return item

    def try_recv(self) -> T | None:
        """The oldest item, or ``None`` if there is none now."""
        if not self._q:  # empty now (an item pushed meanwhile is simply taken next time)
            return None
        with self._lock:
            return self._forget(self._q.popleft()) if self._q else None

    def recv(self, timeout: float | None = None, min_items: int = 1) -> T | None:
        """The oldest item, waiting up to ``timeout`` seconds (``None``: until one comes or the queue closes).

        ``min_items`` > 1 sleeps until that many items are queued (or the timeout, or close): a
        caller that knows it needs k more messages is woken once instead of k times. It still
        gets the oldest item (``None`` only if the queue is empty).
        """
        k = min(max(int(min_items), 1), self.maxlen)
        with self._lock:
            if len(self._q) < k and not self._closed:
                self._wants.append(k)
                self._wake_at = min(self._wants)
                try:
                    self._cond.wait_for(lambda: len(self._q) >= k or self._closed, timeout)
                finally:
                    self._wants.remove(k)
                    self._wake_at = min(self._wants) if self._wants else 1
            return self._forget(self._q.popleft()) if self._q else None

    def drain(self) -> list[T]:
        """Everything queued now, oldest first."""
        with self._cond:
            items = list(self._q)
            self._q.clear()
            self._held.clear()
            self._bytes = 0
            return items

    def __len__(self) -> int:
        return len(self._q)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop receiving (undeclares the subscriber) and wake any waiting :meth:`recv`."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Token(Protocol):
    """A declared liveliness token."""

    key: str

    def undeclare(self) -> None: ...


@runtime_checkable
class Bus(Protocol):
    """What the runtime needs of a transport."""

    def publish(self, key: str, payload: bytes, echo: bool = True) -> None:
        """Send ``payload`` on the concrete key ``key`` (to every intersecting subscription).
        ``echo=False``: not to this bus's own subscriptions (a sender that ignores its own
        messages saves their delivery: Zenoh's ``allowed_destination=REMOTE``)."""

    def subscribe(self, key_expr: str | Sequence[str], maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bytes]]:
        """A queue of ``(key, payload)`` for every publication matching ``key_expr`` (or any of
        several key expressions: one queue, one subscriber each, so a process is not sent what
        it would throw away)."""

    def declare_token(self, key: str) -> Token:
        """Announce liveliness at ``key`` until ``undeclare()``, :meth:`close`, or the process dies."""

    def watch_tokens(self, key_expr: str, maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bool]]:
        """A queue of ``(key, alive)``: first the tokens alive now, then every appearance and disappearance."""

    def close(self) -> None:
        """Undeclare everything and release the session; idempotent."""


# --------------------------------------------------------------------------- in-memory


class _MemoryToken:
    def __init__(self, bus: MemoryBus, key: str):
        self.key = key
        self._bus = bus
        self._alive = True

    def undeclare(self) -> None:
        if self._alive:
            self._alive = False
            self._bus._hub._drop_token(self)
            self._bus._tokens.discard(self)


class MemoryHub:
    """The shared medium of several :class:`MemoryBus` handles (one per simulated process)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[Subscription] = []
        self._watches: list[Subscription] = []
        self._tokens: dict[str, int] = {}  # key -> number of live tokens declared on it
        self._route: dict[str, list[Subscription]] = {}  # key -> matching subscriptions (cache)

    def _publish(self, key: str, payload: bytes, skip: set | None = None) -> None:
        route = self._route.get(key)
        if route is None:
            with self._lock:
                validate(key)
                route = self._route[key] = [s for s in self._subs if any(intersects(k, key) for k in s.key_exprs)]
        item = (key, payload)
        for s in route:
            if skip is None or s not in skip:
                s._push(item)

    def _add_sub(self, s: Subscription) -> None:
        with self._lock:
            self._subs.append(s)
            self._route.clear()

    def _remove_sub(self, s: Subscription) -> None:
        with self._lock:
            if s in self._subs:
                self._subs.remove(s)
                self._route.clear()

    def _add_token(self, t: _MemoryToken) -> None:
        with self._lock:
            n = self._tokens.get(t.key, 0)
            self._tokens[t.key] = n + 1
            if n == 0:
                self._notify(t.key, True)

    def _drop_token(self, t: _MemoryToken) -> None:
        with self._lock:
            n = self._tokens.get(t.key, 0) - 1
            if n <= 0:
                self._tokens.pop(t.key, None)
                self._notify(t.key, False)
            else:
                self._tokens[t.key] = n

    def _notify(self, key: str, alive: bool) -> None:
        for w in self._watches:
            if intersects(w.key_expr, key):
                w._push((key, alive))

    def _add_watch(self, w: Subscription) -> None:
        with self._lock:
            for key in sorted(self._tokens):
                if intersects(w.key_expr, key):
                    w._push((key, True))
            self._watches.append(w)

    def _remove_watch(self, w: Subscription) -> None:
        with self._lock:
            if w in self._watches:
                self._watches.remove(w)


class MemoryBus:
    """An in-process bus with Zenoh's semantics; give several the same :class:`MemoryHub` to
    simulate several processes (closing one makes its tokens vanish for the others)."""

    def __init__(self, hub: MemoryHub | None = None):
        self._hub = hub if hub is not None else MemoryHub()
        self._subs: set[Subscription] = set()
        self._tokens: set[_MemoryToken] = set()
        self._closed = False

    @property
    def hub(self) -> MemoryHub:
        return self._hub

    def _check(self) -> None:
        if self._closed:
            raise BusClosed("this MemoryBus is closed")

    def publish(self, key: str, payload: bytes, echo: bool = True) -> None:
        self._check()
        if type(payload) is not bytes:
            payload = bytes(payload)  # a bytearray could change under the receivers
        self._hub._publish(key, payload, None if echo else self._subs)

    def subscribe(self, key_expr: str | Sequence[str], maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bytes]]:
        self._check()
        s: Subscription = Subscription(key_expr, maxlen)
        s._on_close = lambda: (self._hub._remove_sub(s), self._subs.discard(s))
        self._subs.add(s)
        self._hub._add_sub(s)
        return s

    def declare_token(self, key: str) -> _MemoryToken:
        self._check()
        validate(key)
        t = _MemoryToken(self, key)
        self._tokens.add(t)
        self._hub._add_token(t)
        return t

    def watch_tokens(self, key_expr: str, maxlen: int = DEFAULT_MAXLEN) -> Subscription[tuple[str, bool]]:
        self._check()
        validate(key_expr)
        w: Subscription = Subscription(key_expr, maxlen)
        w._on_close = lambda: (self._hub._remove_watch(w), self._subs.discard(w))
        self._subs.add(w)
        self._hub._add_watch(w)
        return w

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for t in list(self._tokens):
            t.undeclare()
        for s in list(self._subs):
            s.close()

    def __enter__(self) -> MemoryBus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

"""One process's receiving end: its messages decoded and admitted, and who of the run is alive.

The UAV agent and the coordinator both read the bus through a :class:`Mailbox`. It holds the
subscription to the exact keys the process acts on (Zenoh drops anything else before it costs
us), the liveliness token the process declares and the watch on everyone else's, and the
:class:`fedmarl.screen.Screen` that decodes each payload and admits it only when it is this
run's, from the process its key names and within the protocol. What it refuses, and what the
bounded receive queue shed, is counted by reason in :attr:`Screen.drops`; a receiver adds its
own reasons (a row, a round, a barrier's tick) with :meth:`Screen.drop`.

Building a mailbox touches no network; :meth:`open` subscribes and declares the token, so a
process can be built, inspected and tested before it speaks.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any

from fedmarl import keys
from fedmarl.screen import Screen

__all__ = ["Mailbox"]


class Mailbox:
    """The subscription, the token, the watch and the screen of one process.

    Args:
        bus: an open bus (``fedmarl.bus.MemoryBus`` or ``fedmarl.zenoh_bus.ZenohBus``).
        run: the run id.
        me: this process's name (``coordinator`` or a UAV): its token, and whose echoes are skipped.
        subscriptions: the exact keys this process reads.
        screen: what admits a payload (``Screen(run, me, ...)``).
    """

    def __init__(self, bus, run: str, me: str, subscriptions: Sequence[str], screen: Screen):
        if screen.run != run or screen.me != me:
            raise ValueError(
                f"a mailbox of {me!r} in run {run!r} needs that screen, not {screen.me!r} of {screen.run!r}"
            )
        self.bus, self.run, self.me = bus, run, me
        self.screen = screen
        self._keys = list(subscriptions)
        self._queue = None
        self._watch = None
        self.token = None
        self._early: deque[tuple[str, bytes]] = deque()  # taken off the queue by wait()

    @property
    def is_open(self) -> bool:
        return self._queue is not None

    def open(self) -> Mailbox:
        """Subscribe, watch the run's tokens and declare ours (once; later calls do nothing)."""
        if self._queue is None:
            self._queue = self.bus.subscribe(self._keys)
            self._watch = self.bus.watch_tokens(keys.alive(self.run, "*"))
            self.token = self.bus.declare_token(keys.alive(self.run, self.me))
        return self

    def _need_open(self) -> None:
        if self._queue is None:
            raise RuntimeError(f"the mailbox of {self.me!r} is not open: call open() first")

    def wait(self, timeout: float, min_items: int = 1) -> None:
        """Block until ``min_items`` messages are queued or ``timeout`` passes (the idle wait of a
        process loop; what it takes off the queue comes first from :meth:`messages`)."""
        self._need_open()
        item = self._queue.recv(timeout, min_items=min_items)
        if item is not None:
            self._early.append(item)

    def messages(self) -> Iterator[tuple[int, Any]]:
        """``(payload bytes, message)`` of every admitted message queued now, in arrival order;
        refusals are counted in the screen, our own echoes skipped. Then takes the queue's shed
        count as the ``shed`` refusal."""
        self._need_open()
        early, queue, admit = self._early, self._queue, self.screen.admit
        while early or (item := queue.try_recv()) is not None:
            if early:
                item = early.popleft()
            key, data = item
            msg = admit(key, data)
            if msg is not None:
                yield len(data), msg
        self.screen.count_shed(queue.shed)

    def liveliness(self) -> Iterator[tuple[str, bool]]:
        """``(process name, alive)`` for each token change since the last call (our own included:
        a receiver may want to see its own token come and go on a flapping link)."""
        self._need_open()
        while (ev := self._watch.try_recv()) is not None:
            key, alive = ev
            yield key.rsplit("/", 1)[-1], alive

    @property
    def dropped(self) -> int:
        """How many messages were refused, all reasons together."""
        return self.screen.dropped

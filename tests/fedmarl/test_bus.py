"""The Bus contract, run against MemoryBus and ZenohBus alike (two handles = two "processes")."""

from __future__ import annotations

import threading
import time

import pytest

from fedmarl.bus import Bus, BusClosed, MemoryBus, MemoryHub, Subscription
from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports, make_zenoh_config, tcp_endpoint


class Pair:
    """Two connected bus handles and how long to let declarations propagate."""

    def __init__(self, kind: str):
        self.kind = kind
        if kind == "memory":
            hub = MemoryHub()
            self.a, self.b = MemoryBus(hub), MemoryBus(hub)
            self.settle_s = 0.0
        else:
            (port,) = free_tcp_ports(1)
            self.a = ZenohBus(listen=[tcp_endpoint(port)])
            self.b = ZenohBus(connect=[tcp_endpoint(port)])
            assert self.a.wait_for_peers(1, 10) and self.b.wait_for_peers(1, 10)
            self.settle_s = 0.3

    def settle(self) -> None:
        time.sleep(self.settle_s)

    def close(self) -> None:
        self.a.close()
        self.b.close()


@pytest.fixture(params=["memory", "zenoh"])
def pair(request):
    p = Pair(request.param)
    yield p
    p.close()


def _collect(sub: Subscription, n: int, timeout: float = 5.0) -> list:
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        item = sub.recv(timeout=0.05)
        if item is not None:
            out.append(item)
    return out


def test_both_implement_the_protocol(pair):
    assert isinstance(pair.a, Bus) and isinstance(pair.b, Bus)


def test_publish_reaches_matching_subscriptions_only(pair):
    s_all = pair.a.subscribe("fedmarl/r/**")
    s_state = pair.a.subscribe("fedmarl/r/state/*")
    s_other = pair.a.subscribe("fedmarl/other/**")
    pair.settle()
    pair.b.publish("fedmarl/r/state/u1", b"one")
    pair.b.publish("fedmarl/r/ctl/stop", b"two")
    assert _collect(s_all, 2) == [("fedmarl/r/state/u1", b"one"), ("fedmarl/r/ctl/stop", b"two")]
    assert _collect(s_state, 1) == [("fedmarl/r/state/u1", b"one")]
    assert s_other.recv(timeout=0.2) is None


def test_one_queue_over_several_key_expressions(pair):
    sub = pair.a.subscribe(["fedmarl/r/state/*", "fedmarl/r/ctl/*"])
    assert sub.key_exprs == ("fedmarl/r/state/*", "fedmarl/r/ctl/*")
    pair.settle()
    pair.b.publish("fedmarl/r/state/u1", b"one")
    pair.b.publish("fedmarl/r/fed/up/g/u1", b"not for us")
    pair.b.publish("fedmarl/r/ctl/stop", b"two")
    # Order holds per key expression, not across them (one Zenoh subscriber each).
    assert sorted(_collect(sub, 2)) == [("fedmarl/r/ctl/stop", b"two"), ("fedmarl/r/state/u1", b"one")]
    assert sub.recv(timeout=0.2) is None
    sub.close()  # every underlying subscriber goes
    pair.b.publish("fedmarl/r/ctl/stop", b"late")
    assert sub.recv(timeout=0.2) is None
    with pytest.raises(ValueError):
        pair.a.subscribe([])


def test_a_session_hears_itself(pair):
    s = pair.a.subscribe("fedmarl/r/state/*")
    pair.a.publish("fedmarl/r/state/me", b"x")
    assert _collect(s, 1) == [("fedmarl/r/state/me", b"x")]


def test_without_echo_only_the_others_hear_it(pair):
    mine, theirs = pair.a.subscribe("fedmarl/r/state/*"), pair.b.subscribe("fedmarl/r/state/*")
    pair.settle()
    pair.a.publish("fedmarl/r/state/me", b"quiet", echo=False)
    pair.a.publish("fedmarl/r/state/me", b"loud")
    # two publishers under the hood: no order between them
    assert sorted(_collect(theirs, 2)) == [("fedmarl/r/state/me", b"loud"), ("fedmarl/r/state/me", b"quiet")]
    assert _collect(mine, 1) == [("fedmarl/r/state/me", b"loud")]
    time.sleep(pair.settle_s)
    assert mine.try_recv() is None


def test_order_is_kept_per_publisher(pair):
    s = pair.a.subscribe("fedmarl/r/state/u")
    pair.settle()
    for i in range(200):
        pair.b.publish("fedmarl/r/state/u", i.to_bytes(2, "little"))
    got = [int.from_bytes(p, "little") for _, p in _collect(s, 200)]
    assert got == list(range(200))


def test_queue_is_bounded_and_counts_what_it_sheds(pair):
    """A flood on one key fills only that key's share (its newest are shed); another key's
    messages still get in; the whole queue keeps its newest within maxlen."""
    s = pair.a.subscribe("fedmarl/r/*", maxlen=16)
    assert s.per_key == 4
    pair.settle()
    n = 5000
    for i in range(n):
        pair.b.publish("fedmarl/r/flood", i.to_bytes(4, "little"))
    pair.b.publish("fedmarl/r/quiet", b"me too")
    deadline = time.monotonic() + 10
    while s.received < n + 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.received == n + 1
    assert len(s) == 5 and s.shed == n - 4
    got = s.drain()
    assert [int.from_bytes(p, "little") for k, p in got if k.endswith("flood")] == [0, 1, 2, 3]
    assert ("fedmarl/r/quiet", b"me too") in got
    # Many keys: the whole queue holds maxlen items, the oldest go first.
    for i in range(40):
        pair.b.publish(f"fedmarl/r/k{i}", b"x")
    deadline = time.monotonic() + 10
    while s.received < n + 41 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [k for k, _ in s.drain()] == [f"fedmarl/r/k{i}" for i in range(24, 40)]


def test_queue_is_bounded_in_bytes_per_key_and_in_all():
    from fedmarl.bus import Subscription

    s = Subscription("fedmarl/r/*", maxlen=100, per_key_bytes=1000, max_bytes=2500)
    for _i in range(5):
        s._push(("fedmarl/r/big", bytes(400)))  # two fit the key's 1000 bytes
    assert len(s) == 2 and s.shed == 3
    s._push(("fedmarl/r/huge", bytes(5000)))  # more than a key may hold: never queued
    assert len(s) == 2 and s.shed == 4
    for k in ("a", "b", "c"):
        s._push((f"fedmarl/r/{k}", bytes(600)))  # 800 + 1800 > 2500: the oldest go
    assert [k for k, _ in s.drain()] == ["fedmarl/r/big", "fedmarl/r/a", "fedmarl/r/b", "fedmarl/r/c"]
    assert s.shed == 5
    s._push(("fedmarl/r/big", bytes(400)))  # drained: the key has its share again
    assert len(s) == 1 and s._bytes == 400 and s._held == {"fedmarl/r/big": [1, 400]}
    assert s.try_recv() is not None and s._held == {} and s._bytes == 0


def test_recv_blocks_until_a_message_and_times_out(pair):
    s = pair.a.subscribe("fedmarl/r/x")
    pair.settle()
    t0 = time.monotonic()
    assert s.recv(timeout=0.1) is None
    assert time.monotonic() - t0 >= 0.09
    threading.Timer(0.1, lambda: pair.b.publish("fedmarl/r/x", b"late")).start()
    assert s.recv(timeout=5) == ("fedmarl/r/x", b"late")
    assert s.try_recv() is None


def test_closing_a_subscription_wakes_recv_and_stops_delivery(pair):
    s = pair.a.subscribe("fedmarl/r/y")
    threading.Timer(0.1, s.close).start()
    assert s.recv(timeout=5) is None and s.closed
    pair.b.publish("fedmarl/r/y", b"after")
    time.sleep(pair.settle_s)
    assert s.try_recv() is None


def test_tokens_history_appear_and_vanish(pair):
    t1 = pair.b.declare_token("fedmarl/r/alive/u1")
    pair.settle()
    w = pair.a.watch_tokens("fedmarl/r/alive/*")
    assert w.recv(timeout=5) == ("fedmarl/r/alive/u1", True)  # already present: history
    t2 = pair.b.declare_token("fedmarl/r/alive/u2")
    assert w.recv(timeout=5) == ("fedmarl/r/alive/u2", True)
    pair.b.declare_token("fedmarl/r/other/u3")  # not watched
    t1.undeclare()
    assert w.recv(timeout=5) == ("fedmarl/r/alive/u1", False)
    pair.b.close()  # closing the owner makes its tokens vanish
    assert w.recv(timeout=5) == ("fedmarl/r/alive/u2", False)
    assert w.recv(timeout=0.3) is None
    t2.undeclare()  # harmless after close


def test_closed_bus_refuses_work_and_close_is_idempotent(pair):
    pair.b.close()
    pair.b.close()
    with pytest.raises(BusClosed):
        pair.b.publish("fedmarl/r/x", b"x")
    with pytest.raises(BusClosed):
        pair.b.subscribe("fedmarl/r/x")


def test_invalid_key_expressions_are_rejected(pair):
    with pytest.raises(ValueError):
        pair.a.subscribe("fedmarl//x")
    with pytest.raises(ValueError):
        pair.a.declare_token("a/**/**")


def test_memory_bus_delivers_across_threads():
    bus = MemoryBus()
    s = bus.subscribe("k/*")
    got = []
    t = threading.Thread(target=lambda: got.extend(_collect(s, 100)))
    t.start()
    for i in range(100):
        bus.publish(f"k/{i}", b"p")
    t.join(5)
    assert len(got) == 100
    bus.close()


def test_zenoh_config_defaults_and_pass_through(tmp_path):
    import json

    conf = make_zenoh_config(listen=["tcp/127.0.0.1:1"], lease_ms=700)
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 700
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    user = tmp_path / "z.json5"
    user.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    conf = make_zenoh_config(zenoh_config=str(user), shared_memory=True)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True  # the user's choice stands
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is True

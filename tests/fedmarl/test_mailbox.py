"""The one mailbox of every process (fedmarl.mailbox) and the typed control records (fedmarl.wire)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fedmarl import keys, wire
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.mailbox import Mailbox
from fedmarl.screen import COORDINATOR_KINDS, MEMBER_KINDS, Screen, control_problem

RUN, W = "r1", 2
NAMES = ["u0", "u1"]
WHERE = {"uav": "u0", "epoch": 1, "tick": 5, "e_done": 3, "next_round": 2, "next_episode": [4, 4]}


class _CountingBus(MemoryBus):
    def __init__(self, hub):
        super().__init__(hub)
        self.calls: list[str] = []

    def subscribe(self, key_expr, maxlen=1024):
        self.calls.append("subscribe")
        return super().subscribe(key_expr, maxlen)

    def declare_token(self, key):
        self.calls.append("token")
        return super().declare_token(key)

    def watch_tokens(self, key_expr, maxlen=1024):
        self.calls.append("watch")
        return super().watch_tokens(key_expr, maxlen)


def _coordinator_box(bus):
    return Mailbox(
        bus, RUN, keys.COORDINATOR, [keys.ctl_from(RUN, u) for u in NAMES], Screen(RUN, keys.COORDINATOR, NAMES, W)
    )


def _ready(sender="u0", **change):
    return wire.encode(wire.Control.of(RUN, sender, wire.Ready(**{**WHERE, "uav": sender, **change})))


def test_a_mailbox_touches_no_network_until_it_is_opened():
    bus = _CountingBus(MemoryHub())
    box = _coordinator_box(bus)
    assert bus.calls == [] and not box.is_open
    with pytest.raises(RuntimeError, match="not open: call open"):
        list(box.messages())
    box.open().open()  # once
    assert sorted(bus.calls) == ["subscribe", "token", "watch"]


def test_it_admits_the_run_s_messages_and_counts_every_refusal_by_reason():
    hub = MemoryHub()
    box = _coordinator_box(MemoryBus(hub)).open()
    peer = MemoryBus(hub)
    good = _ready()
    peer.publish(keys.ctl(RUN, "u0", "ready"), good)
    peer.publish(keys.ctl(RUN, "u1", "ready"), _ready("u0"))  # u0's ack on u1's key
    peer.publish(keys.ctl(RUN, "u0", "ready"), good[:-3])  # cut
    peer.publish(keys.ctl(RUN, "u0", "ready"), _ready(epoch=-1))  # a negative counter
    other = wire.encode(wire.Control.of("r2", "u0", wire.Ready(**WHERE)))
    peer.publish(keys.ctl(RUN, "u0", "ready"), other)  # another run's, on our key
    got = list(box.messages())
    assert len(got) == 1 and got[0][0] == len(good)
    assert got[0][1].record() == wire.Ready(**WHERE)
    assert dict(box.screen.drops) == {"sender": 1, "malformed": 1, "protocol": 1, "run": 1}, box.screen.drops
    assert box.dropped == 4


def test_it_reports_who_comes_and_goes():
    hub = MemoryHub()
    box = _coordinator_box(MemoryBus(hub)).open()
    peer = MemoryBus(hub)
    peer.declare_token(keys.alive(RUN, "u1"))
    assert ("u1", True) in list(box.liveliness())
    peer.close()
    assert list(box.liveliness()) == [("u1", False)]


def test_wait_keeps_what_it_took_for_the_next_drain():
    hub = MemoryHub()
    box = _coordinator_box(MemoryBus(hub)).open()
    MemoryBus(hub).publish(keys.ctl(RUN, "u0", "ready"), _ready())
    box.wait(1.0)
    assert [m.record().KIND for _, m in box.messages()] == ["ready"]


@pytest.mark.parametrize(
    "record",
    [
        wire.Poll(),
        wire.Pause(reason="lost u1"),
        wire.Stop(),
        wire.Bye(status="completed"),
        wire.Start(epoch=2, members=["u0", "u1"], tick=9, e_done=4, next_round=3, next_episode=[5, 5]),
        wire.Start(epoch=2, members=["u0"], tick=9, e_done=4, next_round=3, next_episode=[5, 5], global_round=2),
        wire.Ready(**WHERE),
        wire.Halted(reason="pause", **WHERE),
        wire.Started(uav="u0", epoch=1),
        wire.Done(status="completed", comm=[{"src": "u1", "sent": 3}], dropped={"shed": 2}, run_wall_s=1.5, **WHERE),
    ],
)
def test_every_record_survives_the_wire_and_passes_the_receiver_s_check(record):
    sender = keys.COORDINATOR if record.FROM_COORDINATOR else "u0"
    msg = wire.decode(wire.encode(wire.Control.of(RUN, sender, record)))
    assert msg.kind == record.KIND and msg.record() == record
    assert control_problem(msg, W, NAMES) is None


def test_the_receiver_s_tables_are_the_records_fields():
    for table, side in ((COORDINATOR_KINDS, True), (MEMBER_KINDS, False)):
        kinds = {k for k, c in wire.CONTROL_RECORDS.items() if c.FROM_COORDINATOR == side}
        assert set(table) == kinds
        for kind, (need, opt) in table.items():
            cls = wire.CONTROL_RECORDS[kind]
            names = {cls.data_key(f) for f in dataclasses.fields(cls)}
            assert set(need) | set(opt) == names and not set(need) & set(opt)
    # A required field missing, or a mistyped one, is refused, naming it.
    start = wire.Start(epoch=1, members=["u0"], tick=0, e_done=0, next_round=1, next_episode=[0, 0]).to_data()
    for k in start:
        bad = wire.Control(
            run=RUN, sender=keys.COORDINATOR, kind="start", data={x: v for x, v in start.items() if x != k}
        )
        assert k in control_problem(bad, W, NAMES)
        with pytest.raises(wire.WireError, match=k):
            bad.record()
    wrong = wire.Control(run=RUN, sender=keys.COORDINATOR, kind="start", data={**start, "next_episode": [0]})
    assert "next_episode" in control_problem(wrong, W, NAMES)
    with pytest.raises(wire.WireError, match="not one of"):
        wire.Control(run=RUN, sender="u0", kind="membership", data={}).record()


def test_an_optional_field_without_a_value_stays_off_the_wire():
    assert wire.Pause().to_data() == {} and wire.Pause(reason="x").to_data() == {"reason": "x"}
    start = wire.Start(epoch=1, members=["u0"], tick=0, e_done=0, next_round=1, next_episode=[0, 0], global_round=4)
    assert start.to_data()["global"] == 4 and "global_round" not in start.to_data()
    assert np.array_equal(wire.Start.from_data(start.to_data()).next_episode, [0, 0])

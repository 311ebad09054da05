"""The in-process receivers of one message (``fedmarl debug``) decode and check it once
(fedmarl.screen's memo): each still gets what it alone would get, and counts its refusals."""

import numpy as np

from fedmarl import keys, screen, wire
from fedmarl.screen import Screen

RUN = "m"
NAMES = ["a", "b", "c"]
SHAPES = {j: ((2, 5), (2, 4), (2, 2)) for j in range(3)}


def _screen(me):
    return Screen(RUN, me, NAMES, worlds=2, shapes=SHAPES, pos_limit=10.0, row_dim=5)


def _state(sender, x=0.0, tick=1):
    s = np.zeros((2, 5))
    s[:, 0] = x
    return wire.encode(
        wire.StateMsg(
            run=RUN,
            sender=sender,
            tick=tick,
            epoch=0,
            state=s,
            obs=np.zeros((2, 4), np.float32),
            action=np.zeros((2, 2), np.float32),
        )
    )


def test_one_bytes_object_is_decoded_once_and_each_receiver_judges_it_alike():
    rb, rc = _screen("b"), _screen("c")
    good, far = _state("a"), _state("a", x=1e3)
    mb, mc = rb.admit(keys.state(RUN, "a"), good), rc.admit(keys.state(RUN, "a"), good)
    assert mb is mc  # decoded once: the same (read-only) message
    twin = good[:1] + good[1:]  # equal bytes, another object: decoded on its own
    assert twin is not good and twin == good
    fresh = rb.admit(keys.state(RUN, "a"), twin)
    assert fresh is not mb
    assert fresh.state.tobytes() == mb.state.tobytes() and not mb.state.flags.writeable
    for r in (rb, rc):
        assert r.state(mb, 0, 0, 1, True, None)
    m_far = rb.admit(keys.state(RUN, "a"), far)
    assert rc.admit(keys.state(RUN, "a"), far) is m_far
    for r in (rb, rc):  # refused by each, and counted by each
        assert not r.state(m_far, 0, 0, 1, True, None)
        assert r.drops["bounds"] == 1 and "beyond" in r.last_reason
    # A screen with other parameters does not take the remembered verdict.
    loose = Screen(RUN, "c", NAMES, worlds=2, shapes=SHAPES, pos_limit=1e4, row_dim=5)
    assert loose.state(m_far, 0, 0, 1, True, None) and not loose.drops


def test_malformed_bytes_are_refused_by_every_receiver():
    bad = b"\x81\xa1v\x09"
    rs = [_screen(n) for n in ("b", "c")]
    for r in rs:
        assert r.admit(keys.state(RUN, "a"), bad) is None and r.drops["malformed"] == 1
    assert len(screen._decoded) <= screen._MEMO and len(screen._checked) <= screen._MEMO

"""The wire codec: round trips, zero-copy arrays, strict validation, and a fuzzed decoder."""

from __future__ import annotations

import random

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fedmarl import wire
from fedmarl.wire import WireError


def test_samples_cover_every_message_type():
    assert {type(m) for m in wire.SAMPLE_MESSAGES} == set(wire.MESSAGE_TYPES.values())


@pytest.mark.parametrize("msg", wire.SAMPLE_MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = wire.encode(msg)
    assert isinstance(data, bytes)
    back = wire.decode(data)
    assert type(back) is type(msg)
    assert back == msg
    assert wire.encode(back) == data  # canonical: re-encoding gives the same bytes


def test_every_message_is_a_plain_msgpack_map_with_header():
    for msg in wire.SAMPLE_MESSAGES:
        m = msgpack.unpackb(wire.encode(msg))
        assert m["v"] == wire.VERSION and m["type"] == msg.TYPE
        assert m["run"] == msg.run and m["sender"] == msg.sender


def test_state_arrays_are_zero_copy_read_only_views():
    msg = wire.SAMPLE_MESSAGES[0]
    data = wire.encode(msg)
    back = wire.decode(data)
    assert not back.state.flags.owndata and not back.state.flags.writeable
    assert back.state.dtype == np.float64 and back.obs.dtype == np.float32
    # The array's memory is the bytes object msgpack produced from the payload: no copy by us.
    base = back.state
    while isinstance(base, np.ndarray):
        base = base.base
    assert isinstance(base, bytes) and len(base) == back.state.nbytes


def test_encode_converts_to_the_schema_dtypes():
    m = wire.StateMsg(
        run="r", sender="s", tick=1, state=np.ones((2, 3), np.float32), obs=np.ones((2, 4)), action=[[0.5], [1.0]]
    )
    back = wire.decode(wire.encode(m))
    assert back.state.dtype == np.float64 and back.obs.dtype == np.float32 and back.action.dtype == np.float32
    np.testing.assert_array_equal(back.action, [[0.5], [1.0]])


def test_non_contiguous_and_big_endian_arrays_round_trip():
    a = np.arange(24, dtype=">f4").reshape(4, 6)[:, ::2]
    m = wire.LocalUpdate(run="r", sender="s", group="g", round=0, samples=1, params={"w": a})
    back = wire.decode(wire.encode(m))
    np.testing.assert_array_equal(back.params["w"], a)
    assert back.params["w"].dtype == np.dtype("<f4")


_dtypes = st.sampled_from(list(wire.DTYPES.values()))


@settings(max_examples=60, deadline=None)
@given(
    st.dictionaries(
        st.text(min_size=1, max_size=12),
        hnp.arrays(_dtypes, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5)),
        max_size=4,
    ),
    st.integers(0, 2**40),
    st.integers(0, 2**31),
)
def test_update_round_trip_over_generated_arrays(params, rnd, samples):
    m = wire.LocalUpdate(run="run-1", sender="defender_0", group="defender", round=rnd, samples=samples, params=params)
    back = wire.decode(wire.encode(m))
    assert back == m
    for k, a in params.items():
        assert back.params[k].dtype == a.dtype.newbyteorder("<") and back.params[k].shape == a.shape


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 16), st.integers(1, 12), st.integers(0, 30), st.integers(1, 4), st.booleans())
def test_state_round_trip_over_generated_shapes(w, d, obs_dim, act_dim, with_obs):
    rng = np.random.default_rng(w * 100 + d)
    m = wire.StateMsg(
        run="r",
        sender="u",
        tick=w * d,
        epoch=3,
        state=rng.standard_normal((w, d)),
        obs=rng.standard_normal((w, obs_dim)).astype(np.float32) if with_obs else None,
        action=rng.standard_normal((w, act_dim)).astype(np.float32),
    )
    assert wire.decode(wire.encode(m)) == m


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(st.text(min_size=1, max_size=30), st.dictionaries(st.text(max_size=10), _json, max_size=5))
def test_control_round_trip_over_generated_data(kind, data):
    m = wire.Control(run="r", sender="coordinator", kind=kind, data=data)
    try:
        encoded = wire.encode(m)
    except WireError as e:
        assert "nested deeper" in str(e)
        return
    assert wire.decode(encoded) == m


def _raw(msg) -> dict:
    """The map of an encoded message without its crc entry (so that a changed field reaches the
    field validators instead of failing the checksum)."""
    m = msgpack.unpackb(wire.encode(msg))
    m.pop("crc")
    return m


def _bad(m: dict) -> bytes:
    return msgpack.packb(m, use_bin_type=True)


def test_decode_rejects_each_kind_of_malformed_input():
    state = _raw(wire.SAMPLE_MESSAGES[0])
    good = wire.encode(wire.SAMPLE_MESSAGES[0])
    cases = {
        "truncated": good[: len(good) // 2],
        "empty": b"",
        "not a map": msgpack.packb([1, 2, 3]),
        "wrong version": _bad({**state, "v": 2}),
        "no version": _bad({k: v for k, v in state.items() if k != "v"}),
        "unknown type": _bad({**state, "type": "nope"}),
        "missing field": _bad({k: v for k, v in state.items() if k != "tick"}),
        "wrong field type": _bad({**state, "tick": "7"}),
        "bool for int": _bad({**state, "tick": True}),
        "negative tick": _bad({**state, "tick": -1}),
        "wrong dtype name": _bad({**state, "state": ["complex128", state["state"][1], state["state"][2]]}),
        "dtype of the wrong field type": _bad({**state, "state": ["float32", [4, 10], state["state"][2]]}),
        "shape/bytes mismatch": _bad({**state, "state": ["float64", [4, 6], state["state"][2]]}),
        "negative dim": _bad({**state, "state": ["float64", [-4, -5], state["state"][2]]}),
        "data not bytes": _bad({**state, "state": ["float64", [1, 1], "abcdefgh"]}),
        "worlds differ": _bad({**state, "obs": ["float32", [2, 24], state["obs"][2]]}),
        "ext type": msgpack.packb({**state, "run": msgpack.ExtType(5, b"x")}, use_bin_type=True),
        "trailing bytes": good + b"\x00",
        "empty sender": _bad({**state, "sender": ""}),
    }
    for name, data in cases.items():
        with pytest.raises(WireError):
            wire.decode(data)
            pytest.fail(f"accepted: {name}")


def test_decode_rejects_oversized_and_non_bytes():
    data = wire.encode(wire.SAMPLE_MESSAGES[2])
    with pytest.raises(WireError, match="exceeds"):
        wire.decode(data, max_bytes=len(data) - 1)
    assert wire.decode(data, max_bytes=len(data)) == wire.SAMPLE_MESSAGES[2]
    with pytest.raises(WireError):
        wire.decode("not bytes")  # type: ignore[arg-type]


def test_encode_rejects_what_decode_would():
    with pytest.raises(WireError, match="dtype"):
        wire.encode(
            wire.LocalUpdate(
                run="r", sender="s", group="g", round=0, samples=1, params={"w": np.zeros(2, np.complex64)}
            )
        )
    with pytest.raises(WireError, match="sender"):
        wire.encode(wire.StateMsg(run="r", sender="", tick=0, state=np.zeros((1, 1))))
    with pytest.raises(WireError, match="cannot go on the wire"):
        wire.encode(wire.Control(run="r", sender="s", kind="k", data={"x": object()}))
    with pytest.raises(WireError):
        wire.encode("hello")


def test_control_accepts_numpy_scalars_and_tuples():
    m = wire.Control(run="r", sender="s", kind="k", data={"n": np.int64(3), "xs": (1, 2), "f": np.float32(0.5)})
    back = wire.decode(wire.encode(m))
    assert back.data == {"n": 3, "xs": [1, 2], "f": 0.5}
    assert type(back.data["n"]) is int


def _mutations(rng: random.Random, seeds: list[bytes]):
    """Random byte strings and mutated valid messages."""
    for i in range(10_000):
        r = i % 5
        if r == 0:
            yield bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 64)))
            continue
        data = bytearray(rng.choice(seeds))
        if r == 1:  # flip bits
            for _ in range(rng.randrange(1, 8)):
                j = rng.randrange(len(data))
                data[j] ^= 1 << rng.randrange(8)
        elif r == 2:  # truncate or extend
            data = data[: rng.randrange(len(data))] if rng.random() < 0.7 else data + bytes(rng.randrange(1, 9))
        elif r == 3:  # overwrite a byte with a msgpack type marker
            j = rng.randrange(len(data))
            data[j] = rng.choice(
                [
                    0xC0,
                    0xC1,
                    0xC2,
                    0xC4,
                    0xC5,
                    0xC6,
                    0xC7,
                    0xCC,
                    0xD0,
                    0xD9,
                    0xDC,
                    0xDE,
                    0xDF,
                    0x90,
                    0x80,
                    0xA0,
                    0xFF,
                    0x7F,
                ]
            )
        else:  # splice two messages
            other = rng.choice(seeds)
            a, b = rng.randrange(len(data)), rng.randrange(len(other))
            data = data[:a] + other[b:]
        yield bytes(data)


def test_fuzz_decode_raises_only_wire_error():
    rng = random.Random(1234)
    seeds = [wire.encode(m) for m in wire.SAMPLE_MESSAGES]
    ok = bad = 0
    for data in _mutations(rng, seeds):
        try:
            wire.decode(data)
            ok += 1
        except WireError:
            bad += 1
    assert ok + bad == 10_000
    assert bad > 5_000  # the mutations really are mostly invalid


def _structural_mutants(rng: random.Random):
    values = [
        None,
        True,
        -1,
        0,
        2**63 - 1,
        1.5,
        float("nan"),
        "",
        "x" * 300,
        b"",
        b"\x00" * 8,
        [],
        [1],
        {},
        {"a": 1},
        ["float64", [1], b"\x00" * 8],
        ["float32", [2, 2], b"\x00" * 4],
        ["int8", "bad", b""],
    ]
    seeds = [_raw(m) for m in wire.SAMPLE_MESSAGES]
    for _ in range(3_000):
        m = dict(rng.choice(seeds))
        key = rng.choice(list(m))
        if rng.random() < 0.2:
            del m[key]
        else:
            m[key] = rng.choice(values)
        yield _bad(m)


def test_fuzz_structure_raises_only_wire_error():
    rng = random.Random(99)
    for data in _structural_mutants(rng):
        try:
            msg = wire.decode(data)
        except WireError:
            continue
        # Whatever decodes must re-encode to something that decodes to the same message.
        assert wire.decode(wire.encode(msg)) == msg


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_decode_random_bytes_property(data):
    try:
        wire.decode(data)
    except WireError:
        pass


def test_messages_built_as_docs_wire_md_says_decode():
    """A third party with plain msgpack, following docs/wire.md, is understood."""
    a = np.arange(6, dtype=np.float64).reshape(3, 2)
    arr = [a.dtype.name, list(a.shape), np.ascontiguousarray(a, a.dtype.newbyteorder("<")).tobytes()]
    state = msgpack.packb(
        {
            "v": 1,
            "type": "state",
            "run": "default",
            "sender": "my-tool",
            "tick": 4,
            "epoch": 0,
            "state": arr,
            "extra_field": "ignored",
        },
        use_bin_type=True,
    )
    m = wire.decode(state)
    assert isinstance(m, wire.StateMsg) and m.tick == 4 and m.obs is None
    np.testing.assert_array_equal(m.state, a)
    # Fields of earlier drafts (a state's `reward`, an update's `stats`, a global's `adopt_tick`)
    # are unknown keys now: ignored, like any other. The `metrics` type is gone: refused.
    old = msgpack.packb(
        {
            "v": 1,
            "type": "state",
            "run": "default",
            "sender": "my-tool",
            "tick": 4,
            "epoch": 0,
            "state": arr,
            "reward": ["float64", [3], b"\x00" * 24],
        },
        use_bin_type=True,
    )
    assert wire.decode(old) == m and not hasattr(wire.decode(old), "reward")
    g = _raw(wire.SAMPLE_MESSAGES[3])
    assert wire.decode(msgpack.packb({**g, "adopt_tick": 905}, use_bin_type=True)) == wire.SAMPLE_MESSAGES[3]
    u = _raw(wire.SAMPLE_MESSAGES[2])
    assert wire.decode(msgpack.packb({**u, "stats": {"x": 1.0}}, use_bin_type=True)) == wire.SAMPLE_MESSAGES[2]
    metrics = msgpack.packb(
        {"v": 1, "type": "metrics", "run": "default", "sender": "my-tool", "tick": 0, "values": {"battery": 0.93}},
        use_bin_type=True,
    )
    with pytest.raises(WireError, match="unknown message type"):
        wire.decode(metrics)
    # And what fedmarl sends reads back with the doc's recipe.
    raw = msgpack.unpackb(wire.encode(wire.SAMPLE_MESSAGES[0]))
    dtype, shape, data = raw["state"]
    np.testing.assert_array_equal(
        np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape), wire.SAMPLE_MESSAGES[0].state
    )


# ---------------------------------------------------------------------------- real corrupted bytes


@pytest.mark.parametrize("msg", wire.SAMPLE_MESSAGES, ids=lambda m: f"{type(m).__name__}")
def test_every_bit_flip_and_every_cut_of_a_message_fails_to_decode(msg):
    """The payloads fedmarl sends, damaged for real: each single flipped bit (as
    FaultModel.corrupt_payload flips one) and each truncation raises WireError, and nothing else;
    nothing damaged decodes to other values."""
    data = wire.encode(msg)
    accepted, other = [], []
    for bit in range(len(data) * 8):
        bad = bytearray(data)
        bad[bit >> 3] ^= 1 << (bit & 7)
        try:
            back = wire.decode(bytes(bad))
        except WireError:
            continue
        except Exception as exc:  # noqa: BLE001 - the point: nothing but WireError
            other.append((bit, repr(exc)))
            continue
        accepted.append((bit, back))
    assert not other, other[:5]
    # A flip may land in the bytes of the "crc" key itself: the entries are intact, so the
    # message is the one sent (read unchecked, like a third party's map without it).
    assert all(back == msg for _, back in accepted), [b for b, back in accepted if back != msg][:5]
    assert all(bit >= (len(data) - 9) * 8 for bit, _ in accepted)
    for n in range(len(data)):
        with pytest.raises(WireError):
            wire.decode(data[:n])


def test_the_fault_models_corruption_of_real_payloads_is_refused():
    from fedmarl.faults import FaultModel, FaultsConfig, LinkFaults

    fm = FaultModel(5, FaultsConfig(team=LinkFaults(corrupt_p=1.0)))
    seen = 0
    for msg in wire.SAMPLE_MESSAGES:
        data = wire.encode(msg)
        for i in range(200):
            bad = fm.corrupt_payload(type(msg).__name__, "b", "team", i, data)
            assert bad != data
            try:
                assert wire.decode(bad) == msg  # only a flip in the crc key's own bytes reads
            except WireError:
                seen += 1
    assert seen > 0.95 * 200 * len(wire.SAMPLE_MESSAGES)


def test_a_crc_entry_that_is_not_last_or_not_an_int_is_refused():
    m = msgpack.unpackb(wire.encode(wire.SAMPLE_MESSAGES[1]))
    crc = m.pop("crc")
    assert wire.decode(_bad({**m, "crc": crc})) == wire.SAMPLE_MESSAGES[1]  # the same bytes as sent
    with pytest.raises(WireError, match="last"):
        wire.decode(_bad({"crc": crc, **m}))
    with pytest.raises(WireError, match="crc"):
        wire.decode(_bad({**m, "crc": "x"}))
    assert wire.decode(_bad(m)) == wire.SAMPLE_MESSAGES[1]  # none: a third party's map, unchecked


def _summary(**kw):
    s = {"episodes": 20, "tick": 410, "updates": 37, "values": {"critic_loss": 0.25, "q1": -3.5}}
    s.update(kw)
    return s


@pytest.mark.parametrize(
    "summary, why",
    [
        (_summary(values={f"s{i}": 1.0 for i in range(wire.MAX_LEARNER_VALUES + 1)}), "at most"),
        (_summary(values={"loss": float("nan")}), "finite"),
        (_summary(values={"loss": float("inf")}), "finite"),
        (_summary(values={"loss": "high"}), "finite"),
        (_summary(values={"a b": 1.0}), "names"),
        (_summary(values={"x" * 65: 1.0}), "names"),
        (_summary(updates=-1), "updates"),
        (_summary(episodes=1.5), "episodes"),
        ({"episodes": 1, "tick": 1, "values": {}}, "episodes, tick, updates and values"),
        (_summary(extra=1), "episodes, tick, updates and values"),
    ],
)
def test_a_learner_summary_is_bounded_and_checked_both_ways(summary, why):
    """The summary a learning UAV sends with its episode reports: three counters and a few
    finite numbers under short names, refused by the encoder and, from a third party, the decoder."""
    msg = wire.EpisodeReport(run="r", sender="defender_0", rows=[], learner=summary)
    with pytest.raises(WireError, match=why):
        wire.encode(msg)
    raw = {"v": 1, "type": "episodes", "run": "r", "sender": "defender_0", "rows": [], "learner": summary}
    with pytest.raises(WireError, match=why):
        wire.decode(msgpack.packb(raw, use_bin_type=True))


def test_a_report_without_a_learner_summary_has_no_learner_key():
    msg = wire.EpisodeReport(run="r", sender="defender_0", rows=[{"world": 0}])
    assert "learner" not in msgpack.unpackb(wire.encode(msg))
    assert wire.decode(wire.encode(msg)).learner is None

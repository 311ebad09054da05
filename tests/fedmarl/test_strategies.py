"""Aggregation strategies against numpy references; rejection of bad updates; order independence."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fedmarl.strategies import Update, aggregate, fedavg, fedavgm, median, trimmed_mean, validate

SHAPES = {"w": (3, 4), "b": (4,)}


def _updates(n: int, seed: int = 0, weights=None) -> list[Update]:
    rng = np.random.default_rng(seed)
    ws = weights if weights is not None else rng.integers(1, 1000, n)
    return [
        Update({k: rng.standard_normal(s).astype(np.float32) for k, s in SHAPES.items()}, float(ws[i]), sender=f"u{i}")
        for i in range(n)
    ]


_finite32 = st.floats(-1e3, 1e3, width=32)


@st.composite
def update_lists(draw):
    n = draw(st.integers(1, 7))
    shape = draw(hnp.array_shapes(min_dims=1, max_dims=3, max_side=4))
    ups = []
    for i in range(n):
        a = draw(hnp.arrays(np.float32, shape, elements=_finite32))
        b = draw(hnp.arrays(np.float32, (2,), elements=_finite32))
        w = draw(st.floats(0.5, 1e4))
        ups.append(Update({"a": a, "b": b}, w, sender=draw(st.sampled_from(["x", "y", "z", "w"])) + str(i)))
    return ups


@settings(max_examples=80, deadline=None)
@given(update_lists())
def test_fedavg_matches_numpy_weighted_average(ups):
    res = fedavg(ups)
    assert res.rejected == [] and sorted(res.accepted) == list(range(len(ups)))
    w = [u.weight for u in ups]
    for k in ("a", "b"):
        ref = np.average(np.stack([u.params[k] for u in ups]).astype(np.float64), axis=0, weights=w)
        assert res.params[k].dtype == np.float32
        np.testing.assert_allclose(res.params[k], ref, rtol=1e-5, atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(update_lists())
def test_median_matches_numpy(ups):
    res = median(ups)
    for k in ("a", "b"):
        ref = np.median(np.stack([u.params[k] for u in ups]), axis=0)
        np.testing.assert_allclose(res.params[k], ref, rtol=1e-6, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(update_lists(), st.sampled_from([0.0, 0.1, 0.2, 0.34, 0.49]))
def test_trimmed_mean_matches_sort_and_cut(ups, ratio):
    res = trimmed_mean(ups, ratio)
    n = len(ups)
    k = int(np.floor(ratio * n))
    for name in ("a", "b"):
        s = np.sort(np.stack([u.params[name] for u in ups]).astype(np.float64), axis=0)
        np.testing.assert_allclose(res.params[name], s[k : n - k].mean(axis=0), rtol=1e-6, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(update_lists(), st.randoms())
def test_result_is_bit_identical_in_any_arrival_order(ups, rnd):
    perm = list(ups)
    rnd.shuffle(perm)
    for fn in (fedavg, median, lambda u: trimmed_mean(u, 0.2)):
        a, b = fn(ups), fn(perm)
        for k in a.params:
            assert np.array_equal(a.params[k], b.params[k])
        assert [ups[i].sender for i in a.accepted] == [perm[i].sender for i in b.accepted]


def test_trimmed_mean_resists_an_outlier_and_median_too():
    ups = _updates(5, weights=[1] * 5)
    ups[2] = Update({k: np.full(s, 1e6, np.float32) for k, s in SHAPES.items()}, 1.0, "evil")
    for res in (trimmed_mean(ups, 0.2), median(ups)):
        assert np.abs(res.params["w"]).max() < 10


def test_fedavgm_momentum():
    cur = {"w": np.ones(3, np.float32)}
    ups = [Update({"w": np.zeros(3, np.float32)}, 1.0, "a")]
    r1 = fedavgm(ups, cur, None, server_lr=1.0, momentum=0.5)
    np.testing.assert_allclose(r1.params["w"], 0.0)  # v = Δ = 1, new = 1 - 1
    np.testing.assert_allclose(r1.state["w"], 1.0)
    r2 = fedavgm(ups, r1.params, r1.state, server_lr=1.0, momentum=0.5)
    # Δ = 0 - 0 = 0; v = 0.5 * 1 + 0 = 0.5; new = 0 - 0.5
    np.testing.assert_allclose(r2.params["w"], -0.5)
    plain = fedavgm(_updates(3), {k: np.zeros(s, np.float32) for k, s in SHAPES.items()}, momentum=0.0)
    np.testing.assert_allclose(plain.params["w"], fedavg(_updates(3)).params["w"], atol=1e-6)


@pytest.mark.parametrize(
    "bad,reason",
    [
        ({"w": np.full((3, 4), np.nan, np.float32), "b": np.zeros(4, np.float32)}, "NaN or Inf"),
        ({"w": np.full((3, 4), np.inf, np.float32), "b": np.zeros(4, np.float32)}, "NaN or Inf"),
        ({"w": np.zeros((4, 3), np.float32), "b": np.zeros(4, np.float32)}, "shape"),
        ({"w": np.zeros((3, 4), np.float64), "b": np.zeros(4, np.float32)}, "dtype"),
        ({"w": np.zeros((3, 4), np.float32)}, "missing tensors: b"),
        (
            {"w": np.zeros((3, 4), np.float32), "b": np.zeros(4, np.float32), "x": np.zeros(1, np.float32)},
            "unexpected tensors: x",
        ),
    ],
)
def test_bad_updates_are_rejected_with_a_reason(bad, reason):
    ups = _updates(4)
    ups.insert(1, Update(bad, 10.0, "bad"))
    for res in (fedavg(ups), median(ups), trimmed_mean(ups, 0.1), fedavgm(ups, ups[0].params)):
        assert [i for i, _ in res.rejected] == [1]
        assert reason in res.rejected[0][1]
        assert 1 not in res.accepted
    np.testing.assert_array_equal(fedavg(ups).params["w"], fedavg([u for i, u in enumerate(ups) if i != 1]).params["w"])


@pytest.mark.parametrize("w", [0.0, -1.0, float("nan"), float("inf"), True])
def test_bad_weights_are_rejected(w):
    ups = _updates(2)
    ups.append(Update(ups[0].params, w, "z"))
    acc, rej = validate(ups)
    assert rej and rej[0][0] == 2 and "weight" in rej[0][1]


def test_reference_layout_wins_over_majority_and_nothing_accepted_gives_none():
    ups = _updates(3)
    ref = {"w": np.zeros((2, 2), np.float32)}
    res = fedavg(ups, ref)
    assert res.params is None and len(res.rejected) == 3
    assert fedavg([]).params is None


def test_aggregate_dispatch():
    ups = _updates(3)
    cur = {k: np.zeros(s, np.float32) for k, s in SHAPES.items()}
    for name in ("fedavg", "fedavgm", "median", "trimmed_mean"):
        assert aggregate(name, ups, cur).params is not None
    assert aggregate("fedavgm", ups, None).params is not None  # no global yet: plain FedAvg
    with pytest.raises(ValueError, match="unknown strategy"):
        aggregate("krum", ups, cur)


def test_one_table_names_every_strategy_and_its_knobs():
    import dataclasses
    import typing

    from fedmarl.config import FedConfig
    from fedmarl.strategies import STRATEGIES, strategy_knobs

    literal = typing.get_type_hints(FedConfig)["strategy"]
    assert set(typing.get_args(literal)) == set(STRATEGIES)  # the config offers what the table has
    fields = {f.name for f in dataclasses.fields(FedConfig)}
    assert all(set(s.knobs) <= fields for s in STRATEGIES.values())
    fed = FedConfig(strategy="fedavgm", server_lr=0.5, momentum=0.25)
    assert strategy_knobs("fedavgm", fed) == {"server_lr": 0.5, "momentum": 0.25}
    assert strategy_knobs("median", fed) == {}
    ups = _updates(3)
    cur = {k: np.full(s, 7.0, np.float32) for k, s in SHAPES.items()}
    got = aggregate("fedavgm", ups, cur, **strategy_knobs("fedavgm", fed)).params
    want = fedavgm(ups, cur, None, server_lr=0.5, momentum=0.25).params
    default = aggregate("fedavgm", ups, cur).params
    assert all(np.array_equal(got[k], want[k]) for k in cur)  # the knobs reached it
    assert not all(np.array_equal(got[k], default[k]) for k in cur)
    with pytest.raises(TypeError, match="trim_ratio"):
        aggregate("fedavg", ups, cur, trim_ratio=0.2)

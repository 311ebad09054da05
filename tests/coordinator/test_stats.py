"""coordinator.experiments.stats: Student-t quantiles and intervals, curves, generic episode metrics."""

import math

import numpy as np
import pytest
from fedmarl.coordinator.experiments import stats
from hypothesis import given, settings
from hypothesis import strategies as st

# Two-sided 95 % (p = 0.975) and a few other quantiles from a printed t table.
T_TABLE = [
    (0.975, 1, 12.7062),
    (0.975, 2, 4.3027),
    (0.975, 3, 3.1824),
    (0.975, 4, 2.7764),
    (0.975, 5, 2.5706),
    (0.975, 9, 2.2622),
    (0.975, 10, 2.2281),
    (0.975, 29, 2.0452),
    (0.975, 30, 2.0423),
    (0.975, 120, 1.9799),
    (0.95, 1, 6.3138),
    (0.95, 10, 1.8125),
    (0.995, 1, 63.6567),
    (0.995, 5, 4.0321),
    (0.9, 3, 1.6377),
]


@pytest.mark.parametrize("p,df,expected", T_TABLE)
def test_t_quantile_matches_the_table(p, df, expected):
    assert stats.t_quantile(p, df) == pytest.approx(expected, abs=5e-5)


def test_t_quantile_limits_and_symmetry():
    assert stats.t_quantile(0.975, 1e7) == pytest.approx(1.959964, abs=1e-5)  # the normal's
    assert stats.t_quantile(0.5, 7) == 0.0
    assert stats.t_quantile(0.025, 3) == pytest.approx(-stats.t_quantile(0.975, 3), abs=1e-12)
    assert stats.t_quantile(0.975, 3) == pytest.approx(3.182446305284, abs=1e-9)
    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="p must be"):
            stats.t_quantile(bad, 3)
    with pytest.raises(ValueError, match="df must be"):
        stats.t_quantile(0.9, 0)


@settings(max_examples=60, deadline=None)
@given(p=st.floats(0.51, 0.999), df=st.floats(0.5, 500))
def test_t_quantile_inverts_the_cdf(p, df):
    assert stats.t_cdf(stats.t_quantile(p, df), df) == pytest.approx(p, abs=1e-9)


def test_t_cdf_known_values():
    assert stats.t_cdf(0.0, 5) == pytest.approx(0.5)
    assert stats.t_cdf(1.0, 1) == pytest.approx(0.75)  # Cauchy: 1/2 + atan(1)/pi
    assert stats.t_cdf(-2.0, 2) == pytest.approx(0.5 * (1 - 2 / math.sqrt(6)))  # closed form for df = 2


def test_mean_ci_by_hand():
    iv = stats.mean_ci([1, 2, 3, 4])
    s = math.sqrt(((1 - 2.5) ** 2 + (2 - 2.5) ** 2 + (3 - 2.5) ** 2 + (4 - 2.5) ** 2) / 3)  # 1.290994
    assert iv.mean == 2.5 and iv.n == 4
    assert iv.std == pytest.approx(s) and s == pytest.approx(1.290994, abs=1e-6)
    assert iv.half_width == pytest.approx(3.182446 * 1.290994 / 2, rel=1e-6)
    assert iv.low == pytest.approx(2.5 - iv.half_width) and iv.high == pytest.approx(2.5 + iv.half_width)
    # 90 %: t(0.95, 3) = 2.353363
    assert stats.mean_ci([1, 2, 3, 4], 0.90).half_width == pytest.approx(2.353363 * s / 2, rel=1e-6)


def test_mean_ci_leaves_out_non_finite_and_small_samples():
    iv = stats.mean_ci([1.0, float("nan"), 3.0, float("inf")])
    assert iv.n == 2 and iv.mean == 2.0
    assert iv.half_width == pytest.approx(12.7062047 * math.sqrt(2) / math.sqrt(2), rel=1e-6)
    one = stats.mean_ci([5.0])
    assert one.mean == 5.0 and math.isnan(one.half_width) and one.n == 1
    none = stats.mean_ci([])
    assert none.n == 0 and math.isnan(none.mean)
    assert stats.mean_ci([2.0, 2.0, 2.0]).half_width == 0.0
    with pytest.raises(ValueError, match="confidence"):
        stats.mean_ci([1, 2], confidence=1.0)


@settings(max_examples=60, deadline=None)
@given(x=st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=40), window=st.integers(1, 12))
def test_moving_average_is_the_trailing_mean(x, window):
    ma = stats.moving_average(x, window)
    assert ma.shape == (len(x),)
    for i in range(len(x)):
        assert ma[i] == pytest.approx(np.mean(x[max(0, i + 1 - window) : i + 1]), abs=1e-6)


def test_moving_average_rejects_a_bad_window():
    with pytest.raises(ValueError, match="window"):
        stats.moving_average([1.0], 0)


def test_convergence_episode():
    # A step from 0 to 1 at episode 4: with window 1 the average settles at episode 4.
    assert stats.convergence_episode([0, 0, 0, 1, 1, 1, 1, 1, 1, 1], window=1, last=3) == 4
    # With a window of 2 the average reaches 1 one episode later.
    assert stats.convergence_episode([0, 0, 0, 1, 1, 1, 1, 1, 1, 1], window=2, last=3) == 5
    assert stats.convergence_episode([3.0] * 5, window=2, last=2) == 1  # flat from the start
    assert stats.convergence_episode([], window=2, last=2) is None


def test_episode_metrics_generic_over_outcome_keys():
    rows = [
        {"mean_return": "10", "length": "30", "success": "1.0", "collision": "0.0", "capture_time": "1.5"},
        {"mean_return": "-2", "length": "50", "success": "0.0", "collision": "1.0", "capture_time": "nan"},
        {"mean_return": "4", "length": "40", "success": "1.0", "collision": "0.0", "capture_time": "2.5"},
        {"mean_return": "0", "length": "60", "success": "0.0", "collision": "0.0", "capture_time": ""},
    ]
    keys = ["success", "collision", "capture_time"]
    assert stats.outcome_kinds(rows, keys) == {"success": "rate", "collision": "rate", "capture_time": "mean"}
    m = stats.episode_metrics(rows, keys)
    assert m["episodes"] == 4
    assert m["mean_return"] == pytest.approx(3.0)
    assert m["std_return"] == pytest.approx(np.std([10, -2, 4, 0]))  # over episodes (ddof 0)
    assert m["mean_length"] == pytest.approx(45.0)
    assert m["success_rate"] == 0.5 and m["collision_rate"] == 0.25
    assert m["capture_time"] == pytest.approx(2.0)  # only where it applies
    empty = stats.episode_metrics([], keys)
    assert empty["episodes"] == 0 and math.isnan(empty["mean_return"]) and math.isnan(empty["success_rate"])


def test_done_in_order_tail_and_parse_last():
    rows = [
        {"world": "1", "episode": "0", "end_tick": "40", "status": "done"},
        {"world": "0", "episode": "0", "end_tick": "40", "status": "done"},
        {"world": "0", "episode": "1", "end_tick": "25", "status": "aborted"},
        {"world": "0", "episode": "1", "end_tick": "30", "status": "done"},
    ]
    order = stats.done_in_order(rows)
    assert [(r["world"], r["episode"]) for r in order] == [("0", "1"), ("0", "0"), ("1", "0")]
    assert stats.tail(list(range(10)), 0.2) == [8, 9]
    assert stats.tail(list(range(10)), 0.25) == [7, 8, 9]  # rounded up
    assert stats.tail(list(range(3)), 0.01) == [2]  # at least one
    assert stats.tail(list(range(10)), 4) == [6, 7, 8, 9]
    assert stats.tail(list(range(3)), 50) == [0, 1, 2]
    assert stats.tail([], 0.5) == []
    assert stats.parse_last("0.2") == 0.2 and stats.parse_last("20%") == 0.2 and stats.parse_last("50") == 50
    assert stats.parse_last("1.0") == 1.0 and isinstance(stats.parse_last("1.0"), float)
    assert stats.parse_last(None) == 0.2
    for bad in ("abc", "0", "-3", "2.5"):
        with pytest.raises(ValueError, match="--last"):
            stats.parse_last(bad)


def test_json_safe_replaces_nan():
    assert stats.json_safe({"a": [1.0, float("nan")], "b": np.float32(2.0), "c": np.int64(3), "d": float("inf")}) == {
        "a": [1.0, None],
        "b": 2.0,
        "c": 3,
        "d": None,
    }


def test_learning_curve_band_is_the_trailing_quartiles_and_absent_for_rates():
    import numpy as np
    from fedmarl.coordinator.experiments.plots import _quartile_band

    y = np.arange(10, dtype=float)
    lo, hi = _quartile_band(y, 4)
    assert lo[9] == np.percentile([6, 7, 8, 9], 25) and hi[9] == np.percentile([6, 7, 8, 9], 75)
    assert lo[0] == hi[0] == 0.0  # one value so far
    assert _quartile_band(np.array([0.0, 1.0, 1.0, 0.0]), 2) is None

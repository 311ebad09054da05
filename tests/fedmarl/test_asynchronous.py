"""fedmarl.asynchronous: FedAsync's staleness functions and mixing, FedBuff's buffer."""

from __future__ import annotations

import numpy as np
import pytest

from fedmarl.asynchronous import StepBuffer, buffer_arrival, mix, staleness_factor


def test_the_staleness_functions_of_fedasync():
    assert [staleness_factor(t, "constant") for t in (0, 3, 50)] == [1.0, 1.0, 1.0]
    assert staleness_factor(0, "polynomial", a=0.5) == 1.0
    assert staleness_factor(3, "polynomial", a=0.5) == pytest.approx(0.5)  # (3 + 1)^-0.5
    assert [staleness_factor(t, "hinge", a=10, b=4) for t in (0, 4)] == [1.0, 1.0]
    assert staleness_factor(5, "hinge", a=10, b=4) == pytest.approx(1 / 11)
    for kind in ("constant", "polynomial", "hinge"):
        s = [staleness_factor(t, kind, a=0.7, b=2) for t in range(20)]
        assert s[0] == 1.0 and all(x >= y for x, y in zip(s, s[1:]))
    with pytest.raises(ValueError, match="unknown staleness"):
        staleness_factor(1, "linear")
    with pytest.raises(ValueError, match=">= 0"):
        staleness_factor(-1)


def test_mixing_moves_the_model_by_the_weight():
    cur = {"w": np.zeros((2, 2), np.float32)}
    up = {"w": np.full((2, 2), 4.0, np.float32)}
    np.testing.assert_array_equal(mix(cur, up, 0.25)["w"], np.full((2, 2), 1.0, np.float32))
    assert mix(cur, up, 0.0)["w"].tolist() == cur["w"].tolist() and mix(cur, up, 1.0)["w"].tolist() == up["w"].tolist()
    with pytest.raises(ValueError, match="differ"):
        mix(cur, {"w": np.zeros(3, np.float32)}, 0.5)


def test_the_buffer_applies_the_mean_weighted_step_every_k_arrivals():
    buf = StepBuffer()
    cur = {"w": np.full(3, 10.0, np.float32)}
    base = {"w": np.full(3, 8.0, np.float32)}
    assert buffer_arrival(buf, cur, {"w": np.full(3, 9.0, np.float32)}, base, 1.0, k=2) is None  # step +1
    assert buf.count == 1
    new = buffer_arrival(buf, cur, {"w": np.full(3, 12.0, np.float32)}, base, 0.5, k=2, server_lr=2.0)  # step +4, s 0.5
    # x + η Σ s Δ / K = 10 + 2 (1·1 + 0.5·4) / 2 = 13
    np.testing.assert_allclose(new["w"], 13.0)
    assert buf.count == 0 and not buf.sums
    # before any global model: the models themselves, averaged by their weights
    first = buffer_arrival(StepBuffer(), None, {"w": np.ones(3, np.float32)}, None, 1.0, k=1)
    np.testing.assert_array_equal(first["w"], np.ones(3, np.float32))
    with pytest.raises(ValueError, match="base version"):
        buffer_arrival(StepBuffer(), cur, cur, None, 1.0, k=1)

"""`fedmarl.sim.lanes.inline_selections`: the one-world copy of a lane function returns the original's
values with its selections written inline (no calls), and refuses what it cannot copy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from fedmarl.sim.lanes import ArrayLanes, ScalarLanes, inline_selections


class CountingLanes(ScalarLanes):
    """ScalarLanes that counts the selection calls made through it."""

    calls = 0

    @staticmethod
    def where(cond, a, b):
        CountingLanes.calls += 1
        return a if cond else b

    @staticmethod
    def minimum(a, b):
        CountingLanes.calls += 1
        return b if b < a else a

    @staticmethod
    def maximum(a, b):
        CountingLanes.calls += 1
        return b if b > a else a

    @staticmethod
    def not_(a):
        CountingLanes.calls += 1
        return not a


def mixed(L, x, y, z):
    """Every selection the inliner rewrites, on plain names, subscripts and attributes."""
    where, minimum, maximum, not_ = L.where, L.minimum, L.maximum, L.not_
    pair = [x, y]
    lo = minimum(pair[0], pair[1])
    hi = maximum(x, z)
    pick = where(not_(x < y), lo, hi)
    return lo, hi, pick, where(z > 0.0, minimum(hi, 2.0), maximum(lo, -2.0))


def impure(L, x, y):
    """`minimum` of a call: its argument must not be evaluated twice, so it stays a call."""
    minimum = L.minimum
    return minimum(abs(x), y)


mixed_one_world = inline_selections(mixed)
impure_one_world = inline_selections(impure)

VALUES = [0.0, -0.0, 1.5, -3.0, math.inf, -math.inf, math.nan]


def _same(a, b) -> bool:
    """Bit-equal floats (NaN equals NaN, -0.0 differs from 0.0)."""
    return all(repr(p) == repr(q) and type(p) is type(q) for p, q in zip(a, b, strict=True))


@pytest.mark.parametrize("x, y, z", list(itertools.product(VALUES, repeat=3)))
def test_the_copy_returns_the_originals_values_bit_for_bit(x, y, z):
    assert _same(mixed_one_world(ScalarLanes, x, y, z), mixed(ScalarLanes, x, y, z))


def test_the_copy_makes_no_selection_calls_and_the_original_does():
    CountingLanes.calls = 0
    mixed(CountingLanes, 1.0, 2.0, 3.0)
    assert CountingLanes.calls == 7  # both arguments of the outer where evaluated
    CountingLanes.calls = 0
    mixed_one_world(CountingLanes, 1.0, 2.0, 3.0)
    assert CountingLanes.calls == 0


def test_a_selection_of_a_call_stays_a_call():
    CountingLanes.calls = 0
    assert impure_one_world(CountingLanes, -4.0, 3.0) == impure(ScalarLanes, -4.0, 3.0) == 3.0
    assert CountingLanes.calls == 1


def test_the_copy_keeps_the_originals_name_doc_and_source_lines():
    assert mixed_one_world.__qualname__ == mixed.__qualname__
    assert mixed_one_world.__doc__ == mixed.__doc__
    assert mixed_one_world.__code__.co_filename == mixed.__code__.co_filename
    assert mixed_one_world.__code__.co_firstlineno == mixed.__code__.co_firstlineno


def test_the_copy_refuses_w_worlds_loudly():
    x = np.array([1.0, 2.0])
    mixed(ArrayLanes, x, x[::-1], x)  # the original runs on lanes of W worlds
    with pytest.raises(ValueError, match="truth value"):
        mixed_one_world(ArrayLanes, x, x[::-1], x)


def test_a_closure_is_refused_by_name():
    bound = 1.0

    def with_closure(L, x):
        return L.minimum(x, bound)

    with pytest.raises(ValueError, match="with_closure.*closure"):
        inline_selections(with_closure)

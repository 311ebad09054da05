"""One code path for one world (Python floats) or W worlds (numpy `[W]` arrays): "lanes".

Scenario math is written per entity, over values that are either a Python float (W = 1) or
a float64 array `[W]` (one lane per world), through the small set of operations below.
Both kinds give the same bits, so the ParallelEnv (W = 1, where numpy's per-call overhead
would dominate) and the vectorized core (W = 4096) agree exactly, by construction:

* `+ - * /`, comparisons and `sqrt` are IEEE-754 correctly rounded in both Python and numpy;
* `where`, `minimum`, `maximum`, `clip` are written as the same selections in both;
* sums over entities are explicit left-to-right folds in the scenario code (never numpy
  reductions, whose order depends on the array layout);
* transcendental functions (`cos`, `sin`, `arctan2`) always go through numpy, also for one
  world (a batched call on the gathered values), so both kinds use the same implementation.

Division by zero raises in Python, so scenario code floors every divisor.

For one world each lane operation is a Python call around a comparison, and a scenario's
referee makes dozens per tick: `inline_selections(fn)` compiles a copy of a lane function
for `ScalarLanes` with `where`, `minimum`, `maximum` and `not_` written out as the
expressions they are (the same values; see its docstring).
"""

from __future__ import annotations

import ast
import inspect
import math
import operator
import textwrap
import types
from functools import reduce
from itertools import chain

import numpy as np


class ScalarLanes:
    """One world: values are Python floats and bools."""

    kind = "scalar"
    sqrt = staticmethod(math.sqrt)
    absolute = staticmethod(abs)

    # As ArrayLanes and the builtins select: a unless b < a (b > a). Written out, as the
    # builtins' generic argument handling costs more than the comparison.
    @staticmethod
    def minimum(a, b):
        return b if b < a else a

    @staticmethod
    def maximum(a, b):
        return b if b > a else a

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def clip(x, lo, hi):
        return lo if x < lo else (hi if x > hi else x)

    @staticmethod
    def clip_unit(u):
        """Clip to [-1, 1], reading NaN as 0 (a null command)."""
        return -1.0 if u < -1.0 else (1.0 if u > 1.0 else (u if u == u else 0.0))

    @staticmethod
    def rint(x):
        return float(round(x))  # round half to even, as np.rint

    @staticmethod
    def sign(x):
        return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)

    # min(list) keeps the first of equal values and replaces it only by a smaller one:
    # exactly the left fold of `minimum`.
    min_of = staticmethod(min)

    as_float = staticmethod(float)  # a bool as 1.0 / 0.0

    # The builtins themselves (no wrapper call): `not`, any() and all() give Python bools.
    not_ = staticmethod(operator.not_)
    any_ = staticmethod(any)
    all_ = staticmethod(all)

    @staticmethod
    def cos_sin(angles: list) -> tuple[list, list]:
        a = np.array(angles)  # Python floats: float64 (a dtype argument costs more than the call)
        return np.cos(a).tolist(), np.sin(a).tolist()

    @staticmethod
    def arctan2(ys: list, xs: list) -> list:
        if len(ys) == 1:  # numpy's ufunc on a Python float runs the same loop as on an array
            return [float(np.arctan2(ys[0], xs[0]))]
        return np.arctan2(ys, xs).tolist()  # the lists become float64 arrays inside the ufunc

    @staticmethod
    def split(a: np.ndarray) -> list:
        """`[1, ...]` array to nested lists of floats (the lane axis dropped)."""
        return a[0].tolist()

    @staticmethod
    def split_f64(a: np.ndarray) -> list:
        """As `split`, reading any float array as float64 (tolist gives exact Python floats)."""
        return a.tolist()[0]

    @staticmethod
    def pack(values, dtype=np.float64) -> np.ndarray:
        """Nested lists of lane values (any depth) to an array with the lane axis first."""
        return np.array([values], dtype=dtype)

    @staticmethod
    def pack_rows(rows: list, dtype=np.float64) -> np.ndarray:
        """`pack` of k rows of n lane values each: `[1, k, n]` (one pass over the floats,
        rounded to `dtype` as `pack` rounds them)."""
        k, n = len(rows), len(rows[0]) if rows else 0
        return np.fromiter(chain.from_iterable(rows), dtype, k * n).reshape(1, k, n)


class ArrayLanes:
    """W worlds: values are numpy `[W]` arrays (constants may stay Python floats)."""

    kind = "array"
    sqrt = staticmethod(np.sqrt)
    absolute = staticmethod(np.abs)
    where = staticmethod(np.where)
    rint = staticmethod(np.rint)

    @staticmethod
    def minimum(a, b):
        return np.where(b < a, b, a)

    @staticmethod
    def maximum(a, b):
        return np.where(b > a, b, a)

    @staticmethod
    def clip(x, lo, hi):
        return np.where(x < lo, lo, np.where(x > hi, hi, x))

    @staticmethod
    def clip_unit(u):
        return np.where(u < -1.0, -1.0, np.where(u > 1.0, 1.0, np.where(u == u, u, 0.0)))

    @staticmethod
    def sign(x):
        return np.where(x > 0.0, 1.0, np.where(x < 0.0, -1.0, 0.0))

    @staticmethod
    def min_of(values):
        """Left fold of `minimum` over a non-empty list."""
        return reduce(ArrayLanes.minimum, values)

    @staticmethod
    def as_float(b):
        """A bool lane as 1.0 / 0.0."""
        return np.asarray(b, dtype=np.float64)

    @staticmethod
    def not_(b):
        return np.logical_not(b)

    @staticmethod
    def any_(bs):
        return reduce(operator.or_, bs)

    @staticmethod
    def all_(bs):
        return reduce(operator.and_, bs)

    @staticmethod
    def cos_sin(angles: list) -> tuple[list, list]:
        return [np.cos(a) for a in angles], [np.sin(a) for a in angles]

    @staticmethod
    def arctan2(ys: list, xs: list) -> list:
        return [np.arctan2(y, x) for y, x in zip(ys, xs)]

    @staticmethod
    def split(a: np.ndarray):
        """`[W, ...]` array to an indexable of `[W]` lanes (lane axis moved last, contiguous)."""
        return np.ascontiguousarray(np.moveaxis(a, 0, -1))

    @staticmethod
    def split_f64(a: np.ndarray):
        """As `split`, converting to float64 first (so float32 actions compute in float64)."""
        return np.ascontiguousarray(np.moveaxis(a.astype(np.float64), 0, -1))

    @staticmethod
    def pack(values, dtype=np.float64) -> np.ndarray:
        """Nested lists of `[W]` lanes (or constants) to an array with the lane axis first."""
        a = _stack_lanes(values, dtype)
        return a.transpose((a.ndim - 1,) + tuple(range(a.ndim - 1)))

    @staticmethod
    def pack_rows(rows: list, dtype=np.float64) -> np.ndarray:
        """`pack` of k rows of n lane values each: `[W, k, n]`."""
        return ArrayLanes.pack(rows, dtype)


def _stack_lanes(values, dtype):
    if isinstance(values, (list, tuple)):
        parts = [_stack_lanes(v, dtype) for v in values]
        w = max(p.shape[-1] for p in parts)
        return np.stack([np.broadcast_to(p, p.shape[:-1] + (w,)) for p in parts])
    return np.atleast_1d(np.asarray(values, dtype=dtype))


def lanes_for(num_worlds: int):
    """ScalarLanes for one world, ArrayLanes for more."""
    return ScalarLanes if num_worlds == 1 else ArrayLanes


# -- one-world copies of lane functions ---------------------------------------------------------
_PURE = (ast.Name, ast.Constant, ast.Attribute, ast.Subscript)  # loads that may be evaluated twice


class _InlineSelections(ast.NodeTransformer):
    """Calls `where(c, a, b)`, `minimum(a, b)`, `maximum(a, b)`, `not_(a)` as ScalarLanes'
    own expressions (`a if c else b`, `b if b < a else a`, `b if b > a else a`, `not a`).
    `minimum` / `maximum` of anything but names, constants, attributes and subscripts stay
    calls (their arguments would be evaluated twice)."""

    def visit_Call(self, node: ast.Call):
        self.generic_visit(node)
        name, args = getattr(node.func, "id", None), node.args
        if node.keywords or any(isinstance(a, ast.Starred) for a in args):
            return node
        if name == "where" and len(args) == 3:
            new = ast.IfExp(test=args[0], body=args[1], orelse=args[2])
        elif name in ("minimum", "maximum") and len(args) == 2 and all(isinstance(a, _PURE) for a in args):
            a, b = args
            op = ast.Lt() if name == "minimum" else ast.Gt()
            new = ast.IfExp(test=ast.Compare(left=b, ops=[op], comparators=[a]), body=b, orelse=a)
        elif name == "not_" and len(args) == 1:
            new = ast.UnaryOp(op=ast.Not(), operand=args[0])
        else:
            return node
        return ast.copy_location(new, node)


def inline_selections(fn):
    """A copy of the lane function `fn` for `ScalarLanes` only, its selections written inline.

    `fn` calls the lane operations through local names (`where = L.where`, ...); in the copy
    every call `where(...)`, `minimum(...)`, `maximum(...)`, `not_(...)` is the expression
    ScalarLanes' own definition evaluates, so it returns the same values without the call.
    (`where`'s unselected argument is no longer evaluated: lane code has no side effects.)
    With W worlds the copy fails loudly (an array has no truth value), so callers pick it
    for one world only. The copy keeps `fn`'s file, line numbers and globals: tracebacks,
    breakpoints and coverage point at `fn`'s source.
    """
    if fn.__code__.co_freevars:
        raise ValueError(f"{fn.__qualname__}: a closure cannot be recompiled")
    lines, first = inspect.getsourcelines(fn)
    tree = ast.parse(textwrap.dedent("".join(lines)))
    ast.increment_lineno(tree, first - 1)
    fdef = tree.body[0]
    fdef.decorator_list, fdef.returns = [], None
    for arg in ast.walk(fdef.args):
        if isinstance(arg, ast.arg):
            arg.annotation = None  # annotations are not needed to run (and may be strings)
    tree = ast.fix_missing_locations(_InlineSelections().visit(tree))
    module = compile(tree, inspect.getsourcefile(fn), "exec", dont_inherit=True)
    code = next(c for c in module.co_consts if isinstance(c, types.CodeType) and c.co_name == fn.__name__)
    copy = types.FunctionType(code, fn.__globals__, fn.__name__, fn.__defaults__)
    copy.__kwdefaults__, copy.__qualname__, copy.__doc__ = fn.__kwdefaults__, fn.__qualname__, fn.__doc__
    return copy

"""Zenoh key-expression rules in pure Python, so the in-memory bus matches exactly as Zenoh does.

A key expression is ``/``-separated chunks: ``*`` matches one chunk, ``**`` any number of
chunks (zero included), ``$*`` inside a chunk any run of characters (``ab$*``); a chunk that
starts with ``@`` is verbatim: it matches only the identical chunk (never ``*`` or ``**``).
Expressions must be canonical, as Zenoh requires (``**/*`` is written ``*/**``).
The tests check :func:`intersects` and :func:`validate` against ``zenoh.KeyExpr``.
"""

from __future__ import annotations

from functools import cache, lru_cache

__all__ = ["validate", "intersects"]


def _chunk_error(c: str) -> str | None:
    if not c:
        return "empty chunks are forbidden, as well as leading and trailing slashes"
    if "#" in c or "?" in c:
        return "'#' and '?' are forbidden characters"
    if c in ("*", "**"):
        return None
    if c == "$*":
        return "'$*' alone must be written '*' (canon form)"
    i = 0
    while i < len(c):
        ch = c[i]
        if ch == "*":
            return "'*' may only be preceded by '/' or '$'"
        if ch == "$":
            if c[i + 1 : i + 2] != "*":
                return "'$' is only allowed in '$*'"
            if c[i + 2 : i + 3] == "$":
                return "'$' is not allowed after '$*'"
            i += 2
            continue
        i += 1
    return None


@lru_cache(maxsize=4096)
def validate(ke: str) -> str:
    """``ke`` if it is a canonical key expression, else ValueError saying why."""
    if not isinstance(ke, str):
        raise ValueError(f"key expression must be a string, got {type(ke).__name__}")
    chunks = ke.split("/")
    for c in chunks:
        err = _chunk_error(c)
        if err:
            raise ValueError(f"invalid key expression {ke!r}: {err}")
    for a, b in zip(chunks, chunks[1:]):
        if a == "**" and b == "**":
            raise ValueError(f"invalid key expression {ke!r}: '**/**' must be written '**'")
        if a == "**" and b == "*":
            raise ValueError(f"invalid key expression {ke!r}: '**/*' must be written '*/**'")
    return ke


def _tokens(c: str) -> tuple:
    """A chunk as literal characters and ``None`` for each ``$*``."""
    out: list = []
    i = 0
    while i < len(c):
        if c.startswith("$*", i):
            out.append(None)
            i += 2
        else:
            out.append(c[i])
            i += 1
    return tuple(out)


@lru_cache(maxsize=65536)
def _chunks_meet(a: str, b: str) -> bool:
    """Whether some single chunk matches both chunk patterns."""
    if a == b:
        return True
    if a.startswith("@") or b.startswith("@"):
        return False  # verbatim chunks match only themselves, wildcards included
    if a == "*" or b == "*":
        return True
    ta, tb = _tokens(a), _tokens(b)

    @cache
    def f(i: int, j: int) -> bool:
        if i == len(ta) and j == len(tb):
            return True
        if i < len(ta) and ta[i] is None:
            # $* in a matches nothing, or absorbs the next thing b produces.
            if f(i + 1, j) or (j < len(tb) and f(i, j + 1)):
                return True
            return False
        if j < len(tb) and tb[j] is None:
            return f(i, j + 1) or (i < len(ta) and f(i + 1, j))
        if i == len(ta) or j == len(tb):
            return False
        return ta[i] == tb[j] and f(i + 1, j + 1)

    return f(0, 0)


@lru_cache(maxsize=65536)
def intersects(a: str, b: str) -> bool:
    """Whether some key matches both expressions (Zenoh's ``KeyExpr.intersects``)."""
    ca, cb = validate(a).split("/"), validate(b).split("/")

    @cache
    def f(i: int, j: int) -> bool:
        if i == len(ca) and j == len(cb):
            return True
        if i < len(ca) and ca[i] == "**":
            if f(i + 1, j):
                return True
            return j < len(cb) and not cb[j].startswith("@") and f(i, j + 1)
        if j < len(cb) and cb[j] == "**":
            if f(i, j + 1):
                return True
            return i < len(ca) and not ca[i].startswith("@") and f(i + 1, j)
        if i == len(ca) or j == len(cb):
            return False
        return _chunks_meet(ca[i], cb[j]) and f(i + 1, j + 1)

    return f(0, 0)

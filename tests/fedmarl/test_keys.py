"""Key layout and key-expression matching (checked against zenoh.KeyExpr itself)."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import keys
from fedmarl.keyexpr import intersects, validate


def test_layout():
    assert keys.run_prefix("r1") == "fedmarl/r1"
    assert keys.state("r1", "defender_0") == "fedmarl/r1/state/defender_0"
    assert keys.fed_up("r1", "defender", "defender_2") == "fedmarl/r1/fed/up/defender/defender_2"
    assert keys.fed_global("r1", "defender") == "fedmarl/r1/fed/global/defender"
    assert keys.ctl("r1", "coordinator", "stop") == "fedmarl/r1/ctl/coordinator/stop"
    assert keys.ctl_from("r1", "defender_0") == "fedmarl/r1/ctl/defender_0/*"
    assert keys.ctl_all("r1") == "fedmarl/r1/ctl/*/*"
    assert keys.episodes("r1", "defender_0") == "fedmarl/r1/episodes/defender_0"
    assert keys.alive("r1", "defender_0") == "fedmarl/r1/alive/defender_0"
    assert keys.state_all("r1") == "fedmarl/r1/state/*"
    assert keys.fed_up_all("r1") == "fedmarl/r1/fed/up/*/*"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x y", "é", "$*", "@a", "a?"])
def test_names_must_be_plain_chunks(bad):
    with pytest.raises(ValueError):
        keys.state("r", bad)
    with pytest.raises(ValueError):
        keys.run_prefix(bad)


def test_every_key_is_valid_for_zenoh_and_parses_back():
    ks = [
        keys.state("r", "u"),
        keys.fed_up("r", "g", "u"),
        keys.fed_global("r", "g"),
        keys.ctl("r", "u", "ready"),
        keys.episodes("r", "u"),
        keys.alive("r", "u"),
    ]
    for k in ks:
        zenoh.KeyExpr(k)
        assert intersects(keys.run_prefix("r") + "/**", k)
    assert keys.parse(ks[0]) == keys.Key("r", "state", "u", None, "u")
    assert keys.parse(ks[1]) == keys.Key("r", "fed_up", "u", "g", "u")
    assert keys.parse(ks[2]) == keys.Key("r", "fed_global", "g", "g", "coordinator")
    assert keys.parse(ks[3]) == keys.Key("r", "ctl", "ready", None, "u")
    assert keys.parse(ks[4]) == keys.Key("r", "episodes", "u", None, "u")
    # Every key names the one process that may put on it (the sender check and the ACL rest on it).
    assert all(keys.parse(k).sender for k in ks)
    for bad in [
        "other/r/state/u",
        "fedmarl/r/state",
        "fedmarl/r/state/u/x",
        "fedmarl/r/fed/up/g",
        "fedmarl/r/ctl/stop",
        "fedmarl/r/episodes",
    ]:
        with pytest.raises(ValueError):
            keys.parse(bad)


def test_wildcards_match_the_layout():
    assert intersects(keys.state_all("r"), keys.state("r", "defender_1"))
    assert not intersects(keys.state_all("r"), keys.state("other", "defender_1"))
    assert intersects(keys.fed_up_all("r", "defender"), keys.fed_up("r", "defender", "d0"))
    assert not intersects(keys.fed_up_all("r", "defender"), keys.fed_up("r", "attacker", "d0"))
    assert not intersects(keys.alive_all("r"), keys.state("r", "u"))


_CHUNKS = ["a", "b", "ab", "*", "**", "a$*", "$*b", "a$*b", "$*a$*", "@a", "@a$*", "@", "$*", "a*", "a$", ""]


def _zenoh_valid(ke: str) -> bool:
    try:
        zenoh.KeyExpr(ke)
        return True
    except Exception:
        return False


def _ours_valid(ke: str) -> bool:
    try:
        validate(ke)
        return True
    except ValueError:
        return False


_kes = st.lists(st.sampled_from(_CHUNKS), min_size=1, max_size=5).map("/".join)


@settings(max_examples=800, deadline=None)
@given(_kes)
def test_validation_agrees_with_zenoh(ke):
    assert _ours_valid(ke) == _zenoh_valid(ke), ke


@settings(max_examples=1500, deadline=None)
@given(_kes, _kes)
def test_intersection_agrees_with_zenoh(a, b):
    if not (_zenoh_valid(a) and _zenoh_valid(b)):
        return
    assert intersects(a, b) == zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)), (a, b)
    assert intersects(a, b) == intersects(b, a)


@pytest.mark.parametrize(
    "a,b,expected",
    [
        ("a/**", "a", True),
        ("a/*", "a", False),
        ("**", "@x", False),
        ("a/**", "a/@b/c", False),
        ("**/@b", "a/@b", True),
        ("a$*b", "ab", True),
        ("*/**", "a", True),
        ("a/**/b", "a/b", True),
        ("a/*/c", "a/c", False),
        ("a$*", "@ab", False),
    ],
)
def test_known_cases(a, b, expected):
    assert intersects(a, b) is expected
    assert zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)) is expected

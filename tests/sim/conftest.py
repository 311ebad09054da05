"""Fixtures for the sim tests."""

from __future__ import annotations

import pytest

from fedmarl import sim


@pytest.fixture
def core3():
    """3 defenders, 1 intruder, default config."""
    return sim.make_core("encircle_v0")

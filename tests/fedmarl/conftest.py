"""Shared helpers for the fedmarl tests."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def child_env() -> dict[str, str]:
    """Environment for a child Python process that must import this checkout's packages."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


@pytest.fixture
def env() -> dict[str, str]:
    """:func:`child_env` as a fixture (test modules cannot import conftest by name)."""
    return child_env()


@pytest.fixture
def python() -> str:
    """The interpreter running the tests (the project venv's)."""
    return sys.executable

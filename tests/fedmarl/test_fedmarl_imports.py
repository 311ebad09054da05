"""fedmarl's core modules stay at the bottom of the import graph: no torch, fedmarl.sim,
fedmarl.agents or fedmarl.coordinator."""

from __future__ import annotations

import json
import subprocess

MODULES = [
    "fedmarl",
    "fedmarl.config",
    "fedmarl.schema",
    "fedmarl.wire",
    "fedmarl.keys",
    "fedmarl.keyexpr",
    "fedmarl.bus",
    "fedmarl.zenoh_bus",
    "fedmarl.faults",
    "fedmarl.strategies",
    "fedmarl.rundir",
]


def test_fedmarl_imports_nothing_above_it(python, env):
    code = (
        "import importlib, json, sys\n"
        f"for m in {MODULES!r}: importlib.import_module(m)\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'torch' or "
        "m.split('.')[:2] in (['fedmarl', 'sim'], ['fedmarl', 'agents'], ['fedmarl', 'coordinator']))))\n"
    )
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []


def test_wire_does_not_pull_in_zenoh(python, env):
    code = "import sys, fedmarl.wire, fedmarl.keys, fedmarl.bus; print('zenoh' in sys.modules)"
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.stdout.strip() == "False", out.stderr

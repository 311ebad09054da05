"""The built wheel: one top-level module, ``fedmarl``, and a ``fedmarl debug`` that runs from it in a
fresh virtualenv outside the repository (no source checkout on its path)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    p = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if p.returncode != 0 and "No module named pip" in p.stderr:
        pytest.skip("this interpreter has no pip to build a wheel with")
    assert p.returncode == 0, p.stderr
    (out / "build.log").write_text(p.stdout + p.stderr)
    (whl,) = out.glob("fedmarl-*.whl")
    return whl


def test_the_build_warns_of_nothing(wheel):
    """No deprecation or configuration warning of setuptools (an SPDX license, every package listed)."""
    log = (wheel.parent / "build.log").read_text()
    assert not [ln for ln in log.splitlines() if "Warning" in ln], log
    with zipfile.ZipFile(wheel) as z:
        meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
        assert "License-Expression: Apache-2.0" in meta and "License-File: LICENSE" in meta
        assert any(n.endswith(".dist-info/licenses/LICENSE") for n in z.namelist())


def test_the_wheel_installs_one_top_level_module(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        (top_level,) = [n for n in names if n.endswith(".dist-info/top_level.txt")]
        assert z.read(top_level).decode().split() == ["fedmarl"]
        tops = {n.split("/")[0] for n in names if ".dist-info/" not in n}
    assert tops == {"fedmarl"}
    # the floors the repository keeps as folders of their own land inside the namespace
    for sub in ("sim/core.py", "sim/scenarios/avoid_v0.py", "agents/uav.py", "coordinator/coordinator.py"):
        assert f"fedmarl/{sub}" in names
    assert "fedmarl/configs/default.toml" in names
    assert "fedmarl/coordinator/watch/page.html" in names  # `fedmarl watch`'s page


def test_fedmarl_debug_runs_from_the_wheel_in_a_fresh_venv(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True
    ).stdout.strip()
    # The dependencies (torch, zenoh, ...) come from the test interpreter's site-packages, appended
    # after the new venv's own: a path added by a .pth line has its own .pth files ignored, so the
    # editable install of the checkout there is not seen.
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    p = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run(
        [py, "-c", "import fedmarl.sim, fedmarl.cli; print(fedmarl.sim.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(site), where.stdout
    sets = ["run.episodes=4", "scenario.worlds=2", "scenario.max_steps=20", "learner.learning_starts=16"]
    argv = [str(venv / "bin" / "fedmarl"), "debug", "--quiet", "--out", str(work / "run")]
    for s in sets:
        argv += ["--set", s]
    p = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    with open(work / "run" / "episodes.csv", newline="") as f:
        done = [r for r in csv.DictReader(f) if r["status"] == "done"]
    assert len(done) >= 4

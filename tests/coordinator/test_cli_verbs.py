"""Every CLI verb, once, as a user runs it: a subprocess (issue 17, item 5). `run`, `debug`,
`agent`, `sweep`, `eval` and `select` have their own tests; here `configs`, `certs`, `report`
and `coordinator` (with `agent`s started by hand on loopback, the multi-host recipe on one host).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

from tests.coordinator.conftest import ROOT, TINY, fedmarl, sets


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_configs_lists_the_shipped_configs_with_their_first_line():
    out = fedmarl("configs").stdout
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    for name in ("default", "encircle_matd3_3v1", "avoid_mad3qn_n6", "avoid_d3qn_n6", "dogfight_5v5"):
        assert name in names, out
    assert all(len(line.split(None, 1)) == 2 for line in out.splitlines() if line.strip())


def test_certs_makes_a_ca_and_one_certificate_per_process(tmp_path):
    fedmarl("certs", str(tmp_path / "certs"), "--run", "avoid_mad3qn_n2", "--host", "10.0.0.5")
    made = sorted(p.name for p in (tmp_path / "certs").iterdir())
    for name in (
        "ca.pem",
        "ca.key",
        "coordinator.pem",
        "coordinator.key",
        "uav_0.pem",
        "uav_0.key",
        "uav_1.pem",
        "uav_1.key",
        "access_control.json",
    ):
        assert name in made, made
    assert (tmp_path / "certs" / "uav_0.key").stat().st_mode & 0o077 == 0  # keys for their owner only
    text = subprocess.run(
        [
            "openssl",
            "x509",
            "-in",
            str(tmp_path / "certs" / "uav_1.pem"),
            "-noout",
            "-subject",
            "-ext",
            "subjectAltName",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "CN=uav_1" in text.replace(" ", "") and "10.0.0.5" in text
    # A bad run config is named, not a traceback.
    p = fedmarl("certs", str(tmp_path / "c2"), "--run", "no_such_config", check=False)
    assert p.returncode == 2 and "no_such_config" in p.stderr and "Traceback" not in p.stderr


def test_report_writes_its_files_for_a_finished_run(tmp_path):
    run = tmp_path / "run"
    fedmarl("debug", "--quiet", "--out", str(run), *sets(TINY))
    fedmarl("report", str(run), "--out", str(tmp_path / "report"), "--eval-episodes", "4")
    files = {p.name for p in (tmp_path / "report").rglob("*") if p.is_file()}
    assert any(f.endswith(".md") for f in files), files
    assert any(f.endswith(".png") for f in files), files


def test_coordinator_and_hand_started_agents_on_loopback_write_debugs_rows(tmp_path):
    port = _free_port()
    coord_ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "field"
    base = [sys.executable, "-m", "fedmarl"]
    procs = []
    try:
        procs.append(
            subprocess.Popen(
                [*base, "coordinator", *sets(TINY), "--listen", coord_ep, "--quiet", "--out", str(out)],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
        for uav in ("defender_0", "defender_1", "defender_2", "intruder_0"):
            procs.append(
                subprocess.Popen(
                    [
                        *base,
                        "agent",
                        "--uav",
                        uav,
                        *sets(TINY),
                        "--run-id",
                        "field",
                        "--connect",
                        coord_ep,
                        "--listen",
                        f"tcp/127.0.0.1:{_free_port()}",
                    ],
                    cwd=ROOT,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        output, _ = procs[0].communicate(timeout=240)
        assert procs[0].returncode == 0, output
        for p in procs[1:]:
            assert p.wait(timeout=30) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    fedmarl("debug", "--quiet", "--out", str(tmp_path / "debug"), *sets(TINY))
    for name in ("episodes.csv", "rounds.csv"):
        assert (out / name).read_bytes() == (tmp_path / "debug" / name).read_bytes(), name
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"

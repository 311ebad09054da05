"""Secure mode with real processes and real certificates (issue 15): mutual TLS refuses an
outsider's session, and the access control generated from the run's plan refuses a member's
puts on another's keys. Each session is its own OS process with its own Zenoh session."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fedmarl import keys
from fedmarl.security import access_control, make_certs
from fedmarl.zenoh_bus import free_tcp_ports

pytestmark = pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs openssl")

ROOT = Path(__file__).resolve().parents[2]
RUN = "sec"
UAVS = ["defender_0", "defender_1", "intruder_0"]
GROUPS = {"defender": ["defender_0", "defender_1"]}

# One process: open a session as NAME (its certificate, or none / another CA's), then either
# listen on ENDPOINT and print what arrives (with who put it), or connect and put KEY=WHO pairs.
CHILD = r"""
import json, sys, time, zenoh
from fedmarl.security import Identity, cert_files
from pathlib import Path
role, name, certs, endpoint, acl_path, seconds, subs = sys.argv[1:8]
puts = sys.argv[8:]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints" if role == "listen" else "connect/endpoints", json.dumps([endpoint]))
if certs != "-":
    pem, key = cert_files(certs, name)
    acl = json.loads(Path(acl_path).read_text()) if acl_path != "-" else {}
    Identity(name, Path(certs) / "ca.pem", pem, key, acl).apply(c)
got = []
with zenoh.open(c) as s:
    on = lambda m: got.append([str(m.key_expr), m.payload.to_bytes().decode()])
    ss = [s.declare_subscriber(k, on) for k in json.loads(subs)]
    deadline = time.monotonic() + float(seconds)
    if role == "put":
        while time.monotonic() < deadline and not list(s.info.peers_zid()):
            time.sleep(0.05)
        time.sleep(0.5)
        for k in puts:
            s.put(k, name.encode())
        time.sleep(0.5)
    else:
        print("READY", flush=True)
        while time.monotonic() < deadline:
            time.sleep(0.05)
    print(json.dumps({"peers": len(list(s.info.peers_zid())), "got": got}), flush=True)
    for x in ss:
        x.undeclare()
"""

# What the coordinator subscribes to: the access control lets it declare just these.
COORD_READS = [keys.episodes_all(RUN), keys.fed_up_all(RUN), keys.ctl_all(RUN)]


def _listener(certs, name, ep, acl, seconds, subs=None):
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            CHILD,
            "listen",
            name,
            str(certs),
            ep,
            str(acl),
            str(seconds),
            json.dumps(COORD_READS + ["fedmarl/**"] if subs is None else subs),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "READY", p.stderr.read()
    return p


def _put(certs, name, ep, acl, puts, seconds=6.0):
    p = subprocess.run(
        [sys.executable, "-c", CHILD, "put", name, str(certs), ep, str(acl), str(seconds), "[]", *puts],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def _result(p):
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_certs(d / "run", ["coordinator", *UAVS, keys.OBSERVER])
    make_certs(d / "other", ["defender_0"])  # a CA of its own: certificates the run does not know
    acl = d / "acl.json"
    acl.write_text(json.dumps(access_control(RUN, UAVS, GROUPS)))
    return d


def test_certificates_name_their_process_and_keys_are_private(certs):
    run = certs / "run"
    for n in ["coordinator", *UAVS]:
        text = subprocess.run(
            ["openssl", "x509", "-in", str(run / f"{n}.pem"), "-noout", "-subject", "-ext", "subjectAltName"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert f"CN = {n}" in text and "127.0.0.1" in text
        v = subprocess.run(
            ["openssl", "verify", "-CAfile", str(run / "ca.pem"), str(run / f"{n}.pem")], capture_output=True, text=True
        )
        assert v.returncode == 0, v.stderr
        assert (run / f"{n}.key").stat().st_mode & 0o077 == 0
    assert (
        subprocess.run(
            ["openssl", "verify", "-CAfile", str(run / "ca.pem"), str(certs / "other" / "defender_0.pem")],
            capture_output=True,
        ).returncode
        != 0
    )
    before = (run / "defender_0.pem").read_bytes()
    make_certs(run, ["coordinator", *UAVS])  # idempotent: nothing remade
    assert (run / "defender_0.pem").read_bytes() == before


def test_an_outsider_gets_no_link_without_a_certificate_of_the_run(certs):
    (port,) = free_tcp_ports(1)
    ep = f"tls/127.0.0.1:{port}"
    lis = _listener(certs / "run", "coordinator", ep, certs / "acl.json", 9)
    key = keys.ctl("sec", "coordinator", "stop")
    plain = _put("-", "outsider", f"tcp/127.0.0.1:{port}", "-", [key], seconds=3)  # no TLS at all
    other_ca = _put(certs / "other", "defender_0", ep, "-", [key], seconds=3)  # a certificate of another CA
    got = _result(lis)
    assert plain["peers"] == 0 and other_ca["peers"] == 0
    assert got["got"] == [] and got["peers"] == 0


def test_a_member_can_put_on_its_own_keys_only(certs):
    (port,) = free_tcp_ports(1)
    ep = f"tls/127.0.0.1:{port}"
    lis = _listener(certs / "run", "coordinator", ep, certs / "acl.json", 10)
    own = [
        keys.fed_up(RUN, "defender", "defender_1"),
        keys.ctl(RUN, "defender_1", "ready"),
        keys.episodes(RUN, "defender_1"),
    ]
    forged = [
        keys.fed_up(RUN, "defender", "defender_0"),
        keys.ctl(RUN, "coordinator", "stop"),
        keys.ctl(RUN, "defender_0", "done"),
        keys.fed_global(RUN, "defender"),
        keys.episodes(RUN, "defender_0"),
        keys.state(RUN, "intruder_0"),
        "fedmarl/other/ctl/coordinator/stop",
    ]
    sent = _put(certs / "run", "defender_1", ep, certs / "acl.json", own + forged)
    got = _result(lis)
    assert sent["peers"] == 1 and got["peers"] == 0  # (the member left before the listener printed)
    assert sorted({k for k, who in got["got"]}) == sorted(own), got  # (some twice: two subscribers match)
    assert all(who == "defender_1" for _, who in got["got"])


def test_the_observer_may_read_what_it_shows_and_put_nowhere(certs):
    """`fedmarl watch`'s certificate: its puts on the run's keys are refused by a coordinator
    and by a member that read those keys; its subscriptions to what it shows are served."""
    # Each listener subscribes to what its role may read, so each put below is one it would
    # get if the access control let the observer put there.
    uav_reads = [keys.state_all(RUN), keys.ctl_from(RUN, "coordinator"), keys.fed_global(RUN, "defender")]
    for name, subs, puts in [
        (
            "coordinator",
            None,
            [
                keys.episodes(RUN, "defender_0"),
                keys.fed_up(RUN, "defender", "defender_0"),
                keys.ctl(RUN, "defender_0", "done"),
                keys.ctl(RUN, keys.OBSERVER, "ready"),
            ],
        ),
        (
            "defender_1",
            uav_reads,
            [keys.state(RUN, "defender_0"), keys.fed_global(RUN, "defender"), keys.ctl(RUN, "coordinator", "stop")],
        ),
    ]:
        (port,) = free_tcp_ports(1)
        ep = f"tls/127.0.0.1:{port}"
        lis = _listener(certs / "run", name, ep, certs / "acl.json", 9, subs)
        sent = _put(certs / "run", keys.OBSERVER, ep, certs / "acl.json", puts)
        got = _result(lis)
        assert sent["peers"] == 1 and got["got"] == [], (name, got)
    # Reading: the observer listens on what it shows; a member puts on its own keys.
    (port,) = free_tcp_ports(1)
    ep = f"tls/127.0.0.1:{port}"
    obs = _listener(certs / "run", keys.OBSERVER, ep, certs / "acl.json", 9, keys.observed(RUN))
    own = [keys.state(RUN, "defender_1"), keys.episodes(RUN, "defender_1"), keys.fed_up(RUN, "defender", "defender_1")]
    _put(certs / "run", "defender_1", ep, certs / "acl.json", own)
    got = _result(obs)
    assert sorted(k for k, _ in got["got"]) == sorted(own), got

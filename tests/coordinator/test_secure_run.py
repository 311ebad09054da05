"""`fedmarl run` in secure mode, attacked while it runs (issue 15): it makes its own run CA and
certificates, every link is mutual TLS, and the access control generated from its plan holds.

An outsider (plain TCP, or TLS with a certificate of another CA) gets no link and reads
nothing; a session holding a member's real certificate puts on other members' and the
coordinator's keys and is refused by Zenoh itself. The rows are those of the same run unattacked.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from fedmarl.security import make_certs
from tests.coordinator.conftest import ROOT, TINY, fedmarl, sets
from tests.coordinator.test_forged_messages import FILES

pytestmark = pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs openssl")

# argv: run_dir, run id, certs dir ("-": none), name, scheme (tcp|tls), seconds
ATTACKER = r"""
import json, sys, time, zenoh
from pathlib import Path
sys.path.insert(0, sys.argv[7])
from fedmarl import keys, wire
from fedmarl.security import Identity, cert_files
import numpy as np
run_dir, run, certs, name, scheme, seconds = sys.argv[1:7]
procs = json.load(open(run_dir + "/processes.json"))["processes"]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([scheme + "/" + p["endpoint"].split("/", 1)[1] for p in procs]))
if certs != "-":
    pem, key = cert_files(certs, name)
    Identity(name, Path(certs) / "ca.pem", pem, key, {}).apply(c)
heard = []
stop = wire.encode(wire.Control(run=run, sender="coordinator", kind="stop", data={"reason": "attack"}))
w = np.full((2, 64 * 16), 1e6, dtype=np.float32)
poison = wire.encode(wire.LocalUpdate(run=run, sender="defender_0", group="defender", round=2, samples=10**9,
                                      params={"actor.0.weight": w}))
st = wire.encode(wire.StateMsg(run=run, sender="intruder_0", tick=1, state=np.full((2, 5), 1e3),
                               obs=np.zeros((2, 18), np.float32), action=np.zeros((2, 2), np.float32)))
n = 0
with zenoh.open(c) as s:
    ours = {keys.ctl(run, "coordinator", "stop"), keys.ctl(run, "coordinator", "pause"), keys.state(run, "intruder_0"),
            keys.fed_up(run, "defender", "defender_0"), keys.fed_global(run, "defender")}
    # What the run's processes say; our own puts come back to us locally, whatever the network does.
    sub = s.declare_subscriber(keys.run_prefix(run) + "/**",
                               lambda m: heard.append(str(m.key_expr)) if str(m.key_expr) not in ours else None)
    deadline = time.monotonic() + float(seconds)
    peers = 0
    while time.monotonic() < deadline:
        peers = max(peers, len(list(s.info.peers_zid())))
        s.put(keys.ctl(run, "coordinator", "stop"), stop)
        s.put(keys.ctl(run, "coordinator", "pause"), stop)
        s.put(keys.fed_up(run, "defender", "defender_0"), poison)
        s.put(keys.state(run, "intruder_0"), st)
        s.put(keys.fed_global(run, "defender"), poison)
        n += 5
        time.sleep(0.05)
    print(json.dumps({"peers": peers, "heard": len(heard), "sent": n}), flush=True)
    sub.undeclare()
"""


def _attack(out, run, certs, name, scheme, seconds=4):
    p = subprocess.run(
        [sys.executable, "-c", ATTACKER, str(out), run, str(certs), name, scheme, str(seconds), str(ROOT)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_secure_run_refuses_outsiders_and_a_member_forging_others_keys(tmp_path):
    out = tmp_path / "run"
    # Long enough that the run is still going when the third attacker (after 2 x 4 s) connects:
    # at 24 episodes a quiet machine finished first, and the member's session found no peer.
    extra = ["run.episodes=120", "transport.secure=true"]
    other = make_certs(tmp_path / "other", ["defender_1"])  # a CA the run does not know
    proc = subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(out), *sets(TINY, extra)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 180
        while not (out / "episodes.csv").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the run never started"
            time.sleep(0.05)
        procs = json.loads((out / "processes.json").read_text())["processes"]
        assert all(p["endpoint"].startswith("tls/") for p in procs)
        plain = _attack(out, "run", "-", "x", "tcp")
        foreign = _attack(out, "run", other, "defender_1", "tls")
        member = _attack(out, "run", out / "certs", "defender_1", "tls")  # a real member's certificate
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert plain["peers"] == 0 and plain["heard"] == 0 and plain["sent"] > 100
    assert foreign["peers"] == 0 and foreign["heard"] == 0
    # The member gets its links, but the others' access control drops its puts on keys not its own
    # (it may hear what defender_1 may read: the state stream and the coordinator's messages).
    assert member["peers"] >= 1 and member["sent"] > 100
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
    # The rows of the same run unattacked (run == debug is checked elsewhere).
    fedmarl("run", "--quiet", "--out", str(tmp_path / "quiet"), *sets(TINY, extra), timeout=400)
    for f in FILES:
        assert (out / f).read_bytes() == (tmp_path / "quiet" / f).read_bytes(), f
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e["event"] in ("refused", "refusals")], "Zenoh refused them before us"
    assert not [e for e in events if e["event"] in ("stop", "pause")]

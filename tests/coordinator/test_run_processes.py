"""`fedmarl run` for real: one OS process per UAV, each with its own Zenoh session on loopback."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter

from tests.coordinator.conftest import FAULTY, ROOT, TINY, fedmarl, rows, sets


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _events(run_dir):
    p = run_dir / "events.jsonl"
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


def _wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _launch(run_dir, extra):
    return subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(run_dir), *sets(TINY, extra)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _signal_and_see_the_loss(out, uav, sig, within):
    """Send ``sig`` to ``uav``'s process; its ``processes.json`` entry and the seconds from the
    signal to the coordinator's ``loss`` event of it (waited for up to ``within``)."""
    procs = json.loads((out / "processes.json").read_text())
    victim = next(p for p in procs["processes"] if p["uav"] == uav)
    t0 = time.time()
    os.kill(victim["pid"], sig)
    seen = lambda: next((e for e in _events(out) if e["event"] == "loss" and e.get("uav") == uav), None)  # noqa: E731
    _wait_for(seen, within, "the loss event")
    return victim, seen()["time"] - t0


def _done_rows(run_dir):
    p = run_dir / "episodes.csv"
    return [r for r in rows(p) if r["status"] == "done"] if p.exists() else []


def test_smoke_each_uav_is_its_own_process(tmp_path):
    out = tmp_path / "smoke"
    fedmarl("run", "--quiet", "--out", str(out), *sets(TINY))
    for name in (
        "config.toml",
        "episodes.csv",
        "rounds.csv",
        "comm.csv",
        "events.jsonl",
        "processes.json",
        "summary.json",
    ):
        assert (out / name).is_file(), name
    procs = json.loads((out / "processes.json").read_text())
    agents = [p for p in procs["processes"] if p["role"] == "agent"]
    assert sorted(p["uav"] for p in agents) == ["defender_0", "defender_1", "defender_2", "intruder_0"]
    pids = [p["pid"] for p in procs["processes"]]
    assert len(set(pids)) == len(pids) == 5
    if hasattr(os, "sched_getaffinity"):  # run.pin_cpus=auto: pinned, round-robin, once 4 UAVs fill the CPUs
        allowed = sorted(os.sched_getaffinity(0))
        want = [[allowed[k % len(allowed)]] for k in range(4)] if len(allowed) <= 4 else [None] * 4
        assert [p["cpus"] for p in agents] == want
    assert procs["coordinator_endpoint"].startswith("tcp/127.0.0.1:")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] >= 8 and summary["status"] == "completed"
    for k in (
        "episodes",
        "success_rate",
        "mean_return",
        "rounds",
        "members",
        "world_steps",
        "wall_s",
        "world_steps_per_s",
    ):
        assert k in summary
    assert len(list((out / "checkpoints").glob("round_*/defender.safetensors"))) >= 1
    comm = rows(out / "comm.csv")
    assert {(r["src"], r["dst"]) for r in comm} >= {("defender_0", "defender_1"), ("intruder_0", "defender_2")}


def test_run_and_debug_write_the_same_rows_with_faults_on(tmp_path):
    fedmarl("run", "--quiet", "--out", str(tmp_path / "run"), *sets(TINY, FAULTY))
    fedmarl("debug", "--quiet", "--out", str(tmp_path / "debug"), *sets(TINY, FAULTY))
    for name in ("episodes.csv", "rounds.csv"):
        a, b = (tmp_path / "run" / name).read_bytes(), (tmp_path / "debug" / name).read_bytes()
        assert a == b, name
    rounds = rows(tmp_path / "run" / "rounds.csv")
    assert any(int(r["dropped"]) for r in rounds), "fed loss 0.3 should drop some updates"
    # The checkpoints too, byte for byte: each learner's whole state (and any round's global model).
    ckpt = {
        m: {
            str(p.relative_to(tmp_path / m)): p.read_bytes()
            for p in sorted((tmp_path / m / "checkpoints").rglob("*.safetensors"))
        }
        for m in ("run", "debug")
    }
    assert ckpt["run"] == ckpt["debug"] and len(ckpt["run"]) >= 3


def test_run_and_debug_write_the_same_bytes_with_a_decision_interval(tmp_path):
    """k = 4 (agents.decisions): the held actions, the per-decision transitions and the invalid
    rows of the worlds between two decisions are the same in N processes as in one."""
    k4 = [*TINY, *FAULTY, "learner.n_step=3", "learner.decision_interval=4", "scenario.max_steps=41"]
    fedmarl("run", "--quiet", "--out", str(tmp_path / "run"), *sets(k4))
    fedmarl("debug", "--quiet", "--out", str(tmp_path / "debug"), *sets(k4))
    for name in ("episodes.csv", "rounds.csv"):
        a, b = (tmp_path / "run" / name).read_bytes(), (tmp_path / "debug" / name).read_bytes()
        assert a == b, name
    ckpt = {
        m: {
            str(p.relative_to(tmp_path / m)): p.read_bytes()
            for p in sorted((tmp_path / m / "checkpoints").rglob("*.safetensors"))
        }
        for m in ("run", "debug")
    }
    assert ckpt["run"] == ckpt["debug"] and len(ckpt["run"]) >= 3
    k1 = [*TINY, *FAULTY, "learner.n_step=1", "scenario.max_steps=41"]
    fedmarl("debug", "--quiet", "--out", str(tmp_path / "k1"), *sets(k1))
    assert (tmp_path / "k1" / "episodes.csv").read_bytes() != (tmp_path / "run" / "episodes.csv").read_bytes()


def test_sigkill_of_a_uav_is_seen_and_the_run_completes_and_it_rejoins(tmp_path):
    out = tmp_path / "kill"
    # Long enough that the swarm, going on without the victim, is still running when it is back.
    proc = _launch(out, ["run.episodes=120", "scenario.max_steps=60"])
    rejoin = None
    try:
        _wait_for(lambda: len(_done_rows(out)) >= 2, 120, "the first episodes")
        procs = json.loads((out / "processes.json").read_text())
        victim, delay = _signal_and_see_the_loss(out, "defender_1", signal.SIGKILL, 10)
        print(f"token of the killed UAV seen gone after {1e3 * delay:.1f} ms")
        assert delay <= 2.0
        # Restart it by hand: it rejoins at the next epoch with the latest global model.
        others = [p["endpoint"] for p in procs["processes"] if p["uav"] not in ("defender_1",)]
        rejoin = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fedmarl",
                "agent",
                "--uav",
                "defender_1",
                "--run-dir",
                str(out),
                "--listen",
                victim["endpoint"],
                *sum((["--connect", e] for e in others), []),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        output, _ = proc.communicate(timeout=180)
        assert proc.returncode == 0, output
        rejoin.wait(timeout=30)
    finally:
        for p in (proc, rejoin):
            if p is not None and p.poll() is None:
                p.kill()
    eps = rows(out / "episodes.csv")
    assert any(r["status"] == "aborted" for r in eps)
    keys = Counter((r["world"], r["episode"]) for r in eps)
    assert max(keys.values()) == 1
    assert len([r for r in eps if r["status"] == "done"]) >= 120
    kinds = [e["event"] for e in _events(out)]
    assert "rejoin" in kinds
    summary = json.loads((out / "summary.json").read_text())
    assert "defender_1" in summary["members"]


def test_a_uav_that_dies_and_never_comes_back_fails_the_run_the_others_completed(tmp_path):
    """The swarm goes on without a killed UAV and completes its budget, but `fedmarl run` does
    not call that a success: it exits 1 naming the UAV and its log (no silent success)."""
    out = tmp_path / "dead"
    proc = _launch(out, ["run.episodes=24", "scenario.max_steps=60"])
    try:
        _wait_for(lambda: len(_done_rows(out)) >= 2, 120, "the first episodes")
        _signal_and_see_the_loss(out, "defender_1", signal.SIGKILL, 10)
        output, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, output
    assert "UAV processes failed: defender_1 (exit -9" in output and "defender_1.log" in output
    assert len(_done_rows(out)) >= 24 and json.loads((out / "summary.json").read_text())["status"] == "completed"


def _epochs(run_dir):
    return [e for e in _events(run_dir) if e["event"] == "epoch"]


def test_sigstop_of_a_uav_the_swarm_goes_on_and_on_sigcont_it_rejoins(tmp_path):
    """Issue 16, item 3: a frozen UAV process (SIGSTOP) is declared gone when its Zenoh lease
    (``transport.lease_ms``, 1 s) runs out; the swarm pauses, records the episodes in flight
    as aborted and goes on without it. On SIGCONT its links come back within about a lease,
    with them the coordinator (it waits ``transport.coordinator_grace_ms`` for that), and it
    rejoins at the next epoch. Nothing hangs, nothing is written twice."""
    out = tmp_path / "frozen"
    proc = _launch(out, ["run.episodes=100", "scenario.max_steps=60"])
    victim = None
    try:
        _wait_for(lambda: len(_done_rows(out)) >= 2, 120, "the first episodes")
        t_stop = time.time()
        victim, delay = _signal_and_see_the_loss(out, "defender_1", signal.SIGSTOP, 10)
        print(f"frozen UAV seen gone after {1e3 * delay:.0f} ms")
        assert delay <= 3.0  # the lease (1 s) and the liveliness round trip
        # The swarm goes on with three: an epoch without it, and episodes done after it.
        _wait_for(lambda: any("defender_1" not in e["members"] for e in _epochs(out)), 20, "an epoch without it")
        n_without = len(_done_rows(out))
        _wait_for(lambda: len(_done_rows(out)) >= n_without + 2, 60, "episodes without the frozen UAV")
        time.sleep(max(0.0, 4.0 - (time.time() - t_stop)))  # frozen for a good few leases
        t_cont = time.time()
        os.kill(victim["pid"], signal.SIGCONT)
        _wait_for(
            lambda: any(e["time"] > t_cont and "defender_1" in e["members"] for e in _epochs(out)),
            30,
            "an epoch with it again",
        )
        back = next(e for e in _epochs(out) if e["time"] > t_cont and "defender_1" in e["members"])
        print(f"rejoined at epoch {back['epoch']} {1e3 * (back['time'] - t_cont):.0f} ms after SIGCONT")
        output, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, output
    finally:
        if victim is not None and _alive(victim["pid"]):
            os.kill(victim["pid"], signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
    eps = rows(out / "episodes.csv")
    assert any(r["status"] == "aborted" for r in eps)
    assert max(Counter((r["world"], r["episode"]) for r in eps).values()) == 1
    assert len([r for r in eps if r["status"] == "done"]) >= 100
    assert max(Counter((r["group"], r["round"]) for r in rows(out / "rounds.csv")).values()) == 1
    log = (out / "logs" / "defender_1.log").read_text()
    assert "coordinator_lost" not in log, log[-500:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and "defender_1" in summary["members"]
    # It took part in the rounds after it was back: its own update is in a later round.
    later = [r for r in rows(out / "rounds.csv") if "defender_1" in r.get("participants", "")]
    assert later and int(later[-1]["round"]) > 0
    _wait_for(lambda: not _alive(victim["pid"]), 10, "the frozen UAV's process to exit")


def test_ctrl_c_leaves_no_orphans_and_resume_continues_without_duplicates(tmp_path):
    out = tmp_path / "resume"
    proc = _launch(out, ["run.episodes=30", "scenario.max_steps=60"])
    try:
        _wait_for(lambda: len(_done_rows(out)) >= 4, 120, "the first episodes")
        procs = json.loads((out / "processes.json").read_text())
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    assert "--resume" in output
    pids = [p["pid"] for p in procs["processes"] if p["role"] == "agent"]
    _wait_for(lambda: not any(_alive(p) for p in pids), 10, "every UAV process to exit")
    before = rows(out / "episodes.csv")
    assert json.loads((out / "summary.json").read_text())["status"] == "stopped"
    assert (out / "checkpoints" / "agents" / "defender_0").is_dir()
    # Stopped before its budget: each learner kept its replay buffer (run.save_buffers).
    for d in ("defender_0", "defender_1", "defender_2"):
        meta = json.loads((out / "checkpoints" / "agents" / d / "meta.json").read_text())
        assert meta["has_buffer"] is True, d
    fedmarl("run", "--quiet", "--resume", str(out))
    after = rows(out / "episodes.csv")
    assert after[: len(before)] == before  # append-only
    keys = Counter((r["world"], r["episode"]) for r in after)
    assert max(keys.values()) == 1
    assert len([r for r in after if r["status"] == "done"]) >= 30


def test_unknown_key_fails_before_any_process_starts(tmp_path):
    p = fedmarl("run", "--out", str(tmp_path / "bad"), "--set", "scenario.n_defenderz=2", check=False)
    assert p.returncode == 2
    assert "scenario.n_defenderz" in p.stderr
    assert not (tmp_path / "bad" / "processes.json").exists()


LOST_BOUND_S = 15.0  # a killed coordinator's sessions close at once; each UAV then saves and exits


def test_sigkill_of_the_coordinator_every_uav_saves_and_exits_and_resume_finishes(tmp_path):
    """Issue 16, item 4: SIGKILL the coordinator (`fedmarl run`'s own process) mid-run. Every UAV
    process notices (its token is gone), saves what a resume needs and exits within
    LOST_BOUND_S, leaving no orphan; `fedmarl run --resume` then finishes the budget with no
    row lost or written twice."""
    out = tmp_path / "killed"
    proc = _launch(out, ["run.episodes=30", "scenario.max_steps=60"])
    pids = []
    try:
        _wait_for(lambda: len(_done_rows(out)) >= 4, 120, "the first episodes")
        procs = json.loads((out / "processes.json").read_text())
        pids = [p["pid"] for p in procs["processes"] if p["role"] == "agent"]
        killed = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        _wait_for(lambda: not any(_alive(p) for p in pids), LOST_BOUND_S, "every UAV process to exit")
        took = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in pids:  # none should be left; if one is, it must not outlive the test
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    assert took < LOST_BOUND_S
    for u in ("defender_0", "defender_1", "defender_2", "intruder_0"):
        log = (out / "logs" / f"{u}.log").read_text()
        assert f"{u}: coordinator_lost" in log, log[-500:]
    for d in ("defender_0", "defender_1", "defender_2"):  # saved, with the replay buffer (interrupted)
        meta = json.loads((out / "checkpoints" / "agents" / d / "meta.json").read_text())
        assert meta["has_buffer"] is True, d
    before = [r for r in rows(out / "episodes.csv") if None not in r.values()]  # a torn last line is cut on resume
    rounds_before = [r for r in rows(out / "rounds.csv") if None not in r.values()]
    p = fedmarl("run", "--quiet", "--resume", str(out), timeout=300)
    assert p.returncode == 0
    after = rows(out / "episodes.csv")
    assert after[: len(before)] == before  # append-only: nothing lost
    assert max(Counter((r["world"], r["episode"]) for r in after).values()) == 1  # nothing twice
    assert len([r for r in after if r["status"] == "done"]) >= 30
    rounds = rows(out / "rounds.csv")
    assert rounds[: len(rounds_before)] == rounds_before
    assert max(Counter((r["group"], r["round"]) for r in rounds).values()) == 1
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"

"""Two OS processes over Zenoh on tcp/127.0.0.1: messages both ways, and a token that vanishes on SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from fedmarl import keys, wire
from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports, tcp_endpoint

CHILD = Path(__file__).with_name("zenoh_child.py")
RUN = "proc-test"
KILL_BOUND_S = 2.0


def _state(tick: int) -> wire.StateMsg:
    rng = np.random.default_rng(tick)
    return wire.StateMsg(
        run=RUN,
        sender="parent",
        tick=tick,
        epoch=0,
        state=rng.standard_normal((8, 5)),
        obs=rng.standard_normal((8, 12)).astype(np.float32),
        action=rng.standard_normal((8, 2)).astype(np.float32),
    )


def test_two_processes_exchange_messages_and_see_a_killed_token_vanish(python, env):
    (port,) = free_tcp_ports(1)
    ep = tcp_endpoint(port)
    proc = subprocess.Popen(
        [python, str(CHILD), ep, RUN], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout.readline().strip() == "READY", proc.stderr.read()
        with ZenohBus(connect=[ep], lease_ms=500) as bus:
            watch = bus.watch_tokens(keys.alive(RUN, "*"))
            replies = bus.subscribe(keys.state(RUN, "child"))
            assert watch.recv(timeout=10) == (keys.alive(RUN, "child"), True)
            # Until the child's subscription has reached us, a publication may find no one: retry tick 0.
            first = None
            deadline = time.monotonic() + 10
            while first is None and time.monotonic() < deadline:
                bus.publish(keys.state(RUN, "parent"), wire.encode(_state(0)))
                first = replies.recv(timeout=0.1)
            assert first is not None, "no reply from the child process"
            n = 50
            for t in range(1, n + 1):
                bus.publish(keys.state(RUN, "parent"), wire.encode(_state(t)))
            got = {}
            deadline = time.monotonic() + 10
            while len(got) < n and time.monotonic() < deadline:
                item = replies.recv(timeout=0.1)
                if item is not None:
                    msg = wire.decode(item[1])
                    got[msg.tick] = msg
            assert set(range(1, n + 1)) <= set(got)
            for t in (1, 17, n):
                sent = _state(t)
                assert got[t].sender == "child" and got[t].run == RUN
                np.testing.assert_array_equal(got[t].state, sent.state * 2)
                np.testing.assert_array_equal(got[t].obs, sent.obs)

            t0 = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            gone = watch.recv(timeout=KILL_BOUND_S + 1)
            delay = time.monotonic() - t0
            print(f"\nliveliness token vanished {delay * 1e3:.1f} ms after SIGKILL")
            assert gone == (keys.alive(RUN, "child"), False)
            assert delay <= KILL_BOUND_S
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


def test_child_process_exits_cleanly_after_close(python, env):
    """A process with subscribers and a token declared exits promptly on its own (no hang at exit)."""
    code = (
        "from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports, tcp_endpoint\n"
        "b = ZenohBus(listen=[tcp_endpoint(free_tcp_ports(1)[0])])\n"
        "b.subscribe('fedmarl/x/**'); b.watch_tokens('fedmarl/x/alive/*'); b.declare_token('fedmarl/x/alive/me')\n"
        "b.publish('fedmarl/x/state/me', b'1')\n"
        "print('bye', flush=True)\n"  # no close(): the atexit hook must do it
    )
    t0 = time.monotonic()
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=30, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "bye"
    print(f"\nchild with open bus exited in {time.monotonic() - t0:.2f} s")


def test_ctrl_c_interrupts_a_blocking_recv(python, env):
    code = (
        "import sys\n"
        "from fedmarl.zenoh_bus import ZenohBus, free_tcp_ports, tcp_endpoint\n"
        "with ZenohBus(listen=[tcp_endpoint(free_tcp_ports(1)[0])]) as b:\n"
        "    s = b.subscribe('fedmarl/x/**')\n"
        "    print('waiting', flush=True)\n"
        "    try:\n"
        "        s.recv()\n"
        "    except KeyboardInterrupt:\n"
        "        print('interrupted', flush=True)\n"
    )
    proc = subprocess.Popen([python, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "waiting"
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        assert "interrupted" in out, err
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)

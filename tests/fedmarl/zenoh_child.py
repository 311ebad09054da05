"""Child process for test_zenoh_processes.py: echoes state messages over Zenoh until killed.

Usage: python zenoh_child.py ENDPOINT RUN
Listens on ENDPOINT, declares ``alive/child``, answers each StateMsg on ``state/parent`` with a
StateMsg on ``state/child`` carrying the same tick and the state doubled.
"""

from __future__ import annotations

import sys

from fedmarl import keys, wire
from fedmarl.zenoh_bus import ZenohBus


def main() -> None:
    endpoint, run = sys.argv[1], sys.argv[2]
    with ZenohBus(listen=[endpoint], lease_ms=500) as bus:
        inbox = bus.subscribe(keys.state(run, "parent"))
        bus.declare_token(keys.alive(run, "child"))
        print("READY", flush=True)
        while True:
            item = inbox.recv(timeout=1.0)
            if item is None:
                continue
            msg = wire.decode(item[1])
            if msg.tick < 0:
                break
            reply = wire.StateMsg(
                run=run,
                sender="child",
                tick=msg.tick,
                epoch=msg.epoch,
                state=msg.state * 2,
                obs=msg.obs,
                action=msg.action,
            )
            bus.publish(keys.state(run, "child"), wire.encode(reply))


if __name__ == "__main__":
    main()

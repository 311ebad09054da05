"""`fedmarl run`: the coordinator in this process, one OS process per UAV, over Zenoh.

Every UAV process opens its own Zenoh session in peer mode on an explicit loopback endpoint
and connects to the coordinator and to every UAV started before it (a full mesh; no
multicast needed). The children run in their own session (process group), so a Ctrl-C on
the terminal reaches only this launcher, which stops the swarm in order: the UAVs save their
learners, in-flight episodes are written as aborted, and the run directory stays resumable.
A second Ctrl-C kills everything.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from fedmarl.agents.process import can_pin, cpu_sets
from fedmarl.coordinator.build import build_coordinator, open_bus
from fedmarl.coordinator.loggers import open_loggers
from fedmarl.coordinator.plan import Plan
from fedmarl.coordinator.progress import Progress
from fedmarl.coordinator.summary import write_summary

from fedmarl.config import ConfigError
from fedmarl.keys import COORDINATOR, OBSERVER
from fedmarl.security import identity_of, make_certs
from fedmarl.zenoh_bus import free_tcp_ports, tcp_endpoint


def agent_command(plan: Plan, uav: str, listen: str, connect: list[str], cpus=None) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "fedmarl",
        "agent",
        "--uav",
        uav,
        "--run-dir",
        str(plan.run_dir),
        "--listen",
        listen,
        "--supervised",
    ]
    if cpus:
        cmd += ["--cpus", ",".join(map(str, cpus))]
    for c in connect:
        cmd += ["--connect", c]
    if plan.config.transport.zenoh_config:
        cmd += ["--zenoh-config", str(plan.config.transport.zenoh_config)]
    return cmd


class Launcher:
    """Starts and supervises the UAV processes of one run."""

    def __init__(self, plan: Plan, show_progress: bool = True):
        self.plan = plan
        self.children: dict[str, subprocess.Popen] = {}
        self.progress = Progress(enabled=show_progress, every_episodes=plan.config.run.log_every)
        self._interrupts = 0

    def _on_sigint(self, signum, frame) -> None:
        self._interrupts += 1
        if self._interrupts >= 2:
            self.kill_all()
            raise KeyboardInterrupt

    def kill_all(self) -> None:
        for p in self.children.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass

    def placement(self) -> list[tuple[int, ...] | None]:
        """The CPUs of each UAV process (``run.pin_cpus``), in ``plan.entities`` order; ``None``: unpinned."""
        n, run = len(self.plan.entities), self.plan.config.run
        cpus = sorted(os.sched_getaffinity(0)) if can_pin() else []
        if not cpus or run.pin_cpus == "never" or (run.pin_cpus == "auto" and n * run.threads < len(cpus)):
            return [None] * n
        return list(cpu_sets(n, run.threads, cpus))

    def ports(self) -> list[int]:
        """The coordinator's TCP port, then each UAV's (``plan.entities`` order): consecutive from
        ``transport.base_port``, or free ones picked now when it is 0."""
        n, base = len(self.plan.entities) + 1, self.plan.config.transport.base_port
        if base:
            if base + n - 1 > 65535:
                raise ConfigError("transport.base_port", f"{n} ports from {base} pass 65535")
            return list(range(base, base + n))
        return free_tcp_ports(n, self.plan.config.transport.host)

    def endpoints(self) -> tuple[str, dict[str, str]]:
        """The coordinator's endpoint and each UAV's, on ``transport.host`` at :meth:`ports`
        (``tls/`` in secure mode)."""
        host, secure, uavs = self.plan.config.transport.host, self.plan.config.transport.secure, self.plan.entities
        ports = self.ports()
        return tcp_endpoint(ports[0], host, secure), {u: tcp_endpoint(p, host, secure) for u, p in zip(uavs, ports[1:])}

    def run(self) -> int:
        plan = self.plan
        host = plan.config.transport.host
        uavs = list(plan.entities)
        secure = plan.config.transport.secure
        coord_ep, eps = self.endpoints()
        if secure:  # a run CA and a certificate per process (and the watcher's), unless the config names its own
            make_certs(
                plan.config.transport.certs or plan.run_dir / "certs",
                [COORDINATOR, *uavs, OBSERVER],
                hosts=sorted({host, "127.0.0.1", "localhost"}),
            )
        bus = open_bus(plan.config, listen=[coord_ep], connect=[], identity=identity_of(plan, COORDINATOR))
        old = signal.signal(signal.SIGINT, self._on_sigint)
        logs = plan.run_dir / "logs"
        logs.mkdir(exist_ok=True)
        t0 = time.monotonic()
        coord = None
        loggers = open_loggers(plan)
        try:
            coord = build_coordinator(plan, bus, on_progress=self.progress, loggers=loggers)
            procs = [{"role": "coordinator", "uav": None, "pid": os.getpid(), "endpoint": coord_ep}]
            for k, (u, cpus) in enumerate(zip(uavs, self.placement())):
                connect = [coord_ep] + [eps[v] for v in uavs[:k]]
                log = open(logs / f"{u}.log", "ab")
                self.children[u] = subprocess.Popen(
                    agent_command(plan, u, eps[u], connect, cpus),
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                    cwd=os.getcwd(),
                    env={**os.environ, "PYTHONUNBUFFERED": "1"},
                )
                log.close()
                procs.append(
                    {
                        "role": "agent",
                        "uav": u,
                        "pid": self.children[u].pid,
                        "endpoint": eps[u],
                        "cpus": list(cpus) if cpus else None,
                    }
                )
            plan.rundir.write_json("processes.json", {"coordinator_endpoint": coord_ep, "processes": procs})

            def watch_children(busy: bool) -> bool:
                if coord.epoch < 0 or (coord.epoch == 0 and coord.phase == coord.STARTING):
                    dead = {u: p.returncode for u, p in self.children.items() if p.poll() is not None}
                    if dead:
                        raise RuntimeError(
                            "UAV processes exited before the run started: "
                            + ", ".join(f"{u} (exit {rc}; see {logs / (u + '.log')})" for u, rc in dead.items())
                        )
                if all(p.poll() is not None for p in self.children.values()) and coord.phase != coord.DONE:
                    # Nobody left to report: close what we have.
                    coord.request_stop("all UAV processes exited")
                    coord.step()
                    coord._close()
                return busy

            coord.serve(stop_check=lambda: bool(self._interrupts), each_pass=watch_children)
            self.progress.close(coord.progress())
            self._reap(timeout=20.0)
            status = coord.status
            write_summary(plan, coord, wall_s=time.monotonic() - t0)
            failed = {u: p.returncode for u, p in self.children.items() if p.returncode not in (0, None)}
            if status == "stopped":
                print(f"stopped; resume with: fedmarl run --resume {plan.run_dir}", file=sys.stderr)
                return 130
            if status == "failed":  # no silent success: every UAV gone is a failed run
                print(
                    "run failed: " + ", ".join(sorted(self.plan.entities)) + " all left; see events.jsonl",
                    file=sys.stderr,
                )
                return 1
            # A UAV whose process failed and that did not come back to finish with the others
            # (a crash, a kill nobody restarted) fails the run, even when the rest completed it.
            unfinished = {u: rc for u, rc in failed.items() if coord.finished_status(u) != "completed"}
            if unfinished or (failed and status != "completed"):
                print(
                    "UAV processes failed: "
                    + ", ".join(
                        f"{u} (exit {rc}; see {logs / (u + '.log')})" for u, rc in (unfinished or failed).items()
                    ),
                    file=sys.stderr,
                )
                return 1
            return 0
        finally:
            self.kill_all() if any(p.poll() is None for p in self.children.values()) and self._interrupts >= 2 else None
            self._reap(timeout=10.0)
            signal.signal(signal.SIGINT, old)
            bus.close()
            loggers.close()

    def _reap(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for p in self.children.values():
            left = max(deadline - time.monotonic(), 0.0)
            try:
                p.wait(timeout=left)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()

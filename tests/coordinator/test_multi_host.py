"""Separate hosts (issue 16, item 5): the README's multi-host recipe, run as written, in network
namespaces joined by veth pairs through a bridge, with a bandwidth cap on one host's link.

Each "# host X" of the README's "Several hosts" block becomes a network namespace with its own
address (10.0.0.1, .2, .3 for A, B, C) and its own port space; a fourth namespace holds the
bridge. The rows the coordinator writes must equal `fedmarl debug`'s for the same config and
seed. Needs root (``ip netns``); skipped with the reason otherwise.
"""

import os
import re
import shlex
import subprocess
import sys
import uuid

import pytest

from tests.coordinator.conftest import FAULTY, ROOT, TINY, fedmarl

CAP = "rate 4mbit burst 32kbit latency 200ms"  # host C's uplink (tc tbf; netem is not in these kernels)
README = ROOT / "README.md"


def _sh(*cmd, check=True):
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def _netns_allowed() -> str | None:
    """Why this machine cannot build namespaces, or None."""
    if os.geteuid() != 0:
        return "needs root for ip netns"
    probe = f"fm-probe-{os.getpid()}"
    try:
        r = _sh("ip", "netns", "add", probe, check=False)
    except FileNotFoundError:
        return "no ip(8) on this machine"
    if r.returncode != 0:
        return f"ip netns add is not permitted here: {r.stderr.strip()}"
    _sh("ip", "netns", "del", probe, check=False)
    return None


def recipe() -> dict[str, list[list[str]]]:
    """The commands of the README's "Several hosts" block, by host label, as argument lists."""
    text = README.read_text()
    section = text.split("## Several hosts", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    hosts: dict[str, list[list[str]]] = {}
    host = None
    for line in block.splitlines():
        m = re.match(r"#\s*host (\w+)", line.strip())
        if m:
            host = m.group(1)
            hosts[host] = []
        elif line.strip() and host is not None:
            hosts[host].append(shlex.split(line))
    return hosts


def _toml(sets: list[str]) -> str:
    """A config file from dotted ``key=value`` settings (values as TOML literals)."""
    tables: dict[str, dict[str, str]] = {}
    for s in sets:  # a later setting of a key wins, as with --set
        key, value = s.split("=", 1)
        table, leaf = key.rsplit(".", 1)
        tables.setdefault(table, {})[leaf] = value
    return "".join(f"[{t}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items()) + "\n" for t, kv in tables.items())


class Hosts:
    """Namespaces ``<tag>-A``, ``-B``, ... on one bridge, each host k at 10.0.0.k."""

    def __init__(self, labels: list[str]):
        self.tag = f"fm{uuid.uuid4().hex[:6]}"
        self.switch = f"{self.tag}-sw"
        self.ns = {h: f"{self.tag}-{h}" for h in labels}
        self.ip = {h: f"10.0.0.{k + 1}" for k, h in enumerate(labels)}
        self.dev = {h: f"{self.tag}{h}" for h in labels}  # host side of the veth (in its namespace)

    def up(self) -> None:
        _sh("ip", "netns", "add", self.switch)
        self._in(self.switch, "ip", "link", "add", "br0", "type", "bridge")
        self._in(self.switch, "ip", "link", "set", "br0", "up")
        for h, ns in self.ns.items():
            _sh("ip", "netns", "add", ns)
            port = f"{self.tag}p{h}"
            _sh("ip", "link", "add", self.dev[h], "type", "veth", "peer", "name", port)
            _sh("ip", "link", "set", self.dev[h], "netns", ns)
            _sh("ip", "link", "set", port, "netns", self.switch)
            self._in(self.switch, "ip", "link", "set", port, "master", "br0")
            self._in(self.switch, "ip", "link", "set", port, "up")
            self._in(ns, "ip", "addr", "add", f"{self.ip[h]}/24", "dev", self.dev[h])
            self._in(ns, "ip", "link", "set", self.dev[h], "up")
            self._in(ns, "ip", "link", "set", "lo", "up")

    def cap(self, h: str, spec: str) -> None:
        self._in(self.ns[h], "tc", "qdisc", "add", "dev", self.dev[h], "root", "tbf", *spec.split())

    def sent_bytes(self, h: str) -> int:
        """Bytes that left host ``h`` through its capped link (the tbf qdisc's counter)."""
        out = self._in(self.ns[h], "tc", "-s", "qdisc", "show", "dev", self.dev[h]).stdout
        return int(re.search(r"Sent (\d+) bytes", out).group(1))

    def down(self) -> None:
        for ns in [*self.ns.values(), self.switch]:  # deleting a namespace deletes its veth ends
            _sh("ip", "netns", "del", ns, check=False)

    def left(self) -> list[str]:
        names = _sh("ip", "netns", "list").stdout
        return [ns for ns in [*self.ns.values(), self.switch] if ns in names]

    @staticmethod
    def _in(ns, *cmd):
        return _sh("ip", "netns", "exec", ns, *cmd)

    def popen(self, h, argv, log):
        return subprocess.Popen(
            ["ip", "netns", "exec", self.ns[h], *argv],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )


def test_readme_recipe_is_what_this_test_runs():
    hosts = recipe()
    assert len(hosts) >= 2 and all(hosts.values()), hosts
    verbs = [cmd[1] for cmds in hosts.values() for cmd in cmds]
    assert verbs.count("coordinator") == 1 and verbs.count("agent") >= 2, verbs


def test_separate_hosts_in_network_namespaces_write_debugs_rows(tmp_path):
    why = _netns_allowed()
    if why:
        pytest.skip(why)
    steps = recipe()
    config = tmp_path / "my.toml"
    config.write_text(_toml(TINY + FAULTY + ["run.episodes=12"]))
    out = tmp_path / "runs"
    argvs: dict[str, list[list[str]]] = {}
    for h, cmds in steps.items():
        argvs[h] = []
        for cmd in cmds:
            assert cmd[0] == "fedmarl", cmd
            argv = [sys.executable, "-m", "fedmarl", *cmd[1:]]
            argv = [str(config) if a == "my.toml" else a for a in argv]
            argv = [str(out / a.split("/", 1)[1]) if a.startswith("runs/") else a for a in argv]
            argvs[h].append(argv)
    labels = list(steps)
    net = Hosts(labels)
    # The README's addresses are the hosts': host A is 10.0.0.1, the agents connect to it.
    for cmds in steps.values():
        for cmd in cmds:
            for a in cmd:
                for ip in re.findall(r"\d+\.\d+\.\d+\.\d+", a):
                    assert ip == "0.0.0.0" or ip in net.ip.values(), (a, net.ip)
    coordinator_host = next(h for h, cmds in steps.items() if any(c[1] == "coordinator" for c in cmds))
    procs = []
    try:
        net.up()
        net.cap(labels[-1], CAP)
        logs = tmp_path / "logs"
        logs.mkdir()
        for h in [coordinator_host] + [h for h in labels if h != coordinator_host]:
            for k, argv in enumerate(argvs[h]):
                procs.append((h, net.popen(h, argv, open(logs / f"{h}{k}.log", "w"))))
        coord = procs[0][1]
        try:
            rc = coord.wait(timeout=240)
        except subprocess.TimeoutExpired:
            rc = "still running after 240 s"
        if rc != 0:  # every host's log tells what happened (a timeout before them says nothing)
            tails = {f.name: f.read_text()[-1500:] for f in sorted(logs.iterdir())}
            raise AssertionError(f"the coordinator: {rc}; " + "\n".join(f"--- {k}:\n{v}" for k, v in tails.items()))
        for h, p in procs[1:]:
            assert p.wait(timeout=30) == 0, h
        sent = net.sent_bytes(labels[-1])
    finally:
        for _, p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        net.down()
    assert net.left() == []
    run_dir = next(out.iterdir())
    fedmarl("debug", str(config), "--quiet", "--out", str(tmp_path / "debug"))
    for name in ("episodes.csv", "rounds.csv"):
        assert (run_dir / name).read_bytes() == (tmp_path / "debug" / name).read_bytes(), name
    # The capped link carried host C's share of the run: its UAVs' states and updates.
    print(f"host {labels[-1]} sent {sent} bytes through its {CAP} link")
    assert sent > 100_000

"""Secure mode (``transport.secure = true``): mutual TLS on every Zenoh link and Zenoh's own
access control, generated from the run's plan (issue 15; docs/security.md).

- :func:`make_certs`: a run CA and one certificate per process, its common name the process's
  name (``coordinator`` or the UAV id), made with the ``openssl`` command line; private keys
  are written ``0600``.
- :func:`access_control`: the ``access_control`` section every process of the run loads.
  Default deny. A peer, known by its certificate's common name, may put only on its own keys
  (a UAV: ``state/<uav>``, ``fed/up/<group>/<uav>``, ``episodes/<uav>``, ``ctl/<uav>/*``;
  the coordinator: ``fed/global/*``, ``ctl/coordinator/*``), declare only
  its own liveliness token, and subscribe only to what its role reads. The ``observer``
  (``fedmarl watch``) may subscribe to what it shows and nothing else: no put, no token. Each process applies
  it to what comes in on its links (``ingress``), so a member's certificate cannot speak as
  another member or as the coordinator, and a session without a certificate of the run's CA
  never gets a link at all.
- :class:`Identity`: what one process opens its session with (the files and the rules).

Zenoh does the enforcement; nothing here inspects traffic.
"""

from __future__ import annotations

import ipaddress
import json
import os
import shutil
import subprocess
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fedmarl import keys
from fedmarl.schema import ConfigError

__all__ = ["Identity", "make_certs", "access_control", "identity", "identity_of", "CertError", "cert_files"]

COORDINATOR = keys.COORDINATOR
OBSERVER = keys.OBSERVER
DAYS = 825  # certificate lifetime (days); a run's CA is made per run, so it needs no rotation here


class CertError(RuntimeError):
    """Certificates could not be made or are missing."""


def cert_files(certs: str | Path, name: str) -> tuple[Path, Path]:
    """``(<certs>/<name>.pem, <certs>/<name>.key)``: one process's certificate and key."""
    d = Path(certs)
    return d / f"{name}.pem", d / f"{name}.key"


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("secure mode makes its certificates with the openssl command, which is not on PATH")
    p = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {p.stderr.strip()[-400:]}")


def make_certs(
    certs: str | Path, names: Iterable[str], hosts: Iterable[str] = ("127.0.0.1", "localhost"), days: int = DAYS
) -> Path:
    """Make (or complete) a run's certificates in ``certs``: ``ca.pem`` / ``ca.key`` (kept if
    there) and ``<name>.pem`` / ``<name>.key`` for each name not yet there, signed by the CA,
    with common name ``name`` and ``hosts`` as subject alternative names (IPs and DNS names
    the processes listen on). EC P-256 keys. Returns the directory."""
    d = Path(certs)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    san = ",".join(f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in hosts)
    if not (d / "ca.pem").exists() or not (d / "ca.key").exists():
        _openssl(
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            str(days),
            "-subj",
            "/CN=fedmarl run CA",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
            cwd=d,
        )
    for name in names:
        keys.check_name(name, "process name")
        pem, key = cert_files(d, name)
        if pem.exists() and key.exists():
            continue
        ext = d / f".{name}.ext"
        ext.write_text(
            f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
            "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        try:
            _openssl(
                "req",
                "-newkey",
                "ec",
                "-pkeyopt",
                "ec_paramgen_curve:prime256v1",
                "-nodes",
                "-keyout",
                key.name,
                "-out",
                f".{name}.csr",
                "-subj",
                f"/CN={name}",
                cwd=d,
            )
            _openssl(
                "x509",
                "-req",
                "-in",
                f".{name}.csr",
                "-CA",
                "ca.pem",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-out",
                pem.name,
                "-days",
                str(days),
                "-extfile",
                ext.name,
                cwd=d,
            )
        finally:
            ext.unlink(missing_ok=True)
            (d / f".{name}.csr").unlink(missing_ok=True)
    for p in d.glob("*.key"):
        os.chmod(p, 0o600)
    return d


def _is_ip(h: str) -> bool:
    try:
        ipaddress.ip_address(h)
        return True
    except ValueError:
        return False


_ALL = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def access_control(run: str, uavs: Iterable[str], groups: Mapping[str, Iterable[str]]) -> dict[str, Any]:
    """The ``access_control`` config of a run: default deny, each process's keys its own.

    ``uavs``: every UAV process; ``groups``: federation group -> members. The same rules go
    to every process; each enforces them on what its peers send it (``ingress``), and lets
    out what it sends itself (``egress``) on the run's keys, since a peer only receives
    what it may subscribe to.
    """
    uavs = list(uavs)
    if OBSERVER in uavs or COORDINATOR in uavs:
        raise ValueError(
            f"a UAV may not be named {OBSERVER!r} or {COORDINATOR!r}: those are the run's other identities"
        )
    group_of = {m: g for g, ms in groups.items() for m in ms}
    rules: list[dict] = [
        {
            "id": "egress",
            "permission": "allow",
            "flows": ["egress"],
            "messages": _ALL,
            "key_exprs": [keys.run_prefix(run) + "/**"],
        },
        {
            "id": "watch",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_liveliness_subscriber", "liveliness_query", "reply"],
            "key_exprs": [keys.alive_all(run)],
        },
    ]
    subjects: list[dict] = []
    policies: list[dict] = []

    def own(name: str, puts: list[str], reads: list[str]) -> None:
        rid = f"own:{name}"
        rules.append(
            {"id": f"{rid}:put", "permission": "allow", "flows": ["ingress"], "messages": ["put"], "key_exprs": puts}
        )
        rules.append(
            {
                "id": f"{rid}:token",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": [keys.alive(run, name)],
            }
        )
        rules.append(
            {
                "id": f"{rid}:read",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["declare_subscriber"],
                "key_exprs": reads,
            }
        )
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append(
            {
                "id": f"policy:{name}",
                "subjects": [name],
                "rules": ["egress", "watch", f"{rid}:put", f"{rid}:token", f"{rid}:read"],
            }
        )

    own(
        COORDINATOR,
        [keys.fed_global_all(run), keys.ctl_from(run, COORDINATOR)],
        [keys.episodes_all(run), keys.fed_up_all(run), keys.ctl_all(run)],
    )
    for u in uavs:
        puts = [keys.state(run, u), keys.episodes(run, u), keys.ctl_from(run, u)]
        reads = [keys.state_all(run), keys.ctl_from(run, COORDINATOR)]
        g = group_of.get(u)
        if g is not None:
            puts.append(keys.fed_up(run, g, u))
            reads.append(keys.fed_global(run, g))
        own(u, puts, reads)
    # The watcher reads and never speaks: no put rule and no token rule, so default deny holds.
    rules.append(
        {
            "id": f"{OBSERVER}:read",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_subscriber"],
            "key_exprs": keys.observed(run),
        }
    )
    subjects.append({"id": OBSERVER, "cert_common_names": [OBSERVER]})
    policies.append(
        {"id": f"policy:{OBSERVER}", "subjects": [OBSERVER], "rules": ["egress", "watch", f"{OBSERVER}:read"]}
    )
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Identity:
    """What one process of a secure run opens its Zenoh session with."""

    name: str
    """``coordinator`` or the UAV id: its certificate's common name."""
    ca: Path
    cert: Path
    key: Path
    acl: dict = field(default_factory=dict, compare=False)
    """The run's ``access_control`` section (:func:`access_control`)."""

    def tls_config(self) -> dict[str, Any]:
        """``transport/link/tls``: our certificate both ways, peers checked against the run CA."""
        cert, key, ca = str(self.cert), str(self.key), str(self.ca)
        return {
            "root_ca_certificate": ca,
            "listen_certificate": cert,
            "listen_private_key": key,
            "connect_certificate": cert,
            "connect_private_key": key,
            "enable_mtls": True,
            "verify_name_on_connect": False,
        }  # peers are known by their CN below, not by host names

    def apply(self, conf: Any) -> None:
        """Put TLS and access control into a ``zenoh.Config``."""
        conf.insert_json5("transport/link/tls", json.dumps(self.tls_config()))
        if self.acl:
            conf.insert_json5("access_control", json.dumps(self.acl))


def identity(
    transport: Any,
    run: str,
    uavs: Iterable[str],
    groups: Mapping[str, Iterable[str]],
    name: str,
    run_dir: str | Path | None = None,
) -> Identity | None:
    """The identity of process ``name`` of a run, or ``None`` when ``transport.secure`` is off.

    Its files are in ``transport.certs``, else ``<run_dir>/certs``; they must be there
    (``fedmarl certs`` makes them; ``fedmarl run`` makes its own)."""
    if not getattr(transport, "secure", False):
        return None
    certs = transport.certs or (Path(run_dir) / "certs" if run_dir is not None else None)
    if certs is None:
        raise ConfigError("transport.certs", "transport.secure = true needs a directory made by `fedmarl certs`")
    cert, key = cert_files(certs, name)
    ca = Path(certs) / "ca.pem"
    missing = [str(p) for p in (ca, cert, key) if not p.is_file()]
    if missing:
        raise ConfigError(
            "transport.certs",
            f"secure mode: missing {', '.join(missing)} (make them with `fedmarl certs {certs} --run CONFIG`)",
        )
    return Identity(name=name, ca=ca, cert=cert, key=key, acl=access_control(run, uavs, groups))


def identity_of(plan: Any, name: str) -> Identity | None:
    """:func:`identity` of process ``name`` of a ``fedmarl.coordinator.plan.Plan`` (duck-typed)."""
    return identity(plan.config.transport, plan.run_id, plan.entities, plan.groups, name, plan.run_dir)

"""Every key of the run config does something (issue 16, item 1).

The walk below perturbs each leaf of the run config (``fedmarl.config.Config``: its tables'
fields, every fault knob of every link class, the scenario's and the learner's keys that the
default config writes) and checks that what the runtime builds from it changes: the agents'
specs and learners, the coordinator's spec, the Zenoh session's settings, the launcher's
endpoints and CPUs, and the fault model's decisions on a fixed stream of messages. A key that
only shapes output is listed in ``OUTPUT_ONLY`` with its reason (and must then change none of
that). A knob that validates and then does nothing fails here.
"""

from __future__ import annotations

import dataclasses
import io
import re
import typing
from typing import Any

import pytest
from fedmarl.coordinator.build import build_agent, build_coordinator, fault_model, open_bus
from fedmarl.coordinator.plan import RUNTIME_LEARNER_KEYS, plan_from_config
from fedmarl.coordinator.runners import learn_workers

from fedmarl import config as fconfig
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError, load_config
from fedmarl.faults import LINK_CLASSES, LinkFaults

# The default config with a replay small enough to build a learner per perturbation.
BASE = ["learner.buffer_size=4096", "learner.learning_starts=1000", "scenario.n_defenders=3"]

OUTPUT_ONLY = {
    "run.out": "the directory that holds run directories (where the files go, not what runs)",
    "run.log_every": "how often a progress line is written to a log (test_log_every_spaces_the_plain_progress_lines)",
    # where the scalars go besides the CSV files (tests/coordinator/test_loggers.py)
    "log.tensorboard": "TensorBoard event files in the run directory (test_debug_writes_event_files_*)",
    "log.wandb": "the scalars to W&B (test_wandb_and_mlflow_get_every_scalar)",
    "log.wandb_project": "the W&B project (test_wandb_and_mlflow_get_every_scalar)",
    "log.mlflow": "the scalars to MLflow (test_wandb_and_mlflow_get_every_scalar)",
    "log.mlflow_experiment": "the MLflow experiment (test_wandb_and_mlflow_get_every_scalar)",
    "log.mlflow_uri": "the MLflow tracking URI (test_wandb_and_mlflow_get_every_scalar)",
}

NOT_OURS: set[str] = set()  # keys another issue owns (none now)

# Where a key matters only beside another setting, the settings to perturb it in (the first
# that shows a change counts).
BASES: dict[str, list] = {
    # (the default's encircle keys are not avoid_v0's: from a config that writes none)
    "scenario.name": [('[scenario]\nname = "encircle_v0"\n[learner]\nalgo = "random"\n', [])],
    "fed.server_lr": [["fed.strategy=fedavgm"]],
    "fed.momentum": [["fed.strategy=fedavgm"]],
    "fed.trim_ratio": [["fed.strategy=trimmed_mean"]],
    "transport.certs": [["transport.secure=true"]],
    "fed.byzantine_attack": [['fed.byzantine=["defender_0"]']],
    # the federation modes' knobs: read by the server in the mode they belong to
    "fed.staleness": [["fed.mode=async"]],
    "fed.staleness_decay": [["fed.mode=async"]],
    "fed.staleness_hinge": [["fed.mode=async", "fed.staleness=hinge", "fed.staleness_decay=10"]],
    "fed.max_staleness": [["fed.mode=async"]],
    "fed.async_alpha": [["fed.mode=async"]],
    "fed.buffer_size": [["fed.mode=buffered"]],
    "fed.partial": [["faults.fed.loss_p=0.5"]],
    # rounds after updates: an on-policy learner's knob (an off-policy one is refused)
    "fed.round_every_updates": [('[scenario]\nname = "encircle_v0"\n[learner]\nalgo = "ppo"\n', [])],
    "fed.retries": [["faults.fed.loss_p=0.5"]],
    # the default's MATD3 weighs its twin critics; MADDPG has one critic, so it takes β = 1 only
    "learner.algo": [["learner.twin_min_weight=1"]],
    # gamma_per_second replaces its learner.gamma
    "learner.gamma_per_second": [('[scenario]\nname = "encircle_v0"\n[learner]\nalgo = "matd3"\n', [])],
}
for _c in LINK_CLASSES:
    for _k in (f.name for f in dataclasses.fields(LinkFaults)):
        BASES[f"faults.{_c}.{_k}"] = [[], [f'faults.{_c}="good"'], [f'faults.{_c}="contested"']]

SPECIAL = {  # TOML literals to try, where the generic rule below does not fit
    "scenario.name": ['"avoid_v0"'],
    "learner.algo": ['"maddpg"', '"random"'],
    "learner.gamma": ["0.9"],
    "learner.critic_input": ['"view"'],
    "learner.shared": ["true"],
    "learner.decision_interval": ["1", "2"],
    "learner.gamma_per_second": ["0.9"],
    "fed.groups": ['{a = ["defender_0", "defender_1"], b = ["defender_2"]}'],
    "fed.quorum": ["0.5"],
    "fed.mode": ['"async"', '"buffered"'],
    "fed.staleness": ['"constant"', '"hinge"'],
    "fed.params": ['["actor", "critic"]'],
    "fed.byzantine": ['["defender_0"]'],
    "transport.listen": ['["tcp/0.0.0.0:7447"]'],
    "transport.connect": ['["tcp/10.0.0.1:7447"]'],
    "transport.zenoh_config": ['"my-zenoh.json5"'],
    "transport.host": ['"127.0.0.2"'],
    "transport.certs": ['"/nonexistent/certs"'],
    "transport.base_port": ["17000"],
    "run.name": ['"other"'],
    "run.out": ['"elsewhere"'],
    "run.max_ticks": ["100"],
    "run.save_buffers": ['"always"', '"never"'],
    "run.pin_cpus": ['"always"', '"never"'],
    "run.init_from": ['"/nonexistent/run"'],
    "log.wandb_project": ['"other"'],
    "log.mlflow_experiment": ['"other"'],
    "log.mlflow_uri": ['"file:///tmp/mlruns"'],  # (a real source: tests/coordinator/test_warm_start.py)
    "faults.links": ['[{src = "defender_0", latency_ms = 200.0}]'],
    "faults.blackouts": ['[{nodes = ["defender_0"], windows = [[1.0, 2.0]]}]'],
    "faults.partitions": ['[{groups = [["defender_0"], ["defender_1"]], start_s = 1.0, end_s = 3.0}]'],
}
for _c in LINK_CLASSES:
    SPECIAL[f"faults.{_c}.preset"] = ['"good"', '"contested"']
    SPECIAL[f"faults.{_c}.blackout_windows"] = ["[[1.0, 2.0]]"]
    SPECIAL[f"faults.{_c}.queue_bytes"] = ["4000"]
    SPECIAL[f"faults.{_c}.blackout_every_s"] = ["5.0"]
    SPECIAL[f"faults.{_c}.bandwidth_bytes_s"] = ["30000.0"]

PROBABILITIES = {"loss_p", "ge_p", "ge_r", "ge_k", "ge_h", "duplicate_p", "corrupt_p"}


# ---------------------------------------------------------------------------- the leaves


def leaves() -> list[tuple[str, Any]]:
    """``(dotted key, type)`` of every leaf of the run config."""
    cfg = load_config(None, BASE)
    out = []

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key, t = f"{prefix}{f.name}", hints[f.name]
            if f.metadata.get("free"):  # the scenario's / learner's own keys that the default writes
                owner = prefix.rstrip(".")
                for k in getattr(cfg, owner).params:
                    out.append((f"{owner}.{k}", None))
            elif dataclasses.is_dataclass(t):
                walk(t, key + ".")
            else:
                out.append((key, t))

    walk(fconfig.Config, "")
    for k in RUNTIME_LEARNER_KEYS:
        if ("learner." + k, None) not in out:
            out.append(("learner." + k, None))
    return out


def _current(cfg, key: str):
    node: Any = cfg
    for part in key.split("."):
        node = (
            node.params.get(part)
            if dataclasses.is_dataclass(node) and not hasattr(node, part) and hasattr(node, "params")
            else getattr(node, part, None)
        )
    return node


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def candidates(key: str, t, value) -> list[str]:
    if key in SPECIAL:
        return SPECIAL[key]
    name = key.rsplit(".", 1)[-1]
    args = typing.get_args(t)
    if typing.get_origin(t) is typing.Literal:
        return [_toml(a) for a in args if a != value]
    if isinstance(value, bool):
        return [_toml(not value)]
    if isinstance(value, int):
        return [str(value // 2 if value > 10 else value + 1)]
    if isinstance(value, float):
        if name in PROBABILITIES:
            return [repr(0.5 if value < 0.25 else value / 4)]
        return [repr(value * 2 if value else 30.0)]
    raise AssertionError(f"no perturbation for {key} = {value!r}: add one to SPECIAL")


# ---------------------------------------------------------------------------- what the runtime gets


class _Recorded(Exception):
    pass


def facts(cfg, mode: str, monkeypatch) -> dict:
    """What the processes of a run of ``cfg`` are given, as plain values."""
    import torch
    from fedmarl.coordinator import build
    from fedmarl.coordinator.launcher import Launcher, agent_command

    from fedmarl.security import identity_of

    def outcome(fn):
        try:
            return fn()
        except (ConfigError, ValueError) as exc:
            return f"refused: {exc}"

    plan = plan_from_config(cfg, None, mode)
    out: dict[str, Any] = {
        "plan": (
            plan.run_id,
            plan.entities,
            plan.learning,
            plan.groups,
            plan.learner_params,
            plan.critic_input,
            plan.shared,
            plan.episode_columns,
            plan.dt,
            plan.deadline_ticks,
        ),
        "scenario": (type(plan.scenario).__name__, repr(plan.scenario.config)),
    }
    from fedmarl.agents import learners as agent_learners

    class Learner:  # what the learner would be built with (building torch nets here is slow)
        def __init__(self, algo, **kw):
            self.made = (algo, sorted((k, repr(v)) for k, v in kw.items()), torch.get_num_threads())

    monkeypatch.setattr(agent_learners, "make_learner", Learner)
    threads = torch.get_num_threads()
    hub = MemoryHub()
    try:
        for u in dict.fromkeys([plan.entities[0], plan.entities[-1]]):
            a = build_agent(plan, u, MemoryBus(hub))
            out[f"agent {u}"] = (
                dataclasses.asdict(a.spec),
                a.learner.made if a.learner is not None else None,
                a.policy is not None,
                a.scripted,
            )
            a.bus.close()
    finally:
        torch.set_num_threads(threads)
    got = {}
    monkeypatch.setattr(build, "Coordinator", lambda spec, bus, rd, **kw: got.setdefault("spec", spec))
    spec = build_coordinator(plan, None)
    fed = spec.fed
    out["coordinator"] = (
        {k: v for k, v in dataclasses.asdict(dataclasses.replace(spec, fed=None, success=None)).items()},
        (fed.max_update_norm, fed.update_norm, fed.norm_action),
        spec.success.__qualname__,
    )
    out["federation"] = _federation_facts(spec, fault_model(plan))

    class Bus:
        def __init__(self, **kw):
            got["bus"] = kw
            raise _Recorded

    monkeypatch.setattr(build, "ZenohBus", Bus)
    ident = outcome(lambda: identity_of(plan, "coordinator"))
    ident = ident if isinstance(ident, str) or ident is None else (str(ident.ca), str(ident.cert), str(ident.key))
    try:
        open_bus(plan.config, [], [])
        out["bus"] = "opened without a session?"
    except _Recorded:
        out["bus"] = got["bus"]
    except ConfigError as exc:
        out["bus"] = f"refused: {exc}"
    out["identity"] = ident
    launcher = Launcher(plan, show_progress=False)
    eps = outcome(launcher.endpoints)
    if not plan.config.transport.base_port and not isinstance(eps, str):  # free ports: any
        eps = re.sub(r":\d+", ":*", repr(eps))
    out["launcher"] = (eps, launcher.placement(), agent_command(plan, plan.entities[0], "EP", ["C"]))
    out["debug learn workers"] = learn_workers(plan.config)
    fm = fault_model(plan)
    a, b = plan.entities[0], plan.entities[1]
    for cls in LINK_CLASSES:
        for src, dst in ((a, b), ("coordinator", a)):
            lk = fm.link(src, dst, cls)
            series = [
                (d.dropped, d.delay_s, d.duplicate, d.duplicate_delay_s, d.corrupt)
                for d in (lk.send(i, i * plan.dt, 2000 + 3000 * (i % 7)) for i in range(260))
            ]
            noise = fm.position_noise(src, dst, cls, 3, (2, 1, 2))
            out[f"faults {cls} {src}->{dst}"] = (series, None if noise is None else noise.tolist())
    return out


def _federation_facts(spec, fault_model) -> list:
    """What the coordinator's federation server makes of four rounds of fixed updates (every
    member based on no global, so the staleness grows), through the run's fault model."""
    import numpy as np
    from fedmarl.coordinator.federation import FederationServer, RoundState

    from fedmarl import wire

    server = FederationServer.for_spec(spec, fault_model)
    rng = np.random.default_rng(0)
    out = []
    for g, members in sorted(spec.groups.items()):
        for rnd in range(1, 5):
            rs = RoundState(g, rnd)
            for m in members:
                rs.updates[m] = wire.LocalUpdate(
                    run="r",
                    sender=m,
                    group=g,
                    round=rnd,
                    tick=10 * rnd,
                    samples=20,
                    params={"actor.w": rng.normal(size=(3, 2)).astype(np.float32)},
                )
            c = server.close(rs, members)
            out.append((c.row, sorted(c.screened), {k: v.tobytes() for k, v in c.params.items()}, c.version, c.time_s))
    return out


def perturbed(key: str, t, monkeypatch, base_facts: dict) -> tuple[bool, str]:
    """Whether some perturbation of ``key`` (in some base of BASES) changes the facts, and what was tried."""
    tried = []
    for entry in BASES.get(key, [[]]):
        src, extra = entry if isinstance(entry, tuple) else (None, entry)
        sets = (BASE if src is None else BASE[:1]) + extra  # (a config of its own has its own learner keys)

        def load(items):
            return fconfig.loads_config(src, items) if src is not None else load_config(None, items)

        cfg0 = load(sets)
        value = _current(cfg0, key)
        for lit in candidates(key, t, value):
            for mode in ("run", "debug"):
                before = base_facts.get((src, tuple(sets), mode))
                if before is None:
                    before = base_facts[(src, tuple(sets), mode)] = facts(cfg0, mode, monkeypatch)
                try:
                    after = facts(load(sets + [f"{key}={lit}"]), mode, monkeypatch)
                except ConfigError as exc:
                    if key.rsplit(".", 1)[-1] in str(exc):
                        return True, f"refused: {exc}"  # refused, naming it: not ignored
                    raise
                if after != before:
                    return True, f"{key}={lit} ({mode}, base {extra})"
                tried.append(f"{key}={lit} ({mode}, base {extra or 'default'})")
    return False, "; ".join(tried)


def test_every_leaf_of_the_run_config_changes_what_the_runtime_builds(monkeypatch):
    base_facts: dict = {}
    walked, dead = [], []
    for key, t in leaves():
        if key in NOT_OURS:
            continue
        walked.append(key)
        changed, how = perturbed(key, t, monkeypatch, base_facts)
        if key in OUTPUT_ONLY:
            assert not changed, f"{key} is listed as output-only, but {how} changes what the runtime builds"
        elif not changed:
            dead.append(f"{key}: nothing changed for {how}")
    assert not dead, "keys that validate and then do nothing:\n  " + "\n  ".join(dead)
    # the walk saw them all: every table, every knob of every link class
    for must in (
        "run.log_every",
        "transport.listen",
        "transport.connect",
        "transport.base_port",
        "faults.sense.noise_std",
        "faults.team.corrupt_p",
        "faults.fed.preset",
        "fed.norm_action",
        "learner.shared",
        "learner.critic_input",
        "learner.decision_interval",
        "learner.gamma_per_second",
        "scenario.n_defenders",
        "faults.partitions",
    ):
        assert must in walked, must
    assert len(walked) > 90


def test_the_walk_catches_a_knob_that_is_read_by_nothing(monkeypatch):
    """The check can fail: a knob the runtime does not read where it is set (the staleness
    function's decay in sync rounds) changes nothing it builds."""
    one = facts(load_config(None, BASE), "run", monkeypatch)
    other = facts(load_config(None, [*BASE, "fed.staleness_decay=0.9"]), "run", monkeypatch)
    assert one == other


def test_retired_knobs_fail_naming_them():
    for key in ("faults.team.range_m=100", "learner.share_parameters=true"):
        with pytest.raises(ConfigError, match=key.split("=")[0].rsplit(".", 1)[-1]):
            plan_from_config(load_config(None, [key]), None, "run")


# ---------------------------------------------------------------------------- the effects, one by one


def test_log_every_spaces_the_plain_progress_lines(tmp_path):
    from fedmarl.coordinator.launcher import Launcher
    from fedmarl.coordinator.progress import Progress

    buf = io.StringIO()
    p = Progress(stream=buf, every_episodes=5)
    for n in range(1, 13):
        p({"episodes": n, "budget": 12, "success_rate": 0.0, "mean_return": 0.0, "rounds": 0, "wall_s": 1.0})
    lines = buf.getvalue().splitlines()
    assert [ln.split("]")[1].split(" episodes")[0].strip() for ln in lines] == ["5/12", "10/12"]
    p.close({"episodes": 12, "budget": 12, "success_rate": 0.0, "mean_return": 0.0, "rounds": 0, "wall_s": 1.0})
    assert len(buf.getvalue().splitlines()) == 3  # and the last word at the end
    plan = plan_from_config(load_config(None, ["run.log_every=7"]), None, "run")
    assert Launcher(plan).progress.every_episodes == 7  # (pytest's stderr is not a terminal)


def test_listen_and_connect_are_the_defaults_of_the_flags(monkeypatch):
    from fedmarl.coordinator import build

    seen = []
    monkeypatch.setattr(build, "ZenohBus", lambda **kw: seen.append(kw) or kw)
    cfg = load_config(None, ['transport.listen=["tcp/0.0.0.0:7447"]', 'transport.connect=["tcp/10.0.0.1:7447"]'])
    open_bus(cfg, [], [])
    open_bus(cfg, ["tcp/0.0.0.0:9000"], ["tcp/10.0.0.2:9000"])
    assert (seen[0]["listen"], seen[0]["connect"]) == (["tcp/0.0.0.0:7447"], ["tcp/10.0.0.1:7447"])
    assert (seen[1]["listen"], seen[1]["connect"]) == (["tcp/0.0.0.0:9000"], ["tcp/10.0.0.2:9000"])


def test_base_port_places_the_coordinator_and_the_uavs_on_consecutive_ports():
    from fedmarl.coordinator.launcher import Launcher

    plan = plan_from_config(load_config(None, ["transport.base_port=17400"]), None, "run")
    coord, uavs = Launcher(plan).endpoints()
    assert coord == "tcp/127.0.0.1:17400"
    assert uavs == {u: f"tcp/127.0.0.1:{17401 + k}" for k, u in enumerate(plan.entities)}
    plan = plan_from_config(load_config(None, ["transport.base_port=65534"]), None, "run")
    with pytest.raises(ConfigError, match="base_port"):
        Launcher(plan).endpoints()

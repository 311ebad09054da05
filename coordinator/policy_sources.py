"""Trained policies and where they come from: what `fedmarl eval` flies and `run.init_from` starts from.

A source (``resolve_source``) is a run directory, a directory of learner checkpoints (one per
UAV: ``checkpoints/agents``, a snapshot, ``checkpoints/best``), one learner checkpoint, or a
group's global model; a zoo name ``zoo:<row>/<seed>`` (``fedmarl.coordinator.zoo``) stands for
its entry's path. ``trained_policies`` loads the inference-only policies it holds per
trained UAV (``fedmarl.agents.policy``: no learner, critic, buffer or noise), and ``assign``
hands them to the UAVs of another plan: a UAV of the trained run flies its own, any other the
k-th mod n of its team's (zero-shot team sizes).

**Warm start** (``run.init_from``, ``initial_policies``): a new run's learners start their acting
networks from such a policy. A curriculum in one key: train encircle at 2v1, then start 3v1
from its actors (with ``scenario.obs_teammates`` pinned so both observe the same number of
teammates). Only the acting network (and its target copy) is taken: critics, optimizers and
replay start fresh, since the critics' inputs (the joint state and actions) change with the
team size.

Everything here takes plans (``fedmarl.coordinator.plan.Plan``) as arguments; planning a
source's own config is the planner's (``fedmarl.coordinator.plan.source_plan``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fedmarl.agents.checkpoint import read_meta
from fedmarl.coordinator import zoo

from fedmarl.config import ConfigError
from fedmarl.rundir import RunDir

KEY = "run.init_from"


@dataclass
class Source:
    """What ``fedmarl eval`` (or ``run.init_from``) was pointed at."""

    kind: str  # "run", "agents" (a dir of learner checkpoints), "learner" (one) or "global" (a global model)
    path: Path  # the argument, resolved
    run_dir: Path  # the directory holding config.toml
    files: dict[str, Path] = field(default_factory=dict)  # "global": group -> safetensors file


def _find_run_dir(p: Path) -> Path:
    for d in [p, *p.parents]:
        if (d / "config.toml").is_file():
            return d
    raise FileNotFoundError(
        f"{p}: no config.toml here or in a parent directory; give a run directory or a checkpoint inside one"
    )


def resolve_source(arg: str | Path) -> Source:
    """Classify RUN_DIR|CHECKPOINT (or a zoo name: its path); FileNotFoundError naming the path when it is neither."""
    if zoo.is_ref(arg):
        arg = zoo.lookup(arg).path
    p = Path(arg).resolve()
    if not p.exists():
        raise FileNotFoundError(f"{arg}: no such run directory or checkpoint")
    if p.is_dir() and (p / "config.toml").is_file():
        return Source("run", p, p)
    if p.is_dir() and (p / "meta.json").is_file():
        return Source("learner", p, _find_run_dir(p))
    if p.is_dir() and any((d / "meta.json").is_file() for d in p.iterdir() if d.is_dir()):
        return Source("agents", p, _find_run_dir(p))
    if p.is_file() and p.suffix == ".safetensors":
        return Source("global", p, _find_run_dir(p), {p.stem: p})
    if p.is_dir() and sorted(p.glob("*.safetensors")):
        return Source("global", p, _find_run_dir(p), {f.stem: f for f in sorted(p.glob("*.safetensors"))})
    raise FileNotFoundError(
        f"{arg}: not a run directory (config.toml), a learner checkpoint (meta.json), "
        "a directory of them or a global model (*.safetensors)"
    )


# --------------------------------------------------------------------------- policies


@dataclass
class Loaded:
    """One inference-only policy and where it came from."""

    policy: object  # agents.policy.Policy
    origin: str


def _learner_policy(directory: Path) -> Loaded:
    from fedmarl.agents.policy import Policy  # lazy: torch, for the processes that fly a trained policy

    return Loaded(Policy.load(directory), str(directory))


def _global_policy(file: Path, spec_dir: Path) -> Loaded:
    """A group's global model: the actor spec of a member's checkpoint, the averaged tensors."""
    import torch  # lazy: torch, for the processes that fly a trained policy
    from fedmarl.agents.policy import Policy, build_actor  # lazy: torch (as above)

    spec = read_meta(spec_dir).get("policy")
    if not isinstance(spec, dict):
        raise FileNotFoundError(f"{spec_dir}: checkpoint has no policy spec")
    prefix = spec["prefix"]
    params = RunDir(file.parent).load_tensors(file.name)
    state = {k[len(prefix) :]: torch.from_numpy(np.array(v)) for k, v in params.items() if k.startswith(prefix)}
    if not state:
        raise ConfigError(
            "fed.params",
            f"{file} holds no {prefix}* tensors (the run did not federate the actor), "
            "so it cannot act; evaluate the run's learner checkpoints instead",
        )
    net = build_actor(spec, torch.Generator().manual_seed(0))
    net.load_state_dict(state, strict=True)
    net.eval()
    return Loaded(Policy(spec, net), str(file))


def trained_policies(src: Source, trained, policy: str = "uav") -> dict[str, Loaded]:
    """``{trained UAV: policy}`` for the learning UAVs of the trained run (``trained``: its Plan)."""
    agents_dir = src.path if src.kind == "agents" else src.run_dir / "checkpoints" / "agents"
    if src.kind == "learner":
        one = _learner_policy(src.path)
        return {u: one for u in trained.learning}
    if src.kind == "global" or policy == "global":
        files = src.files
        if src.kind in ("run", "agents"):
            latest = src.run_dir / "checkpoints" / "latest.json"
            if not latest.is_file():
                raise FileNotFoundError(
                    f"{src.run_dir}: no global model (checkpoints/latest.json); the run kept none — use --policy uav"
                )
            files = {g: src.run_dir / v["file"] for g, v in json.loads(latest.read_text()).items()}
        out = {}
        for g, f in files.items():
            members = trained.groups.get(g)
            if not members:
                raise ConfigError("fed.groups", f"{f}: the trained run has no federation group {g!r}")
            spec_dir = next((agents_dir / m for m in members if (agents_dir / m / "meta.json").is_file()), None)
            if spec_dir is None:
                raise FileNotFoundError(
                    f"{agents_dir}: no learner checkpoint of group {g!r} to read the actor's shape from"
                )
            one = _global_policy(f, spec_dir)
            out.update({m: one for m in members})
        return out
    out = {}
    own = [u for u in trained.learning if u not in trained.opponents]  # (a self-play copy kept nothing)
    if getattr(trained, "shared", False):  # one learner per team, kept by its first member
        for u in own:
            team = trained.scenario.teams[trained.scenario.entity_index(u)]
            first = next(
                v for v in trained.learning if trained.scenario.teams[trained.scenario.entity_index(v)] == team
            )
            # A config with learner.shared flown by `fedmarl run` federated instead: each
            # member kept its own learner, and flies it.
            if first != u and not (agents_dir / u / "meta.json").is_file():
                out[u] = out[first]
                continue
            out[u] = _learner_policy(agents_dir / u)
        return out
    for u in own:
        d = agents_dir / u
        if not (d / "meta.json").is_file():
            alt = d.with_name(f".{u}.old")  # a crash between the saver's two renames
            if not (alt / "meta.json").is_file():
                raise FileNotFoundError(f"{d}: no learner checkpoint of {u}")
            d = alt
        out[u] = _learner_policy(d)
    return out


def assign(eval_plan, trained, have: dict[str, Loaded]) -> dict[str, Loaded]:
    """``{eval UAV: policy}``: the same UAV if trained, else the trained teammate ``k mod n``."""
    sc_e, sc_t = eval_plan.scenario, trained.scenario
    out = {}
    for u in eval_plan.learning:
        if u in have:
            out[u] = have[u]
            continue
        team = sc_e.teams[eval_plan.scenario.entity_index(u)]
        mates = [v for v in trained.learning if sc_t.teams[trained.scenario.entity_index(v)] == team and v in have]
        if not mates and eval_plan.config.run.self_play_every and have:
            # Self-play ("MADRL vs MADRL"): a team with no policy of its own flies the first team's.
            first = sc_t.teams[trained.scenario.entity_index(next(iter(have)))]
            mates = [v for v in have if sc_t.teams[trained.scenario.entity_index(v)] == first]
        if not mates:
            raise ConfigError(
                "scenario",
                f"{u} (team {team!r}) has no trained policy: the trained run's learning UAVs were {trained.learning}",
            )
        k = [v for v in eval_plan.learning if sc_e.teams[eval_plan.scenario.entity_index(v)] == team].index(u)
        out[u] = have[mates[k % len(mates)]]
    return out


# --------------------------------------------------------------------------- warm start


def initial_policies(plan, src: Source, trained) -> dict:
    """``{learning UAV: agents.policy.Policy}`` of ``plan.config.run.init_from`` (``src``, planned
    as ``trained``); ConfigError naming the key when one of them does not fit this run."""
    path = plan.config.run.init_from
    try:
        have = trained_policies(src, trained, "uav")
    except FileNotFoundError as exc:
        raise ConfigError(KEY, str(exc)) from exc
    if trained.config.learner.algo != plan.config.learner.algo:
        raise ConfigError(
            KEY,
            f"{path} was trained with learner.algo {trained.config.learner.algo!r}, this run is {plan.config.learner.algo!r}",
        )
    try:
        given = assign(plan, trained, have)
    except ConfigError as exc:
        raise ConfigError(KEY, f"{path}: {exc}") from exc
    out = {}
    for uav, loaded in given.items():
        want = int(plan.scenario.observation_space(plan.scenario.entity_index(uav)).shape[0])
        if loaded.policy.obs_dim != want:
            raise ConfigError(
                KEY,
                f"{uav} observes {want} values here but {loaded.origin} was trained on {loaded.policy.obs_dim}; "
                "pin scenario.obs_teammates / scenario.obs_intruders to the same counts in both runs",
            )
        out[uav] = loaded.policy
    return out

"""One interface for every learner, their configs, and the factory.

A ``Learner`` is the learner of ONE agent process of the distributed runtime (each UAV
process owns one). A parameter-shared learner in one process (MAD3QN's shared network, IPPO's
team sharing) is simply one instance fed the stacked batch of all its agents.

    learner = make_learner("matd3", obs_dim=16, action_space=box, state_dim=20, n_agents=3, seed=1)
    a = learner.act(obs, explore=True)            # [B, obs_dim] -> [B, act_dim] float32
    learner.observe(Transition(...))              # B transitions
    stats = learner.update()                      # {} until warm-up is over
    p = learner.get_params(("actor",)); learner.set_params(p)
    learner.save(d); again = load_learner(d); Policy.load(d).act(obs)

Actions: continuous spaces (Box, bounds exactly [-1, 1]; the scenario maps them to physical
ranges) give ``[B, act_dim]`` float32 in [-1, 1]; ``Discrete`` gives one column holding the
index as float32; ``MultiDiscrete`` (PPO) one column per branch.

Parameter names are ``<network>.<torch name>``: ``actor.0.weight``, ``critic1.2.bias``,
``target_actor.4.weight``, ``q.trunk.0.weight``, ``target_q.advantage.bias`` ... Groups say
a network's role, and every learner accepts all three (a group it lacks is empty, so one
federation setting fits every algorithm): ``actor`` (what acts: MATD3/PPO actor, the DQN
online Q-network), ``critic`` (training-only value estimators: MATD3 ``critic1/2``, PPO
``critic``; none for DQN), ``target`` (target copies; none for PPO).

Randomness: every learner owns a ``numpy.random.Generator`` (sampling, exploration) and a
``torch.Generator`` (initialisation, in-graph noise), both derived from its seed; it never
draws from numpy's or torch's global RNG. With ``torch.set_num_threads(1)`` on CPU, the same
seed and the same observe/update calls give bit-identical parameters, whether the learner
has a process to itself or shares one with other learners.
"""

from __future__ import annotations

import abc
import importlib
import os
from collections.abc import Iterable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from fedmarl.agents.checkpoint import (
    CheckpointError,
    read_arrays,
    read_meta,
    space_from_json,
    space_to_json,
    write_checkpoint,
)
from fedmarl.agents.learners.configs import (  # noqa: F401  (re-exported: the learners' configs live there, torch-free)
    ALGOS,
    D3QNConfig,
    DQNConfig,
    IDQNConfig,
    IPPOConfig,
    LearnerConfig,
    LearnerConfigError,
    MAD3QNConfig,
    MADDPGConfig,
    MADQNConfig,
    MAPPOConfig,
    MATD3Config,
    PPOConfig,
    Transition,
    build_config,
    learner_config_cls,
)
from fedmarl.agents.policy import Policy
from torch import nn

__all__ = [
    "ALGOS",
    "D3QNConfig",
    "DQNConfig",
    "IDQNConfig",
    "IPPOConfig",
    "Learner",
    "LearnerConfig",
    "LearnerConfigError",
    "MADDPGConfig",
    "MADQNConfig",
    "MAD3QNConfig",
    "MAPPOConfig",
    "MATD3Config",
    "PPOConfig",
    "Transition",
    "learner_config_cls",
    "load_learner",
    "make_learner",
]


def make_learner(
    algo: str,
    *,
    obs_dim: int,
    action_space: gym.Space,
    state_dim: int = 0,
    n_agents: int = 1,
    seed: int,
    **params: Any,
) -> Learner:
    """Build the learner ``algo`` for one agent.

    Args:
        algo: one of ``ALGOS`` ("matd3", "maddpg", "mad3qn", "d3qn", "madqn", "idqn", "ppo", "ippo", "mappo").
        obs_dim: width of this agent's observation.
        action_space: this agent's action space (Box in [-1, 1], Discrete, or MultiDiscrete for PPO).
        state_dim: width of the ego-first global state (centralized critics / MAPPO value).
        n_agents: agents in the joint action (the critic's input), this one included.
        seed: the learner's seed; all its randomness derives from it.
        **params: ``[learner]`` keys, validated against ``learner_config_cls(algo)``.
    """
    config = build_config(algo, params)
    module, cls_name = ALGOS[algo][1].split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    return cls(
        config, algo=algo, obs_dim=obs_dim, action_space=action_space, state_dim=state_dim, n_agents=n_agents, seed=seed
    )


RETIRED_KEYS = frozenset({"share_parameters"})
"""Config keys of earlier checkpoints that no learner reads any more; ignored when loading.
(``share_parameters`` was a cue nothing read: sharing is the runtime's ``learner.shared``.)"""


def load_learner(directory: str | os.PathLike) -> Learner:
    """Rebuild a learner from ``Learner.save(directory)``, in exactly the saved state."""
    meta = read_meta(directory)
    if meta.get("policy_only"):
        raise CheckpointError(
            f"{directory}: holds a policy alone (agents.policy.export_policy), which fedmarl eval flies; "
            "no learner can resume from it"
        )
    try:
        learner = make_learner(
            meta["algo"],
            obs_dim=int(meta["obs_dim"]),
            action_space=space_from_json(meta["action_space"]),
            state_dim=int(meta["state_dim"]),
            n_agents=int(meta["n_agents"]),
            seed=int(meta["seed"]),
            **{k: v for k, v in meta["config"].items() if k not in RETIRED_KEYS},
        )
    except KeyError as e:
        raise CheckpointError(f"{directory}: checkpoint meta lacks {e}") from e
    except (ValueError, TypeError) as e:  # a config or a space this code cannot build
        raise CheckpointError(f"{directory}: cannot rebuild its learner: {e}") from e
    learner._restore(meta, read_arrays(directory))
    return learner


# --------------------------------------------------------------------------- learner


def _seeds(seed: int) -> tuple[np.random.Generator, torch.Generator]:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    np_ss, torch_ss = np.random.SeedSequence(int(seed)).spawn(2)
    gen = torch.Generator().manual_seed(int(torch_ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))
    return np.random.Generator(np.random.PCG64(np_ss)), gen


def adam(params: Iterable[torch.Tensor], lr: float, impl: str) -> torch.optim.Adam:
    """Adam with the configured implementation (see ``LearnerConfig.adam_impl``)."""
    kw = {"foreach": dict(foreach=True), "fused": dict(fused=True), "single": dict(foreach=False)}[impl]
    try:
        return torch.optim.Adam(list(params), lr=lr, **kw)
    except RuntimeError as e:  # torch < 2.4 has no fused Adam on CPU
        raise LearnerConfigError(
            "learner.adam_impl", f"{impl!r} is not available in torch {torch.__version__} ({e})"
        ) from e


class Learner(abc.ABC):
    """The learner of one agent. Subclasses fill ``nets``, ``groups``, ``optimizers`` and the four hooks."""

    # Whether ``observe`` counts episode ends (``_count_episode_ends``) for schedules in episodes
    # (the off-policy learners' ε, lr and σ); the count is then checkpointed with the counters.
    counts_episodes = False

    def __init__(
        self,
        config: LearnerConfig,
        *,
        algo: str,
        obs_dim: int,
        action_space: gym.Space,
        state_dim: int,
        n_agents: int,
        seed: int,
    ) -> None:
        for name, v, lo in (("obs_dim", obs_dim, 1), ("state_dim", state_dim, 0), ("n_agents", n_agents, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        self.algo, self.config = algo, config
        self.obs_dim, self.state_dim, self.n_agents, self.seed = int(obs_dim), int(state_dim), int(n_agents), int(seed)
        self.action_space = action_space
        self.np_rng, self.torch_gen = _seeds(seed)
        self.nets: dict[str, nn.Module] = {}
        self.groups: dict[str, tuple[str, ...]] = {}
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self.policy: Policy  # set by subclasses: the greedy policy around the live actor
        self.episode_ends = 0  # rows that ended an agent's episode, over every stream
        self.streams: set[int] = set()  # the agents (Transition.stream) that fed this learner

    # -- the interface -------------------------------------------------------------

    @abc.abstractmethod
    def act(self, obs: np.ndarray, explore: bool, stream: int = 0, decide: np.ndarray | None = None) -> np.ndarray:
        """Actions ``[B, act_dim]`` float32 for observations ``[B, obs_dim]``; ``explore`` adds exploration.

        ``stream`` says whose actions these are, as ``Transition.stream`` does for what is
        stored: a learner fed by several agents (``learner.shared``) keeps a stateful
        exploration process (OU noise) per stream, so each agent explores as it would alone.
        ``decide`` (``[B]`` bool, None = all): the rows whose action will be used, the others
        being held from an earlier decision (``learner.decision_interval``, ``fedmarl.agents.decisions``);
        a stateful exploration process advances those rows only.
        """

    @abc.abstractmethod
    def observe(self, batch: Transition) -> None:
        """Store B transitions (see ``Transition``)."""

    @abc.abstractmethod
    def update(self) -> dict[str, float]:
        """Train per the learner's own schedule; scalar stats, or ``{}`` when nothing was due."""

    def _replay_schedule(self) -> dict[str, float]:
        """The off-policy learners' schedule: after ``learning_starts`` transitions, once every
        ``train_every`` ticks, ``gradient_steps`` calls of ``self._step()``; ``{}`` when not due."""
        c = self.config
        if len(self.buffer) < max(c.learning_starts, 1) or self.ticks - self.last_train_tick < c.train_every:
            return {}
        self.last_train_tick = self.ticks
        stats: dict[str, float] = {}
        for _ in range(c.gradient_steps):
            stats = self._step()
        return stats

    # -- episodes, the unit of the episode schedules -----------------------------------

    def _count_episode_ends(self, stream: int, ends: int) -> None:
        """``ends`` rows of agent ``stream`` ended an episode this tick (0 counts the stream)."""
        self.episode_ends += int(ends)
        self.streams.add(int(stream))

    @property
    def episodes(self) -> float:
        """Episodes finished per agent feeding this learner: a shared learner fed by n agents
        has seen n times the episode ends of one, and its schedule must move as one agent's."""
        return self.episode_ends / max(1, len(self.streams))

    # -- a start from a trained policy -------------------------------------------------

    def start_from(self, policy: Policy) -> None:
        """Take a trained policy's acting network (``run.init_from``), into the live network and
        its target copy; the rest (critics, optimizers, replay, counters) stays as built.
        ValueError naming what differs when the policy is not shaped as this learner's."""
        mine, theirs = self.policy.spec, policy.spec
        if mine != theirs:
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise ValueError(
                "the trained policy is not this learner's shape: "
                + ", ".join(f"{k} {theirs.get(k)!r} there, {mine.get(k)!r} here" for k in diff)
            )
        state = policy.net.state_dict()
        with torch.no_grad():
            self.policy.net.load_state_dict(state, strict=True)
            target = self._acting_target()
            if target is not None:
                target.load_state_dict(state, strict=True)

    def _acting_target(self) -> nn.Module | None:
        """The target copy of the acting network, if the algorithm keeps one."""
        return None

    # -- parameters ------------------------------------------------------------------

    def _named_params(self) -> dict[str, torch.Tensor]:
        if not hasattr(self, "_params_cache"):
            self._params_cache = {
                f"{net}.{p}": t for net, module in self.nets.items() for p, t in module.named_parameters()
            }
        return self._params_cache

    def param_names(self, groups: Iterable[str] | None = None) -> list[str]:
        """Parameter names in ``groups`` (all when None), in a stable order."""
        if groups is None:
            nets = list(self.nets)
        else:
            if isinstance(groups, str):
                groups = (groups,)
            nets = []
            for g in groups:
                if g not in self.groups:
                    raise ValueError(
                        f"unknown parameter group {g!r} for {self.algo}; expected some of {sorted(self.groups)}"
                    )
                nets += [n for n in self.groups[g] if n not in nets]
        return [k for k in self._named_params() if k.split(".", 1)[0] in nets]

    def get_params(self, groups: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Copies of the parameters in ``groups`` (``actor``, ``critic``, ``target``; all if None)."""
        named = self._named_params()
        return {k: named[k].detach().numpy().copy() for k in self.param_names(groups)}

    def set_params(self, params: Mapping[str, np.ndarray]) -> None:
        """Overwrite the named parameters (a partial dict is fine); names and shapes must match."""
        named = self._named_params()
        for k, v in params.items():
            if k not in named:
                raise KeyError(f"unknown parameter {k!r} for {self.algo}; known: {sorted(named)}")
            arr = np.asarray(v)
            if arr.shape != tuple(named[k].shape):
                raise ValueError(f"parameter {k!r}: expected shape {tuple(named[k].shape)}, got {arr.shape}")
            if not np.issubdtype(arr.dtype, np.floating):
                raise ValueError(f"parameter {k!r}: expected a float array, got dtype {arr.dtype}")
        with torch.no_grad():
            for k, v in params.items():
                arr = np.asarray(v, dtype=np.float32)
                if not arr.flags.writeable:  # e.g. decoded from the wire; torch wants writable memory
                    arr = arr.copy()
                named[k].copy_(torch.from_numpy(arr))

    # -- checkpoints -------------------------------------------------------------------

    def save(self, directory: str | os.PathLike, *, include_buffer: bool = False) -> None:
        """Write the full state (see ``fedmarl.agents.checkpoint``); ``include_buffer`` adds the experience buffer."""
        arrays: dict[str, np.ndarray] = {k: v.detach().numpy() for k, v in self._named_params().items()}
        optim_meta: dict[str, Any] = {}
        for name, opt in self.optimizers.items():
            sd = opt.state_dict()
            for idx, st in sd["state"].items():
                for key, val in st.items():
                    arrays[f"optim.{name}.{idx}.{key}"] = torch.as_tensor(val).detach().numpy()
            optim_meta[name] = sd["param_groups"]
        arrays["rng.torch"] = self.torch_gen.get_state().numpy()
        for k, v in self._extra_arrays(include_buffer).items():
            arrays[f"extra.{k}"] = v
        meta = {
            "algo": self.algo,
            "config": self.config.to_dict(),
            "obs_dim": self.obs_dim,
            "state_dim": self.state_dim,
            "n_agents": self.n_agents,
            "seed": self.seed,
            "action_space": space_to_json(self.action_space),
            "policy": self.policy.spec,
            "optimizers": optim_meta,
            "rng_numpy": self.np_rng.bit_generator.state,
            "counters": self._counters() | self._episode_counters(),
            "has_buffer": bool(include_buffer),
        }
        write_checkpoint(directory, arrays, meta)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Learner:
        """Same as ``load_learner``."""
        return load_learner(directory)

    def _restore(self, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        self.set_params({k: arrays[k] for k in self._named_params() if k in arrays})
        missing = [k for k in self._named_params() if k not in arrays]
        if missing:
            raise CheckpointError(f"checkpoint lacks parameters {missing[:5]}")
        for name, opt in self.optimizers.items():
            prefix = f"optim.{name}."
            state: dict[int, dict[str, torch.Tensor]] = {}
            for k, v in arrays.items():
                if k.startswith(prefix):
                    idx, key = k[len(prefix) :].split(".", 1)
                    state.setdefault(int(idx), {})[key] = torch.from_numpy(np.array(v))
            opt.load_state_dict({"state": state, "param_groups": meta["optimizers"][name]})
        self.torch_gen.set_state(torch.from_numpy(np.array(arrays["rng.torch"])))
        self.np_rng.bit_generator.state = meta["rng_numpy"]
        self._load_counters(meta["counters"])
        if self.counts_episodes:
            # Checkpoints from before the episode schedules have neither (their schedules counted ticks).
            self.episode_ends = int(meta["counters"].get("episode_ends", 0))
            self.streams = {int(s) for s in meta["counters"].get("streams", [])}
        self._load_extra_arrays(
            {k[6:]: v for k, v in arrays.items() if k.startswith("extra.")}, bool(meta["has_buffer"])
        )

    def _episode_counters(self) -> dict[str, Any]:
        return {"episode_ends": self.episode_ends, "streams": sorted(self.streams)} if self.counts_episodes else {}

    @abc.abstractmethod
    def _counters(self) -> dict[str, Any]:
        """JSON-able step counters and schedules."""

    @abc.abstractmethod
    def _load_counters(self, counters: Mapping[str, Any]) -> None: ...

    @abc.abstractmethod
    def _extra_arrays(self, include_buffer: bool) -> dict[str, np.ndarray]:
        """Noise states, and the experience buffer when asked."""

    @abc.abstractmethod
    def _load_extra_arrays(self, arrays: Mapping[str, np.ndarray], has_buffer: bool) -> None: ...

    # -- input checks shared by the learners ------------------------------------------

    def _obs(self, obs: np.ndarray, name: str = "obs") -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"{name}: expected shape [B, {self.obs_dim}], got {np.shape(obs)}")
        return x


def check_transition(
    batch: Transition, *, obs_dim: int, act_dim: int, state_dim: int, n_agents: int, need: Iterable[str]
) -> int:
    """Validate the fields a learner uses; returns B. Errors name the field and the expected shape."""
    if not isinstance(batch, Transition):
        raise TypeError(f"observe expects a Transition, got {type(batch).__name__}")
    n = np.shape(batch.obs)[0] if np.ndim(batch.obs) >= 1 else -1
    shapes = {
        "obs": (n, obs_dim),
        "action": (n, act_dim),
        "reward": (n,),
        "next_obs": (n, obs_dim),
        "terminated": (n,),
        "truncated": (n,),
        "state": (n, state_dim),
        "joint_action": (n, n_agents, act_dim),
        "next_state": (n, state_dim),
        "next_joint_obs": (n, n_agents, obs_dim),
    }
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated", *need):
        v = getattr(batch, name)
        if v is None:
            raise ValueError(f"Transition.{name} is required by this learner")
        if np.shape(v) != shapes[name]:
            raise ValueError(f"Transition.{name}: expected shape {list(shapes[name])}, got {list(np.shape(v))}")
    return n

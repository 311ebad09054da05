"""The learners' configs, their registry and the transition type: everything about a learner
that the runtime needs before (or without) torch.

``ALGOS`` maps each ``learner.algo`` to its config class and the ``module:Class`` that
implements it (imported only by ``fedmarl.agents.learners.base.make_learner``); a config class carries
the traits the runtime asks of an algorithm (``ON_POLICY``). Values are checked by the one
coercion of every config, ``fedmarl.schema.coerce``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from fedmarl.schema import ConfigError, coerce


class LearnerConfigError(ConfigError):
    """A ``[learner]`` key or value is invalid. ``path`` is ``learner.<key>`` when raised by
    ``make_learner``, the bare field name when raised by a config class (the run-config builder
    ``fedmarl.config.build_dataclass`` prefixes ``learner.``)."""


# --------------------------------------------------------------------------- transitions


@dataclass(frozen=True, kw_only=True)
class Transition:
    """B transitions of one learner, as numpy arrays (row b of every field is one transition).

    ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated`` and ``truncated`` are always
    required; the centralized fields are needed by the learners that use them (MATD3 / MADDPG:
    ``state``, ``joint_action``, ``next_state``, ``next_joint_obs``; MAPPO: ``state``,
    ``next_state``). Multi-agent fields put this agent first (ego-first), then the others in
    entity order.

    Bootstrapping: ``terminated`` cuts the bootstrap (the value after it is 0); ``truncated``
    does not (the learner bootstraps from ``next_obs`` / ``next_state``), so ``next_*`` must
    be the observation at the end of the episode, not the one after the reset.
    """

    obs: np.ndarray
    """``[B, obs_dim]`` this agent's observation."""
    action: np.ndarray
    """``[B, act_dim]`` this agent's action, as returned by ``act``."""
    reward: np.ndarray
    """``[B]`` this agent's reward."""
    next_obs: np.ndarray
    """``[B, obs_dim]`` this agent's next observation."""
    terminated: np.ndarray
    """``[B]`` bool: the episode ended in a terminal state (no bootstrap)."""
    truncated: np.ndarray
    """``[B]`` bool: the episode was cut by a time limit (bootstrap)."""
    state: np.ndarray | None = None
    """``[B, state_dim]`` global state, ego-first."""
    joint_action: np.ndarray | None = None
    """``[B, n_agents, act_dim]`` every agent's action, ego first (row 0 equals ``action``)."""
    next_state: np.ndarray | None = None
    """``[B, state_dim]`` next global state, ego-first."""
    next_joint_obs: np.ndarray | None = None
    """``[B, n_agents, obs_dim]`` every agent's next observation, ego first."""
    valid: np.ndarray | None = None
    """``[B]`` bool, or None for all: the row is a decision of this agent. An agent that has
    left its episode (an arrived UAV, a downed fighter) still gets rows while the others fly
    on, and with a decision interval (``learner.decision_interval``) a world's row between two
    of its decisions is a place-holder; they carry no decision of its own, so replay learners
    do not store them."""
    stream: int = 0
    """Which sequence of ticks this batch continues. A learner fed by several agents
    (``learner.shared``) gets one batch per agent per tick; n-step returns follow each stream."""


# --------------------------------------------------------------------------- configs


@dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """Base of the learner configs: validates types (and ranges, in subclasses) at construction."""

    ON_POLICY: ClassVar[bool] = False
    """Learns from a rollout of its current policy, one batch per tick (PPO): it cannot be one
    learner fed by several agents in turn (``learner.shared``), nor keep a replay buffer."""

    adam_impl: Literal["fused", "foreach", "single"] = "fused"
    """torch Adam implementation: ``fused`` (one kernel; fastest here, see
    benchmarks/bench_learners.py), ``foreach`` (multi-tensor) or ``single`` (per-tensor loop).
    The same math; results differ only in float rounding, so keep one choice per experiment."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, _coerce(f.name, value, hints[f.name]))
        self._check_ranges()

    def _check_ranges(self) -> None:
        """Subclasses raise ``LearnerConfigError`` for out-of-range values."""

    def _need(self, name: str, ok: bool, expected: str) -> None:
        if not ok:
            raise LearnerConfigError(name, f"expected {expected}, got {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self)
        }


def _coerce(name: str, value: Any, hint: Any) -> Any:
    """``fedmarl.schema.coerce`` (the one type check of every config), numpy scalars read as
    Python ones, its error raised as this field's."""
    if isinstance(value, np.generic):
        value = value.item()
    elif isinstance(value, (list, tuple)):
        value = [v.item() if isinstance(v, np.generic) else v for v in value]
    try:
        return coerce(hint, value, name)
    except ConfigError as e:
        raise LearnerConfigError(e.path, e.message) from None


@dataclass(frozen=True, kw_only=True)
class MATD3Config(LearnerConfig):
    """MATD3 (000 §2.2, Table 4). Defaults are the paper's; "choose" marks values it omits."""

    actor_hidden: tuple[int, ...] = (64, 64)
    """Actor hidden widths: FC64-ReLU-FC64-ReLU-FC(act)-tanh (Table 4)."""
    critic_hidden: tuple[int, ...] = (128, 128)
    """Critic hidden widths: FC128-ReLU-FC128-ReLU-FC1 (Table 4)."""
    actor_lr: float = 1e-4
    """Actor Adam learning rate (Table 4)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate (Table 4)."""
    gamma: float = 0.95
    """Discount factor (Table 4), per decision: per tick at ``learner.decision_interval`` 1,
    else γ_tick^k (``learner.gamma_per_second`` sets it from seconds)."""
    tau: float = 0.01
    """Soft target update rate τ (Table 4)."""
    batch_size: int = 512
    """Minibatch size in transitions (Table 4)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (Table 4); ~448 MB for the encircle agent (see ReplayBuffer)."""
    learning_starts: int = 10_000
    """Transitions in the buffer before the first update (choose: 20 batches of warm-up)."""
    train_every: int = 1
    """Train once every this many ``observe`` calls (ticks)."""
    gradient_steps: int = 1
    """Gradient steps per training call."""
    twin_critics: bool = True
    """Two critics and the clipped double-Q target ``min(Q1', Q2')``; False = one critic."""
    twin_min_weight: float = 1.0
    """β of the weighted clipped double-Q target ``β·min(Q1', Q2') + (1 − β)·max(Q1', Q2')``
    (WD3, He & Hou 2020): 1 is TD3's min (the paper's MATD3), lower trades its pessimism back
    toward a single critic's optimism. Needs ``twin_critics``."""
    policy_delay: int = 2
    """Actor and target updates every this many critic updates (d, Table 4)."""
    target_noise: float = 0.2
    """Std of the Gaussian target-policy smoothing noise (choose: TD3's 0.2); 0 = off."""
    target_noise_clip: float = 0.5
    """The smoothing noise is clipped to ±this (choose: TD3's 0.5)."""
    exploration: Literal["ou", "gaussian"] = "ou"
    """Exploration noise added to the actor's action when ``explore=True`` (Table 4: OU)."""
    noise_sigma: float = 0.2
    """σ of the exploration noise (Table 4); the start of the schedule when ``noise_decay_episodes`` > 0."""
    noise_sigma_end: float = 0.1
    """σ at the end of the schedule (choose; used only when ``noise_decay_episodes`` > 0)."""
    noise_decay_episodes: int = 0
    """When > 0, σ falls linearly from ``noise_sigma`` to ``noise_sigma_end`` over this many
    episodes, counted as ``eps_decay_episodes`` counts them (per agent feeding the learner, so a
    shared learner and a federated member decay alike); 0 = σ constant (Table 4)."""
    noise_theta: float = 0.15
    """θ of the OU process (Table 4); unused for Gaussian."""
    max_grad_norm: float = 0.0
    """Clip each network's gradient norm to this; 0 = no clipping (the paper states none)."""
    n_step: int = 1
    """TD target over this many ticks: ``Σ_{k<n} γ^k r_k + γ^n Q'`` (never across an episode's
    end). 1 is the paper's one-step target; more carries delayed outcomes back faster when one
    tick changes little (encircle's Δt = 0.05 s). Not with ``learner.decision_interval`` > 1."""

    def _check_ranges(self) -> None:
        for k in ("actor_hidden", "critic_hidden"):
            self._need(k, len(getattr(self, k)) > 0 and min(getattr(self, k)) > 0, "non-empty positive widths")
        for k in ("actor_lr", "critic_lr"):
            self._need(k, getattr(self, k) > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("tau", 0.0 < self.tau <= 1.0, "0 < tau <= 1")
        for k in ("batch_size", "buffer_size", "train_every", "gradient_steps", "policy_delay", "n_step"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        self._need("learning_starts", self.learning_starts >= 0, ">= 0")
        self._need("noise_decay_episodes", self.noise_decay_episodes >= 0, ">= 0")
        self._need("twin_min_weight", 0.0 <= self.twin_min_weight <= 1.0, "0 <= twin_min_weight <= 1")
        self._need(
            "twin_min_weight",
            self.twin_critics or self.twin_min_weight == 1.0,
            "1.0 with one critic (twin_critics = false, as MADDPG: no twins to weigh; drop the key or set 1)",
        )
        for k in (
            "target_noise",
            "target_noise_clip",
            "noise_sigma",
            "noise_sigma_end",
            "noise_theta",
            "max_grad_norm",
        ):
            self._need(k, getattr(self, k) >= 0, ">= 0")


@dataclass(frozen=True, kw_only=True)
class MADDPGConfig(MATD3Config):
    """MADDPG, the paper's baseline: MATD3 with its three additions switched off."""

    twin_critics: bool = False
    """One critic, target ``Q1'(s', a')``."""
    policy_delay: int = 1
    """Actor and targets updated at every critic update."""
    target_noise: float = 0.0
    """No target-policy smoothing."""


@dataclass(frozen=True, kw_only=True)
class DQNConfig(LearnerConfig):
    """The DQN family of 001 (Table 1). This class is MAD3QN's; the others change 2–3 switches."""

    hidden: tuple[int, ...] = (128, 64)
    """Trunk widths FC128-ReLU-FC64-ReLU, then the value/advantage streams (001 §network)."""
    dueling: bool = True
    """Dueling head ``Q = V + A − mean(A)``; False = one linear Q head."""
    double: bool = True
    """Double-DQN target (argmax from the online net, value from the target net); False = max of the target net."""
    lr: float = 1e-3
    """Adam learning rate (Table 1); the start of the decay when ``lr_decay_episodes`` > 0."""
    lr_end: float = 1e-4
    """Learning rate at the end of the decay."""
    lr_decay_episodes: int = 0
    """When > 0, the learning rate falls linearly from ``lr`` to ``lr_end`` over this many
    episodes (counted as ``eps_decay_episodes`` counts them); 0 = constant ``lr``."""
    gamma: float = 0.995
    """Discount factor (Table 1), per decision (``learner.decision_interval``; per tick at 1)."""
    batch_size: int = 256
    """Minibatch size (Table 1)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (Table 1)."""
    learning_starts: int = 1_000
    """Transitions in the buffer before the first update (choose)."""
    train_every: int = 1
    """Train once every this many ``observe`` calls (ticks)."""
    gradient_steps: int = 1
    """Gradient steps per training call."""
    target_update_every: int = 50
    """Copy (or Polyak-average, see tau) the online net into the target every this many gradient steps (Table 1: 50)."""
    tau: float = 1.0
    """1 = hard copy at each target update; < 1 = Polyak rate."""
    eps_start: float = 1.0
    """ε of ε-greedy at the start (Table 1: 1)."""
    eps_end: float = 0.05
    """ε after the decay (Table 1: 0.05)."""
    eps_decay_steps: int = 100_000
    """``observe`` calls (ticks) over which ε decays linearly (choose: the paper says "over time");
    must be 0 when ``eps_decay_episodes`` is set."""
    eps_decay_episodes: int = 0
    """When > 0, ε decays linearly over this many episodes instead: episodes this learner's
    agents have finished (an agent's episode ends when it terminates or the world ends), per
    agent feeding it, so a shared learner and a federated member count alike."""
    loss: Literal["huber", "mse"] = "huber"
    """TD loss: Huber (smooth L1, δ = 1) or mean squared error."""
    max_grad_norm: float = 10.0
    """Clip the gradient norm to this; 0 = off (choose)."""

    def _check_ranges(self) -> None:
        self._need("hidden", len(self.hidden) > 0 and min(self.hidden) > 0, "non-empty positive widths")
        self._need("lr", self.lr > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("tau", 0.0 < self.tau <= 1.0, "0 < tau <= 1")
        for k in ("batch_size", "buffer_size", "train_every", "gradient_steps", "target_update_every"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        for k in ("learning_starts", "eps_decay_steps", "eps_decay_episodes", "lr_decay_episodes"):
            self._need(k, getattr(self, k) >= 0, ">= 0")
        self._need("lr_end", self.lr_end > 0, "> 0")
        if self.eps_decay_episodes > 0:
            self._need(
                "eps_decay_steps",
                self.eps_decay_steps == 0,
                "0 when eps_decay_episodes is set (one schedule at a time)",
            )
        for k in ("eps_start", "eps_end"):
            self._need(k, 0.0 <= getattr(self, k) <= 1.0, "0 <= eps <= 1")
        self._need("max_grad_norm", self.max_grad_norm >= 0, ">= 0")


MAD3QNConfig = DQNConfig


@dataclass(frozen=True, kw_only=True)
class D3QNConfig(DQNConfig):
    """D3QN baseline: the same dueling double DQN, one network per UAV (not shared)."""


@dataclass(frozen=True, kw_only=True)
class MADQNConfig(DQNConfig):
    """MADQN baseline: one shared network, plain DQN (no dueling head, no double target)."""

    dueling: bool = False
    """Plain linear Q head."""
    double: bool = False
    """Target ``max_a Q_target(s', a)``."""


@dataclass(frozen=True, kw_only=True)
class IDQNConfig(MADQNConfig):
    """IDQN baseline: independent plain DQN per UAV."""


@dataclass(frozen=True, kw_only=True)
class PPOConfig(LearnerConfig):
    """PPO of 002 (Table 1); "ppo" is plain PPO with a value function on the local observation."""

    ON_POLICY: ClassVar[bool] = True

    hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden widths of the policy and of the value network (Table 1: 3 × 512)."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Hidden activation (choose: tanh, the usual PPO choice)."""
    lr: float = 2.5e-4
    """Initial Adam learning rate (Table 1), decayed linearly to 0 over ``lr_decay_steps``."""
    lr_decay_steps: int = 10_000_000
    """Transitions over which the LR decays linearly to 0 (Table 1 max steps 1e7); 0 = constant."""
    gamma: float = 0.995
    """Discount factor (Table 1)."""
    gae_lambda: float = 0.96
    """GAE λ (Table 1)."""
    clip: float = 0.18
    """PPO ratio clipping ε (Table 1)."""
    entropy_coef: float = 3e-3
    """Entropy bonus β (Table 1)."""
    value_coef: float = 0.5
    """Weight of the value loss (choose: 0.5)."""
    value_clip: float = 0.0
    """Clip the value update to ±this around the old value (0 = off)."""
    epochs: int = 4
    """Passes over each rollout (Table 1)."""
    minibatch_size: int = 4096
    """Transitions per gradient step (Table 1 "batch size")."""
    buffer_size: int = 40_960
    """Transitions collected per update (Table 1); the rollout is ceil(buffer_size / B) ticks of B streams."""
    time_horizon: int = 512
    """Steps of a stream after which GAE is cut and bootstrapped from V (Table 1)."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this; 0 = off (choose)."""
    normalize_advantages: bool = True
    """Standardise advantages within each minibatch."""
    centralized_value: bool = False
    """Value function on the global state (MAPPO) instead of the local observation."""
    init_log_std: float = 0.0
    """Initial log σ of the Gaussian head (continuous actions)."""
    curiosity_strength: float = 0.02
    """Weight of the curiosity bonus added to every reward (Table 1: 0.02; 0 = off;
    ``fedmarl.agents.learners.curiosity``)."""
    curiosity_encoding: int = 256
    """Feature width of the curiosity module's encoder (Table 1: 256)."""
    curiosity_lr: float = 3e-4
    """Adam learning rate of the curiosity module (choose: ML-Agents' default)."""

    def _check_ranges(self) -> None:
        self._need("hidden", len(self.hidden) > 0 and min(self.hidden) > 0, "non-empty positive widths")
        self._need("lr", self.lr > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("gae_lambda", 0.0 <= self.gae_lambda <= 1.0, "0 <= gae_lambda <= 1")
        self._need("clip", self.clip > 0, "> 0")
        for k in ("epochs", "minibatch_size", "buffer_size", "time_horizon"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        for k in ("lr_decay_steps",):
            self._need(k, getattr(self, k) >= 0, ">= 0")
        for k in ("entropy_coef", "value_coef", "value_clip", "max_grad_norm", "curiosity_strength"):
            self._need(k, getattr(self, k) >= 0, ">= 0")
        self._need("curiosity_encoding", self.curiosity_encoding >= 1, ">= 1")
        self._need("curiosity_lr", self.curiosity_lr > 0, "> 0")


@dataclass(frozen=True, kw_only=True)
class IPPOConfig(PPOConfig):
    """IPPO: PPO with parameter sharing within a team and a local value function (002)."""


@dataclass(frozen=True, kw_only=True)
class MAPPOConfig(IPPOConfig):
    """MAPPO: IPPO with a centralized value function on the global state."""

    centralized_value: bool = True
    """V(state) instead of V(obs)."""


# algo name -> (config class, "module:LearnerClass")
ALGOS: dict[str, tuple[type[LearnerConfig], str]] = {
    "matd3": (MATD3Config, "fedmarl.agents.learners.matd3:MATD3Learner"),
    "maddpg": (MADDPGConfig, "fedmarl.agents.learners.matd3:MATD3Learner"),
    "mad3qn": (MAD3QNConfig, "fedmarl.agents.learners.dqn:DQNLearner"),
    "d3qn": (D3QNConfig, "fedmarl.agents.learners.dqn:DQNLearner"),
    "madqn": (MADQNConfig, "fedmarl.agents.learners.dqn:DQNLearner"),
    "idqn": (IDQNConfig, "fedmarl.agents.learners.dqn:DQNLearner"),
    "ppo": (PPOConfig, "fedmarl.agents.learners.ppo:PPOLearner"),
    "ippo": (IPPOConfig, "fedmarl.agents.learners.ppo:PPOLearner"),
    "mappo": (MAPPOConfig, "fedmarl.agents.learners.ppo:PPOLearner"),
}


def learner_config_cls(algo: str) -> type[LearnerConfig]:
    """The frozen config dataclass whose fields are the valid ``[learner]`` keys of ``algo``."""
    try:
        return ALGOS[algo][0]
    except KeyError:
        raise LearnerConfigError(
            "learner.algo", f"unknown algorithm {algo!r}; expected one of {sorted(ALGOS)}"
        ) from None


def build_config(algo: str, params: Mapping[str, Any]) -> LearnerConfig:
    """``algo``'s config from ``[learner]`` keys; an unknown key or bad value raises naming it."""
    cls = learner_config_cls(algo)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise LearnerConfigError(f"learner.{unknown[0]}", f"unknown key for algo {algo!r}; valid keys: {sorted(names)}")
    try:
        return cls(**params)
    except ConfigError as e:
        raise LearnerConfigError(f"learner.{e.path}", e.message) from None

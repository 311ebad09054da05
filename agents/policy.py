"""The acting policy, separate from the learning algorithm.

A UAV that only flies a trained policy loads it with ``Policy.load(checkpoint_dir)``: this
builds the actor network alone from the checkpoint's ``policy`` spec and its ``actor.*``
(or ``q.*``) tensors, without the learner, its critics, optimizers or buffers. Learners act
greedily through the very same ``Policy`` object wrapped around their live network, so
``Policy.load(d).act(obs)`` equals ``learner.act(obs, explore=False)`` exactly.

Kinds of policy (``spec["kind"]``):
- ``deterministic``: MATD3 / MADDPG actor, ``tanh`` output in [-1, 1];
- ``q_argmax``: DQN family, the index of the largest Q-value (one column, as float32);
- ``gaussian_tanh``: PPO continuous, the squashed mean ``tanh(μ(o))``;
- ``categorical``: PPO discrete, the most likely index of each branch (one column per branch).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch
from fedmarl.agents.checkpoint import CheckpointError, read_arrays, read_meta, write_checkpoint
from fedmarl.agents.networks import QNetwork, mlp
from torch import nn

KINDS = ("deterministic", "q_argmax", "gaussian_tanh", "categorical")

ALIGN = 64  # bytes: torch's own CPU allocations start on such a boundary


def canonical(x: torch.Tensor) -> torch.Tensor:
    """``x`` laid out as one fresh torch tensor: C-contiguous, starting on an ``ALIGN`` boundary.

    A network's output bits depend on how its input sits in memory, not only on the values:
    the BLAS kernel a matrix gets differs with its strides (a column-major observation, as
    ``encircle_v0.observe`` returns, goes through another path than a row-major copy) and
    with the address of its first element modulo 16 (MKL, AVX2). Every forward pass that
    decides an action goes through here, so the same observation values give the same
    actions whoever built the array -- the scenario itself in each ``run`` process, or the
    rows of one ``observe_many`` the in-process agents of ``debug`` share (agents.share).
    """
    if x.is_contiguous() and x.data_ptr() % ALIGN == 0:
        return x
    return x.clone(memory_format=torch.contiguous_format)


class GaussianActor(nn.Module):
    """Mean network and a state-independent log standard deviation (``mean.*``, ``log_std``)."""

    def __init__(self, mean: nn.Module, act_dim: int, init_log_std: float) -> None:
        super().__init__()
        self.mean = mean
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean(obs)


def build_actor(spec: dict[str, Any], gen: torch.Generator) -> nn.Module:
    """The acting network described by ``spec`` (see ``Policy``), initialised from ``gen``."""
    kind = spec["kind"]
    obs_dim, hidden = int(spec["obs_dim"]), tuple(int(h) for h in spec["hidden"])
    if kind == "deterministic":
        return mlp(obs_dim, hidden, int(spec["act_dim"]), gen, out_activation="tanh")
    if kind == "q_argmax":
        return QNetwork(obs_dim, hidden, int(spec["n_actions"]), gen, dueling=bool(spec["dueling"]))
    if kind == "gaussian_tanh":
        mean = mlp(
            obs_dim, hidden, int(spec["act_dim"]), gen, activation=spec["activation"], init="orthogonal", out_gain=0.01
        )
        return GaussianActor(mean, int(spec["act_dim"]), spec.get("init_log_std", 0.0))
    if kind == "categorical":
        n_out = int(sum(spec["nvec"]))
        return mlp(obs_dim, hidden, n_out, gen, activation=spec["activation"], init="orthogonal", out_gain=0.01)
    raise ValueError(f"unknown policy kind {kind!r}; expected one of {KINDS}")


class Policy:
    """Greedy action of a trained network: ``act(obs [B, obs_dim]) -> [B, act_dim] float32``.

    Args:
        spec: JSON-able description: ``kind``, ``obs_dim``, ``act_dim``, ``hidden``, ``prefix``
            (the parameter-name prefix in checkpoints) and per kind ``n_actions`` / ``dueling``,
            ``activation``, ``nvec``.
        net: the network (a learner passes its live actor; ``load`` builds a fresh one).
    """

    def __init__(self, spec: dict[str, Any], net: nn.Module) -> None:
        if spec.get("kind") not in KINDS:
            raise ValueError(f"unknown policy kind {spec.get('kind')!r}; expected one of {KINDS}")
        self.spec, self.net = spec, net
        self.obs_dim, self.act_dim = int(spec["obs_dim"]), int(spec["act_dim"])
        if spec["kind"] == "categorical":
            self._nvec = [int(n) for n in spec["nvec"]]

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Policy:
        """Build the actor from a learner checkpoint directory, without the learner."""
        meta = read_meta(directory)
        spec = meta.get("policy")
        if not isinstance(spec, dict):
            raise CheckpointError(f"{directory}: checkpoint has no policy spec")
        prefix = spec["prefix"]
        net = build_actor(spec, torch.Generator().manual_seed(0))
        arrays = read_arrays(directory, prefixes=[prefix])
        state = {k[len(prefix) :]: torch.from_numpy(v) for k, v in arrays.items()}
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as e:
            raise CheckpointError(f"{directory}: policy tensors do not match the spec: {e}") from e
        net.eval()
        return cls(spec, net)

    STOCHASTIC = ("gaussian_tanh", "categorical")  # the kinds with a distribution to draw from

    @torch.no_grad()
    def output_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's raw output (what :meth:`mode` and :meth:`draw` turn into actions)."""
        return self.net(canonical(obs))

    def mode(self, out: torch.Tensor) -> torch.Tensor:
        """The greedy action of a raw output."""
        kind = self.spec["kind"]
        if kind == "deterministic":
            return out
        if kind == "gaussian_tanh":
            return torch.tanh(out)
        if kind == "q_argmax":
            return out.argmax(dim=-1, keepdim=True).to(torch.float32)
        return torch.stack([b.argmax(dim=-1) for b in out.split(self._nvec, dim=-1)], dim=-1).to(torch.float32)

    @torch.no_grad()
    def draw(self, out: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """An action drawn from a stochastic policy's raw output with ``gen``: ``tanh(μ + σ·ε)``,
        or each branch by Gumbel-max. ValueError for a deterministic kind."""
        if self.require_stochastic() == "gaussian_tanh":
            noise = torch.randn(out.shape, generator=gen)
            return torch.tanh(out + noise * torch.exp(self.net.log_std))
        cols = []
        for logits in out.split(self._nvec, dim=-1):
            u = torch.rand(logits.shape, generator=gen).clamp_(1e-12, 1.0)
            cols.append((logits - torch.log(-torch.log(u))).argmax(dim=-1))
        return torch.stack(cols, dim=-1).to(torch.float32)

    def require_stochastic(self) -> str:
        """This policy's kind; ValueError naming it when it is deterministic."""
        kind = self.spec["kind"]
        if kind not in self.STOCHASTIC:
            raise ValueError(
                f"a {kind!r} policy is deterministic, there is nothing to sample (stochastic kinds: {self.STOCHASTIC})"
            )
        return kind

    def act_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mode(self.output_tensor(obs))

    def sample_tensor(self, obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        return self.draw(self.output_tensor(obs), gen)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch of observations ``[B, obs_dim]`` (a single ``[obs_dim]`` too)."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"obs: expected shape [B, {self.obs_dim}], got {np.shape(obs)}")
        a = self.act_tensor(torch.from_numpy(x)).numpy()
        return a[0] if single else a


class SampledPolicy:
    """``policy(obs) -> actions`` drawn from a stochastic policy's distribution, not its mode:
    what ML-Agents' inference does by default, and how PPO acts while it trains (both through
    :meth:`Policy.sample_tensor`). The draws come from a generator of its own (``seed``), so an
    evaluation stays reproducible. A deterministic kind has nothing to draw: ValueError naming it.
    """

    def __init__(self, policy: Policy, seed: int) -> None:
        policy.require_stochastic()  # before anything flies
        self.policy = policy
        self.gen = torch.Generator().manual_seed(int(seed))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.policy.obs_dim:
            raise ValueError(f"obs: expected shape [B, {self.policy.obs_dim}], got {np.shape(obs)}")
        return self.policy.sample_tensor(torch.from_numpy(x), self.gen).numpy()


def export_policy(source: str | os.PathLike, dest: str | os.PathLike) -> None:
    """A learner checkpoint's actor alone, in ``dest``: what ``fedmarl eval`` flies, a fraction of
    the size (no critic, no optimizer moments, no buffer). Marked ``policy_only``, so a learner
    refuses to resume from it (``fedmarl.agents.learners.load_learner``)."""
    meta = read_meta(source)
    spec = meta.get("policy")
    if not isinstance(spec, dict):
        raise CheckpointError(f"{source}: checkpoint has no policy spec")
    arrays = read_arrays(source, prefixes=[spec["prefix"]])
    drop = ("format", "version", "state_sha256", "meta_sha256", "optimizers")  # rewritten, or not kept
    keep = {k: v for k, v in meta.items() if k not in drop}
    write_checkpoint(dest, arrays, {**keep, "policy_only": True, "has_buffer": False})

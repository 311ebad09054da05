"""The curiosity bonus of 002's Table 1 (strength 0.02, encoding size 256).

002 trains with Unity ML-Agents, whose "curiosity" reward signal is the intrinsic curiosity
module of Pathak et al. (2017). An encoder ``φ`` maps an observation to ``encoding`` features;
an inverse model predicts the action from ``(φ(o), φ(o'))`` (so ``φ`` keeps what the agent's
actions change); a forward model predicts ``φ(o')`` from ``(φ(o), a)``. A transition's bonus is

    r_int = strength · ½ · mean_k (f(φ(o), a)_k − φ(o')_k)²

— what the agent could not predict of where its action took it. The module learns from each
rollout, before it is dropped, on ``(1 − β)·L_inverse + β·L_forward`` with ``β = 0.2`` (the
forward loss does not move the encoder, as in the paper: the target ``φ(o')`` is detached).
Continuous actions (``[-1, 1]`` boxes) are predicted by regression, categorical ones by
cross-entropy per branch.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from fedmarl.agents.networks import mlp
from torch import nn

FORWARD_WEIGHT = 0.2  # β of the ICM loss (Pathak et al. 2017; ML-Agents uses the same)


class Curiosity(nn.Module):
    """Encoder, forward and inverse models of one learner (see the module docstring).

    Args:
        obs_dim: observation width.
        act_dim: action columns (one per branch for categorical actions).
        nvec: branch sizes of a categorical action, or empty for a continuous one.
        encoding: feature width of ``φ`` (Table 1: 256); also the hidden width of the models.
        gen: the learner's generator (every initial weight is drawn from it).
    """

    def __init__(self, obs_dim: int, act_dim: int, nvec: Sequence[int], encoding: int, gen: torch.Generator):
        super().__init__()
        self.nvec = [int(n) for n in nvec]
        self.a_in = sum(self.nvec) if self.nvec else act_dim  # one-hot branches, or the action itself
        a_out = sum(self.nvec) if self.nvec else act_dim
        self.encoder = mlp(obs_dim, (encoding,), encoding, gen, out_activation="relu")
        self.forward_model = mlp(encoding + self.a_in, (encoding,), encoding, gen)
        self.inverse_model = mlp(2 * encoding, (encoding,), a_out, gen)

    def _action_input(self, action: torch.Tensor) -> torch.Tensor:
        if not self.nvec:
            return action
        cols = [F.one_hot(action[:, k].long(), n).to(torch.float32) for k, n in enumerate(self.nvec)]
        return torch.cat(cols, dim=1)

    def bonus(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """``[B]`` forward-model error ``½ · mean_k (f − φ(o'))²`` (no gradient; times strength outside)."""
        with torch.no_grad():
            phi, phi_next = self.encoder(obs), self.encoder(next_obs)
            pred = self.forward_model(torch.cat((phi, self._action_input(action)), dim=1))
            return 0.5 * (pred - phi_next).pow(2).mean(dim=1)

    def loss(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """``(1 − β)·L_inverse + β·L_forward`` on a minibatch."""
        phi, phi_next = self.encoder(obs), self.encoder(next_obs)
        pred = self.forward_model(torch.cat((phi, self._action_input(action)), dim=1))
        forward = 0.5 * (pred - phi_next.detach()).pow(2).mean(dim=1).mean()
        out = self.inverse_model(torch.cat((phi, phi_next), dim=1))
        if self.nvec:
            inverse = sum(
                F.cross_entropy(logits, action[:, k].long()) for k, logits in enumerate(out.split(self.nvec, dim=1))
            ) / len(self.nvec)
        else:
            inverse = F.mse_loss(torch.tanh(out), action)
        return (1.0 - FORWARD_WEIGHT) * inverse + FORWARD_WEIGHT * forward

"""Torch networks shared by the learners and by the inference-only policy.

Every network is built and initialised with an explicit ``torch.Generator`` and never
touches torch's global RNG: several learners may share one process (debug mode) and must
give the same parameters as when each has its own process.

Parameter names are those of ``nn.Module.named_parameters`` under the learner's prefix, so
an MLP with hidden sizes (64, 64) has ``0.weight``, ``0.bias``, ``2.weight``, ... (the odd
indices are the activations).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

ACTIVATIONS = ("relu", "tanh")


def _act(name: str) -> nn.Module:
    # In-place ReLU: the Linear before it does not need its output for backward; saves an allocation.
    if name == "relu":
        return nn.ReLU(inplace=True)
    if name == "tanh":
        return nn.Tanh()
    raise ValueError(f"unknown activation {name!r}; expected one of {ACTIVATIONS}")


def _linear(n_in: int, n_out: int, gen: torch.Generator, init: str, gain: float) -> nn.Linear:
    # skip_init: nn.Linear's own initialisation would draw from the global RNG.
    layer = nn.utils.skip_init(nn.Linear, n_in, n_out)
    with torch.no_grad():
        if init == "uniform":
            # PyTorch's default for nn.Linear: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
            bound = 1.0 / math.sqrt(n_in)
            nn.init.uniform_(layer.weight, -bound, bound, generator=gen)
            nn.init.uniform_(layer.bias, -bound, bound, generator=gen)
        elif init == "orthogonal":
            nn.init.orthogonal_(layer.weight, gain=gain, generator=gen)
            layer.bias.zero_()
        else:
            raise ValueError(f"unknown init {init!r}; expected 'uniform' or 'orthogonal'")
    return layer


def mlp(
    n_in: int,
    hidden: Sequence[int],
    n_out: int,
    gen: torch.Generator,
    *,
    activation: str = "relu",
    out_activation: str | None = None,
    init: str = "uniform",
    hidden_gain: float = math.sqrt(2.0),
    out_gain: float = 1.0,
) -> nn.Sequential:
    """``Linear → act → ... → Linear [→ out_activation]`` initialised from ``gen``.

    Args:
        n_in: input width.
        hidden: hidden layer widths, e.g. ``(64, 64)``.
        n_out: output width.
        gen: the owner's generator; the layers draw from it in order.
        activation: ``"relu"`` or ``"tanh"`` between layers.
        out_activation: ``None``, ``"tanh"`` (bounded actions) or ``"relu"``.
        init: ``"uniform"`` (PyTorch default) or ``"orthogonal"`` (gains below).
        hidden_gain / out_gain: orthogonal gains of hidden and output layers.
    """
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layers += [_linear(width, h, gen, init, hidden_gain), _act(activation)]
        width = h
    layers.append(_linear(width, n_out, gen, init, out_gain))
    if out_activation is not None:
        layers.append(_act(out_activation))
    return nn.Sequential(*layers)


class QNetwork(nn.Module):
    """Q-values for ``n_actions`` discrete actions, optionally dueling.

    Dueling (Wang et al. 2016, 001 §"D3QN"): a shared trunk feeds a value stream V(s) and an
    advantage stream A(s, a), combined as ``Q = V + A − mean_a A``; subtracting the mean makes
    V and A identifiable (adding a constant to A changes nothing).
    Parameters: ``trunk.*``, then ``value.*`` and ``advantage.*`` (dueling) or ``head.*``.
    """

    def __init__(
        self, n_in: int, hidden: Sequence[int], n_actions: int, gen: torch.Generator, *, dueling: bool
    ) -> None:
        super().__init__()
        self.dueling = dueling
        trunk = mlp(n_in, hidden[:-1], hidden[-1], gen) if hidden else None
        if trunk is None:
            raise ValueError("QNetwork needs at least one hidden layer")
        trunk.append(_act("relu"))
        self.trunk = trunk
        if dueling:
            self.value = _linear(hidden[-1], 1, gen, "uniform", 1.0)
            self.advantage = _linear(hidden[-1], n_actions, gen, "uniform", 1.0)
        else:
            self.head = _linear(hidden[-1], n_actions, gen, "uniform", 1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = self.trunk(obs)
        if not self.dueling:
            return self.head(z)
        return dueling_combine(self.value(z), self.advantage(z))


def dueling_combine(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
    """``Q = V + A − mean(A)`` over the action axis (last). ``value`` is ``[..., 1]``."""
    return value + advantage - advantage.mean(dim=-1, keepdim=True)


def soft_update(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], tau: float) -> None:
    """Polyak averaging ``target ← τ·source + (1 − τ)·target`` in place (one fused call)."""
    with torch.no_grad():
        if tau >= 1.0:
            torch._foreach_copy_(list(target), list(source))
        else:
            torch._foreach_lerp_(list(target), list(source), tau)

"""Exploration noise for deterministic continuous policies, drawn from the owner's generator.

Both processes keep one row of state per row of the action batch (one per world); the
learner resets the rows whose episode ended (``reset(mask)``), so an OU process never carries
momentum across episodes. With a decision interval (``fedmarl.agents.decisions``) a row advances at
its world's decisions only, so θ and σ are per decision.
"""

from __future__ import annotations

import numpy as np


class GaussianNoise:
    """Independent ``N(0, sigma²)`` per step and action component."""

    def __init__(self, act_dim: int, sigma: float) -> None:
        self.act_dim, self.sigma = int(act_dim), float(sigma)

    def sample(self, batch: int, rng: np.random.Generator, rows: np.ndarray | None = None) -> np.ndarray:
        """``[batch, act_dim]`` draws (``rows`` changes nothing: no state to advance)."""
        return (self.sigma * rng.standard_normal((batch, self.act_dim))).astype(np.float32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        pass


class OUNoise:
    """Ornstein–Uhlenbeck process ``x ← x + θ(μ − x)·dt + σ·√dt·N(0, 1)`` per batch row.

    With the paper's θ = 0.15, σ = 0.2 (000 Table 4) and dt = 1 (one step per decision: per tick
    at ``learner.decision_interval`` 1), the
    stationary standard deviation is σ/√(2θ) ≈ 0.37 in action units of [−1, 1].
    """

    def __init__(self, act_dim: int, theta: float, sigma: float, mu: float = 0.0, dt: float = 1.0) -> None:
        self.act_dim = int(act_dim)
        self.theta, self.sigma, self.mu, self.dt = float(theta), float(sigma), float(mu), float(dt)
        self.x = np.zeros((0, self.act_dim), dtype=np.float64)

    def sample(self, batch: int, rng: np.random.Generator, rows: np.ndarray | None = None) -> np.ndarray:
        """One step of the process; ``rows`` (``[batch]`` bool): only those rows advance (the
        worlds that decide at this tick, ``fedmarl.agents.decisions``), the others keep their state.
        The draws are made for every row either way, so the generator's stream does not depend
        on which rows decide."""
        if self.x.shape[0] != batch:  # first call, or the runtime changed W: start afresh
            self.x = np.full((batch, self.act_dim), self.mu, dtype=np.float64)
        eps = rng.standard_normal((batch, self.act_dim))
        x = self.x + self.theta * (self.mu - self.x) * self.dt + self.sigma * np.sqrt(self.dt) * eps
        self.x = x if rows is None else np.where(np.asarray(rows, dtype=bool)[:, None], x, self.x)
        return self.x.astype(np.float32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Set rows where ``mask`` is true (all rows if None) back to μ."""
        if mask is None:
            self.x[:] = self.mu
        elif self.x.shape[0] == len(mask):
            self.x[np.asarray(mask, dtype=bool)] = self.mu

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {"x": self.x.copy()}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.x = np.asarray(arrays["x"], dtype=np.float64).reshape(-1, self.act_dim).copy()


def make_noise(kind: str, act_dim: int, *, sigma: float, theta: float) -> GaussianNoise | OUNoise:
    """``"ou"`` or ``"gaussian"`` exploration noise."""
    if kind == "ou":
        return OUNoise(act_dim, theta=theta, sigma=sigma)
    if kind == "gaussian":
        return GaussianNoise(act_dim, sigma=sigma)
    raise ValueError(f"unknown exploration noise {kind!r}; expected 'ou' or 'gaussian'")

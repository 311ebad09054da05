"""sim: multi-agent UAV scenarios as pure numpy functions, with PettingZoo and vectorized wrappers.

    from fedmarl import sim

    sim.registry()                                   # {"encircle_v0": ScenarioSpec, ...}
    env = sim.make("encircle_v0", n_defenders=3)     # PettingZoo ParallelEnv
    venv = sim.make_vec("encircle_v0", num_worlds=4096)
    core = sim.make_core("encircle_v0")              # the pure functions (docs/internals.md §1)

Imports numpy and gymnasium only; pettingzoo when a ParallelEnv is made, matplotlib when
something is drawn. Nothing from torch, zenoh or the other packages of the repo.
"""

from fedmarl.sim.core import Judgement, Scenario, World
from fedmarl.sim.registry import ScenarioSpec, make, make_core, make_vec, register, registry

__all__ = ["Judgement", "Scenario", "ScenarioSpec", "World", "make", "make_core", "make_vec", "register", "registry"]

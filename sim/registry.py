"""Scenario names to their config class and factories (`fedmarl.sim.registry()`, `fedmarl.sim.make`, ...)."""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from fedmarl.sim.core import Scenario, make_config
from fedmarl.sim.vector import VecEnv


@dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario: `name`, its frozen `config_cls`, and the factories."""

    name: str
    config_cls: type
    scenario_cls: type

    def make_core(self, **kwargs) -> Scenario:
        """The scenario's pure functions (`fedmarl.sim.core.Scenario`) for this config."""
        return self.scenario_cls(make_config(self.config_cls, kwargs))

    def make(self, *, render_mode: str | None = None, world_index: int = 0, **kwargs):
        """A PettingZoo ParallelEnv; `world_index` picks which world of a run seed it plays."""
        from fedmarl.sim.parallel import ScenarioParallelEnv  # lazy: pettingzoo, only when a ParallelEnv is made

        return ScenarioParallelEnv(self.make_core(**kwargs), render_mode=render_mode, world_index=world_index)

    def make_vec(self, *, num_worlds: int, **kwargs):
        """The vectorized core over `num_worlds` worlds (`fedmarl.sim.vector.VecEnv`)."""
        return VecEnv(self.make_core(**kwargs), num_worlds)


_REGISTRY: dict[str, ScenarioSpec] = {}
_BUILTIN = {"encircle_v0": ("fedmarl.sim.scenarios.encircle_v0", "Encircle", "EncircleConfig")}
_BUILTIN["avoid_v0"] = ("fedmarl.sim.scenarios.avoid_v0", "Avoid", "AvoidConfig")
_BUILTIN["dogfight_v0"] = ("fedmarl.sim.scenarios.dogfight_v0", "Dogfight", "DogfightConfig")


def register(spec: ScenarioSpec) -> None:
    """Add a scenario under `spec.name` (an error if the name is taken)."""
    if spec.name in _REGISTRY:
        raise ValueError(f"scenario {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec


def _load_builtin() -> None:
    for name, (mod, cls, cfg) in _BUILTIN.items():
        if name not in _REGISTRY:
            m = importlib.import_module(mod)
            register(ScenarioSpec(name, getattr(m, cfg), getattr(m, cls)))


def registry() -> dict[str, ScenarioSpec]:
    """Every registered scenario, `{name: ScenarioSpec}` (a copy)."""
    _load_builtin()
    return dict(_REGISTRY)


def spec(name: str) -> ScenarioSpec:
    """The spec of scenario `name`; KeyError listing the known names otherwise."""
    reg = registry()
    try:
        return reg[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; registered: {', '.join(sorted(reg))}") from None


def make_core(name: str, **kwargs) -> Scenario:
    """`fedmarl.sim.make_core("encircle_v0", n_defenders=3)`: the scenario's pure functions."""
    return spec(name).make_core(**kwargs)


def make(name: str, **kwargs):
    """`fedmarl.sim.make("encircle_v0", n_defenders=3, render_mode="rgb_array")`: a PettingZoo ParallelEnv."""
    return spec(name).make(**kwargs)


def make_vec(name: str, num_worlds: int, **kwargs):
    """`fedmarl.sim.make_vec("encircle_v0", num_worlds=4096)`: the vectorized core."""
    return spec(name).make_vec(num_worlds=num_worlds, **kwargs)

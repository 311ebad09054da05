"""Learners behind one interface (see ``fedmarl.agents.learners.base``).

The configs, the registry and ``Transition`` (``fedmarl.agents.learners.configs``) import without
torch; ``Learner``, ``make_learner`` and ``load_learner`` load torch when first asked for.
"""

from fedmarl.agents.learners.configs import (
    ALGOS,
    LearnerConfig,
    LearnerConfigError,
    Transition,
    build_config,
    learner_config_cls,
)

_WITH_TORCH = ("Learner", "load_learner", "make_learner")

__all__ = [
    "ALGOS",
    "Learner",
    "LearnerConfig",
    "LearnerConfigError",
    "Transition",
    "build_config",
    "learner_config_cls",
    "load_learner",
    "make_learner",
]


def __getattr__(name: str):
    if name in _WITH_TORCH:
        from fedmarl.agents.learners import base  # lazy: torch, loaded by the first learner asked for

        return getattr(base, name)
    raise AttributeError(f"module 'agents.learners' has no attribute {name!r}")

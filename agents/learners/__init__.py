"""Learners behind one interface (see ``agents.learners.base``)."""

from agents.learners.base import (
    ALGOS,
    Learner,
    LearnerConfig,
    LearnerConfigError,
    Transition,
    build_config,
    learner_config_cls,
    load_learner,
    make_learner,
)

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

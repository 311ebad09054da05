"""The run's random streams outside ``sim``: every generator the runtime seeds, in one list.

A stream is ``(run seed, stream number, counters...)`` through numpy's ``SeedSequence``, so two
streams never share numbers and each is a pure function of the run's seed: what a UAV draws
does not depend on what another process drew, nor on the order processes start in. (``sim``
draws from its own counter-based hash, ``fedmarl.sim.rng``; the fault model from ``fedmarl.faults``'
keyed streams.) The numbers are part of what a seed reproduces: changing one changes every
run's bytes, so a new stream takes a new number.
"""

from __future__ import annotations

import numpy as np

SCRIPTED = 7
"""A scripted UAV's own random choices (``fedmarl.agents.uav``), counters: the entity index."""
LEARNER = 11
"""Each learner's seed (``fedmarl.coordinator.build.learner_seed``), counters: the entity index."""
RANDOM_POLICY = 13
"""The uniform actions of ``learner.algo = "random"``, counters: the entity index."""
BYZANTINE = 0xB12
"""A Byzantine member's poisoned update (``fedmarl.agents.attack``), counters: entity index, round."""
EVAL_SAMPLING = 17
"""``fedmarl eval --sample``: the draws of each UAV's stochastic policy, counters: the entity index."""

EVAL_SEED_OFFSET = 1000
"""``fedmarl eval`` (and ``sweep --eval``) flies the episodes of seed ``run.seed + 1000``: never
the training episodes."""
VALIDATION_SEED_OFFSET = 2000
"""``fedmarl select`` chooses a snapshot on the episodes of ``run.seed + 2000``: never the
episodes ``fedmarl eval`` reports."""


def sequence(seed: int, stream: int, *counters: int) -> np.random.SeedSequence:
    """The ``SeedSequence`` of ``stream`` for these counters."""
    return np.random.SeedSequence([int(seed), int(stream), *(int(c) for c in counters)])


def generator(seed: int, stream: int, *counters: int) -> np.random.Generator:
    """A numpy ``Generator`` on :func:`sequence`."""
    return np.random.default_rng(sequence(seed, stream, *counters))

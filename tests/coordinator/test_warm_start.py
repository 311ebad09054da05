"""`run.init_from`: a new run's learners start their acting networks from a trained run."""

import numpy as np
import pytest
from fedmarl.agents.learners import make_learner
from fedmarl.coordinator.build import build_agent
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError
from tests.coordinator.conftest import TINY


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny encircle 3v1 run that has learned something (its actors moved from their init)."""
    out = tmp_path_factory.mktemp("src") / "a"
    plan = plan_new(None, TINY, out, "debug")
    assert run_debug(plan, show_progress=False) == 0
    return out


def _agent(tmp_path, sets, uav):
    plan = plan_new(None, [*TINY, *sets], tmp_path / "b", "debug")
    return build_agent(plan, uav, MemoryBus(MemoryHub()))


def _actor(learner):
    return {k: v for k, v in learner.get_params().items() if k.startswith(("actor.", "target_actor."))}


def test_each_uav_starts_from_its_own_actor_and_the_critics_start_fresh(trained, tmp_path):
    from fedmarl.agents.learners import load_learner

    source = load_learner(trained / "checkpoints" / "agents" / "defender_1")
    fresh = _agent(tmp_path / "fresh", [], "defender_1").learner
    warm = _agent(tmp_path, [f'run.init_from="{trained}"'], "defender_1").learner
    theirs, mine = source.get_params(), warm.get_params()
    for k in (k for k in mine if k.startswith("actor.")):
        assert np.array_equal(mine[k], theirs[k])
        assert np.array_equal(mine["target_" + k], theirs[k])  # the target starts as the actor
    assert any(not np.array_equal(mine[k], fresh.get_params()[k]) for k in mine if k.startswith("actor."))
    for k in (k for k in mine if k.startswith("critic")):  # critics: as a fresh run builds them
        assert np.array_equal(mine[k], fresh.get_params()[k])


def test_a_larger_team_hands_the_extra_uav_a_teammates_policy(trained, tmp_path):
    from fedmarl.agents.learners import load_learner

    # 4 defenders observing 2 teammates each, as the 3-defender source did
    sets = [f'run.init_from="{trained}"', "scenario.n_defenders=4", "scenario.obs_teammates=2"]
    warm = _agent(tmp_path, sets, "defender_3").learner
    first = load_learner(trained / "checkpoints" / "agents" / "defender_0").get_params()  # k = 3 mod 3
    assert all(np.array_equal(v, first[k]) for k, v in warm.get_params().items() if k.startswith("actor."))


def test_a_source_that_does_not_fit_is_refused_naming_the_key(trained, tmp_path):
    with pytest.raises(ConfigError, match=r"run\.init_from.*obs_teammates"):
        plan_new(None, [*TINY, f'run.init_from="{trained}"', "scenario.n_defenders=2"], tmp_path / "c", "debug")
    assert not (tmp_path / "c").exists()  # no run directory left behind
    with pytest.raises(ConfigError, match=r"run\.init_from.*no such run"):
        plan_new(None, [*TINY, f'run.init_from="{tmp_path / "nothing"}"'], tmp_path / "d", "debug")
    with pytest.raises(ConfigError, match=r"run\.init_from.*learner\.algo"):
        plan_new(
            None,
            [*TINY, f'run.init_from="{trained}"', 'learner.algo="maddpg"', "learner.twin_min_weight=1"],
            tmp_path / "e",
            "debug",
        )


def test_start_from_refuses_a_policy_of_another_shape():
    import gymnasium as gym

    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    kw = {"obs_dim": 6, "action_space": space, "state_dim": 8, "n_agents": 2, "seed": 0}
    small = make_learner("matd3", actor_hidden=(16, 16), **kw)
    with pytest.raises(ValueError, match="hidden"):
        make_learner("matd3", **kw).start_from(small.policy)
    other = make_learner("matd3", actor_hidden=(16, 16), **{**kw, "seed": 1})
    other.start_from(small.policy)
    assert all(np.array_equal(a, b) for a, b in zip(_actor(other).values(), _actor(small).values()))

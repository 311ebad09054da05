"""PettingZoo conformance, spaces, config validation and the registry."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import warnings

import numpy as np
import pytest
from fedmarl.sim.core import field_docs
from pettingzoo.test import parallel_api_test, parallel_seed_test

from fedmarl import sim

VARIANTS = [{}, {"n_defenders": 2}, {"n_intruders": 2, "intruders_as_agents": True}, {"intruder_policy": "random"}]


@pytest.mark.parametrize("name", sorted(sim.registry()))
@pytest.mark.parametrize("kwargs", VARIANTS, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()) or "default")
def test_parallel_api_and_seed(name, kwargs):
    if name != "encircle_v0" and kwargs:
        pytest.skip("variants are encircle_v0's keywords")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test warns on protocol slips; make them fail
        parallel_api_test(sim.make(name, **kwargs), num_cycles=400)
    parallel_seed_test(lambda: sim.make(name, **kwargs), num_cycles=200)


def test_registry_lists_encircle_with_its_config():
    reg = sim.registry()
    assert "encircle_v0" in reg
    spec = reg["encircle_v0"]
    assert spec.name == "encircle_v0"
    assert dataclasses.is_dataclass(spec.config_cls)
    cfg = spec.config_cls()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_defenders = 4  # frozen
    with pytest.raises(TypeError):
        spec.config_cls(3)  # keyword-only


def test_every_config_field_is_documented():
    cls = sim.registry()["encircle_v0"].config_cls
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not missing, f"fields without a docstring: {missing}"


def test_unknown_keyword_is_a_type_error_naming_it():
    with pytest.raises(TypeError, match="n_defender'"):
        sim.make("encircle_v0", n_defender=3)
    with pytest.raises(TypeError, match="bogus"):
        sim.make_vec("encircle_v0", num_worlds=2, bogus=1)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"n_defenders": 0}, "n_defenders"),
        ({"n_defenders": 2.5}, "n_defenders"),
        ({"n_defenders": True}, "n_defenders"),
        ({"intruder_policy": "greedy"}, "intruder_policy"),
        ({"d_saf": 9.0}, "d_saf"),
        ({"dt": -0.1}, "dt"),
        ({"lambda1": float("nan")}, "lambda1"),
        ({"intruder_spawn_r_max": 60.0}, "intruder_spawn_r_max"),
        ({"defender_a_min": 2.0}, "defender_a_min"),
    ],
)
def test_bad_value_is_a_value_error_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        sim.make_core("encircle_v0", **kw)


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(KeyError, match="encircle_v0"):
        sim.make("nope_v0")


def test_spaces_are_cached_float32_and_finite():
    env = sim.make("encircle_v0")
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        for sp in (env.observation_space(a), env.action_space(a), env.state_space):
            assert sp.dtype == np.float32
            assert np.all(np.isfinite(sp.low)) and np.all(np.isfinite(sp.high))
    assert env.observation_space("defender_0").shape == (16,)
    assert env.action_space("defender_0").shape == (2,)
    assert env.state_space.shape == (28,)
    # Two envs never share space objects (seeding one must not move the other).
    assert sim.make("encircle_v0").action_space("defender_0") is not env.action_space("defender_0")


def test_observations_and_state_stay_in_their_spaces():
    env = sim.make("encircle_v0", intruders_as_agents=True)
    obs, infos = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(600):
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), a
        assert env.state_space.contains(env.state())
        obs, *_ = env.step({a: rng.uniform(-3, 3, 2).astype(np.float32) for a in env.agents})
        if not env.agents:
            obs, infos = env.reset()


def test_info_keys_are_fixed_from_reset():
    env = sim.make("encircle_v0")
    _, infos = env.reset(seed=0)
    keys = set(infos["defender_0"])
    assert {"success", "collision", "intrusion", "timeout"} <= keys
    while env.agents:
        _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        for a, info in infos.items():
            assert set(info) == keys and all(isinstance(v, float) for v in info.values()), a


def test_terminated_and_truncated_are_kept_apart():
    env = sim.make("encircle_v0", max_steps=5)
    env.reset(seed=0)
    while env.agents:
        _, _, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert infos["defender_0"]["timeout"] == 1.0


def test_step_errors_name_the_agent():
    env = sim.make("encircle_v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="defender_2"):
        env.step({"defender_0": np.zeros(2), "defender_1": np.zeros(2)})
    with pytest.raises(ValueError, match="defender_1"):
        env.step({"defender_0": np.zeros(2), "defender_1": np.array([np.nan, 0.0]), "defender_2": np.zeros(2)})


def test_snapshot_describes_every_entity():
    env = sim.make("encircle_v0", n_defenders=2)
    env.reset(seed=1)
    snap = env.snapshot()
    assert snap["pos"].shape == (3, 2) and snap["speed"].shape == (3,)
    assert snap["heading"].shape == (3,) and snap["omega"].shape == (3,)
    assert snap["team"].tolist() == ["defender", "defender", "intruder"]
    np.testing.assert_array_equal(snap["pos"], env.world.ent[0, :, :2])


def test_reset_without_seed_continues_the_episode_numbers():
    a, b = sim.make("encircle_v0"), sim.make("encircle_v0")
    a.reset(seed=5)
    a.reset()  # episode 1 of seed 5
    venv = sim.make_vec("encircle_v0", num_worlds=1)
    venv.reset(seed=5)
    fresh = venv.core.reset(5, [0], [1])
    np.testing.assert_array_equal(a.world.ent, fresh.ent)
    b.reset(seed=5)
    assert not np.array_equal(a.world.ent, b.world.ent)


def test_import_sim_stays_light():
    # fedmarl.sim loads its parent package (light by design) and nothing else of fedmarl.
    code = (
        "import sys; from fedmarl import sim; sim.make_core('encircle_v0'); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'zenoh', 'matplotlib', 'pettingzoo') "
        "or (m.startswith('fedmarl.') and not m.startswith('fedmarl.sim'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"

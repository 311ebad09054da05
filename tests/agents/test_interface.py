"""The interface every learner shares: factory, configs, params, checkpoints, determinism."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from fedmarl.agents.checkpoint import META, CheckpointError
from fedmarl.agents.learners import ALGOS, LearnerConfigError, learner_config_cls, load_learner, make_learner
from fedmarl.agents.learners.base import Learner
from fedmarl.agents.policy import Policy, export_policy
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.agents.conftest import SPACES, random_transition, small_learner

ALL = sorted(ALGOS)


def run(learner, ticks, seed, explore=True):
    """Feed `ticks` batches of 8 transitions, updating after each; return the stats seen."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(ticks):
        learner.observe(random_transition(rng, learner, explore=explore))
        out.append(learner.update())
    return out


def assert_same_params(a, b):
    pa, pb = a.get_params(), b.get_params()
    assert pa.keys() == pb.keys()
    for k in pa:
        assert np.array_equal(pa[k], pb[k]), k


# ----------------------------------------------------------------------------- factory and configs


@pytest.mark.parametrize("algo", ALL)
def test_every_algo_builds_acts_and_learns(algo):
    learner = small_learner(algo)
    assert isinstance(learner, Learner) and learner.algo == algo
    obs = np.random.default_rng(0).normal(size=(5, 6)).astype(np.float32)
    for explore in (False, True):
        a = learner.act(obs, explore=explore)
        assert a.dtype == np.float32 and a.shape == (5, learner.act_dim)
    stats = [s for s in run(learner, 10, 0) if s]
    assert stats and all(isinstance(v, float) for s in stats for v in s.values())


@pytest.mark.parametrize("algo", ALL)
def test_config_class_validates_keys_and_values(algo):
    cls = learner_config_cls(algo)
    cfg = cls()
    assert cfg == cls(**cfg.to_dict())
    with pytest.raises(LearnerConfigError, match=r"learner\.not_a_key"):
        small_learner(algo, not_a_key=1)
    field = "batch_size" if hasattr(cfg, "batch_size") else "minibatch_size"
    with pytest.raises(LearnerConfigError, match=rf"learner\.{field}"):
        small_learner(algo, **{field: "big"})
    with pytest.raises(LearnerConfigError, match=rf"learner\.{field}"):
        small_learner(algo, **{field: 0})
    with pytest.raises(LearnerConfigError, match="learner.adam_impl"):
        small_learner(algo, adam_impl="turbo")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gamma = 0.5  # frozen


def test_unknown_algo_and_bad_dims():
    with pytest.raises(LearnerConfigError, match="'sac'"):
        learner_config_cls("sac")
    with pytest.raises(ValueError, match="obs_dim"):
        make_learner("ppo", obs_dim=0, action_space=SPACES["ppo"], seed=0)
    with pytest.raises(ValueError, match="seed"):
        make_learner("ppo", obs_dim=3, action_space=SPACES["ppo"], seed=-1)


def test_matd3_defaults_are_table_4():
    c = learner_config_cls("matd3")()
    assert (c.actor_hidden, c.critic_hidden, c.buffer_size, c.batch_size, c.gamma, c.actor_lr, c.critic_lr, c.tau) == (
        (64, 64),
        (128, 128),
        1_000_000,
        512,
        0.95,
        1e-4,
        1e-3,
        0.01,
    )
    assert (c.policy_delay, c.exploration, c.noise_theta, c.noise_sigma, c.twin_critics) == (2, "ou", 0.15, 0.2, True)


def test_config_lists_become_tuples():
    c = learner_config_cls("matd3")(actor_hidden=[8, 8])
    assert c.actor_hidden == (8, 8)
    with pytest.raises(LearnerConfigError, match="actor_hidden"):
        learner_config_cls("matd3")(actor_hidden=[8, "x"])


# ----------------------------------------------------------------------------- parameters


@pytest.mark.parametrize("algo", ALL)
def test_param_names_groups_and_round_trip(algo):
    a, b = small_learner(algo, seed=1), small_learner(algo, seed=2)
    pa = a.get_params()
    assert all(v.dtype == np.float32 for v in pa.values())
    assert set(a.groups) == {"actor", "critic", "target"}
    groups = {g: set(a.get_params((g,))) for g in a.groups}
    assert set().union(*groups.values()) == set(pa)
    assert all(k.startswith("actor.") or k.startswith("q.") for k in groups["actor"])
    if "target" in groups:
        assert all(k.startswith("target_") for k in groups["target"])
    with pytest.raises(ValueError, match="unknown parameter group 'bogus'"):
        a.get_params(("bogus",))
    b.set_params(pa)
    assert_same_params(a, b)
    obs = np.random.default_rng(0).normal(size=(7, 6)).astype(np.float32)
    assert np.array_equal(a.act(obs, False), b.act(obs, False))
    pa["actor.0.weight" if "actor.0.weight" in pa else next(iter(pa))] += 1.0  # a copy: the learner is unchanged
    assert_same_params(a, b)


def test_set_params_is_strict():
    learner = small_learner("matd3")
    w = learner.get_params()["actor.0.weight"]
    with pytest.raises(KeyError, match="actor.9.weight"):
        learner.set_params({"actor.9.weight": w})
    with pytest.raises(ValueError, match=r"actor.0.weight.*shape"):
        learner.set_params({"actor.0.weight": w[:, :2]})
    with pytest.raises(ValueError, match="float"):
        learner.set_params({"actor.0.weight": w.astype(np.int64)})
    before = learner.get_params()
    with pytest.raises(ValueError):  # nothing is written when one entry is bad
        learner.set_params({"actor.0.bias": before["actor.0.bias"] + 1, "actor.2.weight": w})
    assert np.array_equal(learner.get_params()["actor.0.bias"], before["actor.0.bias"])


@settings(max_examples=10, deadline=None)
@given(
    algo=st.sampled_from(ALL), weight=st.floats(0.05, 0.95), seeds=st.tuples(st.integers(0, 99), st.integers(100, 199))
)
def test_fedavg_of_two_learners_is_the_weighted_average(algo, weight, seeds):
    a, b = small_learner(algo, seed=seeds[0]), small_learner(algo, seed=seeds[1])
    run(a, 6, seed=1), run(b, 6, seed=2)
    pa, pb = a.get_params(("actor",)), b.get_params(("actor",))
    avg = {k: np.average(np.stack([pa[k], pb[k]]), axis=0, weights=[weight, 1 - weight]).astype(np.float32) for k in pa}
    before = a.get_params()
    a.set_params(avg)
    got = a.get_params()
    for k in avg:
        assert np.array_equal(got[k], avg[k]), k
    assert any(not np.array_equal(avg[k], pa[k]) and not np.array_equal(avg[k], pb[k]) for k in avg)
    for k in set(got) - set(avg):  # the other groups are untouched
        assert np.array_equal(got[k], before[k]), k


# ----------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("algo", ALL)
def test_checkpoint_restores_actions_and_policy_loads_alone(algo, tmp_path):
    learner = small_learner(algo, seed=3)
    run(learner, 9, seed=0)
    learner.save(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"state.safetensors", "meta.json"}
    obs = np.random.default_rng(1).normal(size=(16, 6)).astype(np.float32)
    again = load_learner(tmp_path)
    assert type(again) is type(learner) and again.config == learner.config
    assert_same_params(again, learner)
    policy = Policy.load(tmp_path)
    assert np.array_equal(policy.act(obs), learner.act(obs, explore=False))
    assert np.array_equal(policy.act(obs[0]), learner.act(obs[:1], explore=False)[0])
    assert np.array_equal(again.act(obs, explore=False), learner.act(obs, explore=False))


@pytest.mark.parametrize("algo", ALL)
def test_an_exported_policy_flies_the_same_actions_and_no_learner_resumes_from_it(algo, tmp_path):
    learner = small_learner(algo, seed=3)
    run(learner, 9, seed=0)
    learner.save(tmp_path / "full")
    export_policy(tmp_path / "full", tmp_path / "policy")
    obs = np.random.default_rng(1).normal(size=(16, 6)).astype(np.float32)
    assert np.array_equal(Policy.load(tmp_path / "policy").act(obs), learner.act(obs, explore=False))
    full, alone = (tmp_path / d / "state.safetensors" for d in ("full", "policy"))
    assert alone.stat().st_size < full.stat().st_size
    with pytest.raises(CheckpointError, match="policy alone"):
        load_learner(tmp_path / "policy")


@pytest.mark.parametrize("algo", ["matd3", "maddpg", "mad3qn", "madqn", "ppo", "mappo"])
def test_continuing_from_a_checkpoint_equals_never_stopping(algo, tmp_path):
    a = small_learner(algo, seed=4)
    run(a, 11, seed=0)  # past warm-up, mid-rollout for PPO (64 / 8 = 8 ticks per update)
    a.save(tmp_path, include_buffer=True)
    b = load_learner(tmp_path)
    sa, sb = run(a, 13, seed=1), run(b, 13, seed=1)  # explore=True: RNG and noise states matter
    assert sa == sb and any(sa)
    assert_same_params(a, b)
    obs = np.random.default_rng(2).normal(size=(4, 6)).astype(np.float32)
    assert np.array_equal(a.act(obs, explore=True), b.act(obs, explore=True))


def test_checkpoint_without_buffer_is_smaller_and_still_learns(tmp_path):
    a = small_learner("matd3", seed=4)
    run(a, 10, seed=0)
    a.save(tmp_path / "full", include_buffer=True)
    a.save(tmp_path / "lean")
    assert (tmp_path / "lean" / "state.safetensors").stat().st_size < (
        tmp_path / "full" / "state.safetensors"
    ).stat().st_size
    b = load_learner(tmp_path / "lean")
    assert len(b.buffer) == 0 and b.critic_updates == a.critic_updates
    assert run(b, 5, seed=1)[-1]


def test_corrupt_or_foreign_checkpoints_raise(tmp_path):
    with pytest.raises(CheckpointError, match="missing"):
        load_learner(tmp_path)
    small_learner("ppo").save(tmp_path)
    meta = json.loads((tmp_path / META).read_text())
    (tmp_path / META).write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(CheckpointError, match="v99"):
        Policy.load(tmp_path)
    (tmp_path / META).write_text("{not json")
    with pytest.raises(CheckpointError, match="JSON"):
        load_learner(tmp_path)


def test_no_pickle_torch_load_or_transport_in_the_learning_side():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "agents"
    mine = ["networks.py", "buffers.py", "noise.py", "policy.py", "checkpoint.py"]
    for path in [*(root / m for m in mine), *root.glob("learners/*.py")]:
        text = path.read_text()
        assert "import pickle" not in text and "torch.load(" not in text, path
        assert "zenoh" not in text and "fedmarl.bus" not in text, path


# ----------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("algo", ALL)
def test_same_seed_same_data_same_parameters(algo):
    a, b = small_learner(algo, seed=9), small_learner(algo, seed=9)
    run(a, 10, seed=5), run(b, 10, seed=5)
    assert_same_params(a, b)
    c = small_learner(algo, seed=10)
    run(c, 10, seed=5)
    assert not np.array_equal(a.get_params()[next(iter(a.get_params()))], c.get_params()[next(iter(c.get_params()))])


@pytest.mark.parametrize("algo", ["matd3", "mad3qn", "ppo"])
def test_learners_sharing_a_process_do_not_disturb_each_other(algo):
    alone = small_learner(algo, seed=1)
    run(alone, 10, seed=5)
    torch_state, np_state = torch.get_rng_state(), np.random.get_state()[1].copy()
    x, y = small_learner(algo, seed=1), small_learner(algo, seed=2)
    rx, ry = np.random.default_rng(5), np.random.default_rng(6)
    for _ in range(10):  # interleaved, as in debug mode
        y.observe(random_transition(ry, y)), y.update()
        x.observe(random_transition(rx, x)), x.update()
    assert_same_params(alone, x)
    assert torch.equal(torch.get_rng_state(), torch_state)  # the global RNGs were never used
    assert np.array_equal(np.random.get_state()[1], np_state)


def test_a_damaged_or_cut_checkpoint_fails_to_load_and_never_loads_other_numbers(tmp_path):
    """Real corrupted bytes in both files of a checkpoint: flipped bits anywhere in the arrays
    file, cuts at any length, and flips in meta.json each raise CheckpointError (or, in the
    JSON's text, load the very same learner), never another exception."""
    import random

    from fedmarl.agents.checkpoint import TENSORS

    src = tmp_path / "src"
    small_learner("matd3").save(src)
    good = {p.name: p.read_bytes() for p in src.iterdir()}
    ref = load_learner(src).get_params()
    rng = random.Random(16)
    n = len(good[TENSORS])
    cases = (
        [(TENSORS, "flip", rng.randrange(n * 8)) for _ in range(60)]
        + [(TENSORS, "cut", rng.randrange(n)) for _ in range(20)]
        + [(META, "flip", rng.randrange(len(good[META]) * 8)) for _ in range(60)]
        + [(META, "cut", rng.randrange(len(good[META]))) for _ in range(10)]
    )
    loaded = 0
    for k, (name, how, at) in enumerate(cases):
        d = tmp_path / f"c{k}"
        d.mkdir()
        for f, data in good.items():
            (d / f).write_bytes(data)
        data = bytearray(good[name])
        if how == "flip":
            data[at >> 3] ^= 1 << (at & 7)
        else:
            data = data[:at]
        (d / name).write_bytes(bytes(data))
        try:
            back = load_learner(d)
        except CheckpointError:
            continue
        except Exception as exc:  # noqa: BLE001 - only CheckpointError may come out
            raise AssertionError(f"{name} {how} at {at}: {exc!r}") from exc
        assert name == META and how == "flip", (name, how, at)  # the arrays are checked: never read
        loaded += 1
        # a flip in the JSON that still parses (a digit, a name) may change a counter or a
        # setting, never the arrays
        assert all(np.array_equal(v, back.get_params()[key]) for key, v in ref.items())
    assert loaded < 30


def test_a_save_killed_at_any_step_leaves_a_checkpoint_that_loads(tmp_path, monkeypatch):
    """Issue 16, item 4: kill the writer after each of its file operations; what is left on disk
    loads as the checkpoint before or the new one, never as a mix and never not at all."""
    import os

    from fedmarl.agents import checkpoint as ck

    old, new = small_learner("matd3", seed=1), small_learner("matd3", seed=2)
    first = {k: v.copy() for k, v in old.get_params().items()}
    second = {k: v.copy() for k, v in new.get_params().items()}
    assert any(not np.array_equal(first[k], second[k]) for k in first)

    class Killed(BaseException):
        pass

    steps = 0
    while True:
        d = tmp_path / f"k{steps}"
        old.save(d)
        ops = {"n": 0}
        real_replace, real_unlink = os.replace, type(d).unlink

        def replace(a, b, _r=real_replace):
            ops["n"] += 1
            if ops["n"] > steps:
                raise Killed
            _r(a, b)

        def unlink(self, missing_ok=False, _u=real_unlink):
            ops["n"] += 1
            if ops["n"] > steps:
                raise Killed
            _u(self, missing_ok=missing_ok)

        monkeypatch.setattr(ck.os, "replace", replace)
        monkeypatch.setattr(type(d), "unlink", unlink)
        try:
            new.save(d)
            finished = True
        except Killed:
            finished = False
        finally:
            monkeypatch.undo()
        got = load_learner(d).get_params()
        same_old = all(np.array_equal(got[k], first[k]) for k in first)
        same_new = all(np.array_equal(got[k], second[k]) for k in second)
        assert same_old or same_new, f"killed after {steps} file operations: a mix"
        if finished:
            assert same_new and {p.name for p in d.iterdir() if not p.name.startswith(".")} == {TENSORS_NAME, META}
            break
        steps += 1
    assert steps >= 4  # the kill points covered: backup meta, backup arrays, new arrays, new meta, cleanup


TENSORS_NAME = "state.safetensors"

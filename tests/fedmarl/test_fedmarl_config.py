"""Run config: loading, --set coercion, errors that name the path, TOML round trips."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import config as C
from fedmarl.config import Config, ConfigError, build_dataclass, dump_toml, load_config, loads_config
from fedmarl.faults import PRESETS, Blackout, LinkOverride, Partition


def test_default_config():
    c = load_config()
    assert c == load_config(None) == load_config("default")
    assert c.scenario.name == "encircle_v0" and c.scenario.worlds == 16
    # Table 3's limits are the scenario's own; a collision does not end the episode and costs 200
    # per second of contact (docs/results/encircle.md, "The configs")
    assert c.scenario.params == {"n_defenders": 2, "n_intruders": 1, "collision_ends": False, "R_collision": 200.0}
    assert c.learner.algo == "matd3" and c.fed.enabled and c.fed.grouping == "team"
    assert c.learner.params == {
        "buffer_size": 500000,
        "learning_starts": 4000,
        "decision_interval": 4,
        "gamma_per_second": 0.9,
        "noise_sigma": 0.5,
        "twin_min_weight": 0.5,
    }
    assert c.run.episodes == 1500
    assert c.fed.params == ("actor",)
    assert c.transport.bus == "zenoh" and c.faults.team == PRESETS["perfect"]
    assert c.run.dir.as_posix() == "runs/default"


def _flat(config: Config) -> dict:
    import tomllib

    def walk(d, prefix=""):
        for k, v in d.items():
            yield from walk(v, f"{prefix}{k}.") if isinstance(v, dict) else [(prefix + k, v)]

    return dict(walk(tomllib.loads(dump_toml(config))))


def _differ(a: str, b: str) -> set[str]:
    fa, fb = _flat(load_config(a)), _flat(load_config(b))
    return {k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k)}


def test_the_default_run_is_a_shorter_table5_run_of_the_same_recipe():
    """docs/results/encircle.md ("The configs"): the default run is encircle_matd3_2v1 with its own name and
    budget; the four Table 5 configs differ in the algorithm and the team size only (MATD3's
    twin-critic target weight is part of its algorithm: MADDPG has no twins to weigh)."""
    assert _differ("default", "encircle_matd3_2v1") == {"run.name", "run.episodes"}
    for size in ("3v1", "2v1"):
        assert _differ(f"encircle_matd3_{size}", f"encircle_maddpg_{size}") == {
            "run.name",
            "learner.algo",
            "learner.twin_min_weight",
        }
    for algo in ("matd3", "maddpg"):
        assert _differ(f"encircle_{algo}_3v1", f"encircle_{algo}_2v1") == {"run.name", "scenario.n_defenders"}


def test_packaged_configs_all_load_and_round_trip():
    names = C.list_configs()
    assert "default" in names and len(names) >= 2
    described = C.shipped_configs()
    assert list(described) == names and described["default"].startswith("The default run")
    for name in names:
        c = load_config(name)
        assert loads_config(dump_toml(c)) == c


def test_file_path_and_missing_name(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('[run]\nname = "mine"\nseed = 5\n')
    c = load_config(str(p))
    assert c.run.name == "mine" and c.run.seed == 5 and c.scenario == C.ScenarioConfig()
    with pytest.raises(ConfigError, match="no packaged config named 'nope'"):
        load_config("nope")
    with pytest.raises(ConfigError, match="not found"):
        load_config(str(tmp_path / "absent.toml"))


def test_configs_are_frozen():
    c = load_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.run.seed = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "override,check",
    [
        ("run.seed=7", lambda c: c.run.seed == 7),
        ("run.name=007", lambda c: c.run.name == "007"),  # a str field keeps the text
        ("fed.quorum=0.5", lambda c: c.fed.quorum == 0.5),
        ("fed.deadline_ms=250", lambda c: c.fed.deadline_ms == 250.0 and isinstance(c.fed.deadline_ms, float)),
        ("fed.enabled=false", lambda c: c.fed.enabled is False),
        ("fed.params=actor,critic", lambda c: c.fed.params == ("actor", "critic")),
        ('fed.params=["actor"]', lambda c: c.fed.params == ("actor",)),
        ("fed.strategy=median", lambda c: c.fed.strategy == "median"),
        ("run.max_ticks=500", lambda c: c.run.max_ticks == 500),
        ("transport.connect=tcp/10.0.0.1:7447", lambda c: c.transport.connect == ("tcp/10.0.0.1:7447",)),
        ("scenario.n_defenders=5", lambda c: c.scenario.params["n_defenders"] == 5),
        ("learner.lr_actor=1e-4", lambda c: c.learner.params["lr_actor"] == 1e-4),
        ("learner.hidden=[64, 64]", lambda c: c.learner.params["hidden"] == [64, 64]),
        ("learner.noise=ou", lambda c: c.learner.params["noise"] == "ou"),  # not TOML: kept as a string
        ("faults.team=degraded", lambda c: c.faults.team == PRESETS["degraded"]),
        ("faults.team.latency_ms=80", lambda c: c.faults.team.latency_ms == 80.0 and c.faults.team.preset == "perfect"),
        (
            'fed.groups={defender = ["defender_0", "defender_1"]}',
            lambda c: c.fed.groups == {"defender": ("defender_0", "defender_1")},
        ),
    ],
)
def test_overrides_are_coerced(override, check):
    assert check(load_config(None, [override]))


def test_preset_then_knob_override():
    c = load_config(None, ["faults.team=contested", "faults.team.latency_ms=10"])
    assert c.faults.team.preset == "contested" and c.faults.team.latency_ms == 10.0
    assert c.faults.team.loss == "gilbert_elliott" and c.faults.team.ge_p == PRESETS["contested"].ge_p
    assert loads_config(dump_toml(c)) == c
    assert '[faults.team]\npreset = "contested"\nlatency_ms = 10.0' in dump_toml(c)


@pytest.mark.parametrize(
    "override,path,expect",
    [
        ("run.seed=abc", "run.seed", "expected integer"),
        ("run.seed=1.5", "run.seed", "expected integer"),
        ("run.sed=1", "run.sed", "did you mean 'seed'"),
        ("fed.enabled=yes", "fed.enabled", "boolean"),
        ("fed.strategy=krum", "fed.strategy", "one of 'fedavg'"),
        ("fed.quorum=0", "fed.quorum", "(0, 1]"),
        ("fed.params=[1, 2]", "fed.params[0]", "expected string"),
        ("transport.bus=carrier-pigeon", "transport.bus", "one of"),
        ("faults.team=jammed", "faults.team", "unknown preset 'jammed'"),
        ("faults.team.lossp=0.1", "faults.team.lossp", "did you mean 'loss_p'"),
        ("faults.radio=good", "faults.radio", "unknown key"),
        ("nope.x=1", "nope", "unknown key"),
        ("run.seed", "", "expected KEY=VALUE"),
        ("run.name=a/b", "run.name", "letters, digits"),
        ("scenario.worlds=0", "scenario.worlds", ">= 1"),
    ],
)
def test_errors_name_the_path(override, path, expect):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    assert e.value.path == path
    assert expect in str(e.value)


def test_errors_in_files_name_the_path():
    with pytest.raises(ConfigError, match=r"faults\.blackouts\[0\]\.windows\[0\]"):
        loads_config("[[faults.blackouts]]\nwindows = [[2.0, 1.0]]\n")
    with pytest.raises(ConfigError, match=r"faults\.links\[0\]\.latency_mz"):
        loads_config('[[faults.links]]\nsrc = "a"\nlatency_mz = 3\n')
    with pytest.raises(ConfigError, match=r"fed: expected a table"):
        loads_config("fed = 3\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        loads_config("[run\n")


@dataclass(frozen=True, kw_only=True)
class EncircleLike:
    """A scenario's own config class, as the coordinator validates [scenario] against it."""

    n_defenders: int = 3
    """Defenders."""
    arena_m: float = 100.0
    """Side of the arena."""
    policy: typing.Literal["apf", "random"] = "apf"
    """Intruder policy."""
    spawn: tuple[float, float] | None = None
    """Optional spawn point."""


def test_build_dataclass_validates_free_keys_with_their_path():
    c = load_config(None, ["scenario.n_defenders=4", "scenario.arena_m=50"])
    params = {k: v for k, v in c.scenario.params.items() if k in ("n_defenders", "arena_m")}
    sc = build_dataclass(EncircleLike, params, "scenario")
    assert sc == EncircleLike(n_defenders=4, arena_m=50.0)
    with pytest.raises(ConfigError) as e:
        build_dataclass(EncircleLike, {"n_defenderz": 3}, "scenario")
    assert e.value.path == "scenario.n_defenderz" and "did you mean 'n_defenders'" in str(e.value)
    with pytest.raises(ConfigError, match=r"scenario\.policy: expected one of 'apf', 'random'"):
        build_dataclass(EncircleLike, {"policy": "greedy"}, "scenario")
    with pytest.raises(ConfigError, match=r"scenario\.spawn"):
        build_dataclass(EncircleLike, {"spawn": [1.0]}, "scenario")
    assert build_dataclass(EncircleLike, {"spawn": [1, 2]}, "scenario").spawn == (1.0, 2.0)


def test_a_full_fault_table_round_trips():
    text = """
[faults.team]
preset = "degraded"
jitter_dist = "pareto"
blackout_windows = [[1.0, 2.5]]

[faults.fed]
latency_ms = 30
bandwidth_bytes_s = 1e6
queue_bytes = 1048576

[[faults.links]]
src = "defender_0"
dst = "*"
link_class = "team"
preset = "contested"
latency_ms = 400

[[faults.blackouts]]
nodes = ["defender_1"]
every_s = 10
duration_s = 1.5

[[faults.partitions]]
groups = [["defender_0", "defender_1"], ["defender_2", "coordinator"]]
start_s = 30
end_s = 45
"""
    c = loads_config(text)
    f = c.faults
    assert f.team.preset == "degraded" and f.team.jitter_dist == "pareto" and f.team.ge_p == PRESETS["degraded"].ge_p
    assert f.fed.preset == "perfect" and f.fed.queue_bytes == 1048576
    assert f.links == (
        LinkOverride(src="defender_0", link_class="team", preset="contested", knobs={"latency_ms": 400.0}),
    )
    assert f.blackouts == (Blackout(nodes=("defender_1",), every_s=10.0, duration_s=1.5),)
    assert f.partitions == (
        Partition(groups=(("defender_0", "defender_1"), ("defender_2", "coordinator")), start_s=30.0, end_s=45.0),
    )
    assert loads_config(dump_toml(c)) == c
    assert math.isinf(
        loads_config(dump_toml(loads_config("[[faults.partitions]]\ngroups=[['a'],['b']]\n")))
        .faults.partitions[0]
        .end_s
    )


def test_every_optional_field_defaults_to_none():
    """TOML has no null: an Optional field is written by leaving it out, so its default must be None."""

    def walk(cls):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if type(None) in typing.get_args(tp):
                assert f.default is None, f"{cls.__name__}.{f.name}"
            for a in (tp, *typing.get_args(tp)):
                if dataclasses.is_dataclass(a):
                    walk(a)

    walk(Config)


def test_every_field_has_a_docstring():
    import ast
    import inspect

    from fedmarl import config, faults

    for mod in (config, faults):
        tree = ast.parse(inspect.getsource(mod))
        for node in tree.body:
            if isinstance(node, ast.ClassDef) and node.name.endswith(
                ("Config", "Faults", "Override", "Blackout", "Partition")
            ):
                body = node.body
                for i, stmt in enumerate(body):
                    if isinstance(stmt, ast.AnnAssign):
                        nxt = body[i + 1] if i + 1 < len(body) else None
                        assert isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant), (
                            f"{node.name}.{stmt.target.id} has no docstring"
                        )


_names = st.from_regex(r"[A-Za-z0-9_.-]{1,12}", fullmatch=True)


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    worlds=st.integers(1, 64),
    name=_names,
    quorum=st.floats(0.01, 1.0),
    lat=st.floats(0, 500, allow_nan=False),
    preset=st.sampled_from(list(PRESETS)),
    params=st.lists(st.sampled_from(["actor", "critic", "target"]), min_size=1, max_size=3),
    free=st.dictionaries(
        st.from_regex(r"[a-z][a-z_]{0,8}", fullmatch=True).filter(lambda k: k not in ("name", "worlds", "params")),
        st.integers(-5, 5) | st.floats(-1, 1, allow_nan=False) | st.text(max_size=6) | st.booleans(),
        max_size=3,
    ),
)
def test_dump_then_load_gives_an_equal_config(seed, worlds, name, quorum, lat, preset, params, free):
    base = load_config()
    c = dataclasses.replace(
        base,
        scenario=dataclasses.replace(base.scenario, worlds=worlds, params=free),
        fed=dataclasses.replace(base.fed, quorum=quorum, params=tuple(params)),
        faults=dataclasses.replace(base.faults, team=dataclasses.replace(PRESETS[preset], latency_ms=lat)),
        run=dataclasses.replace(base.run, seed=seed, name=name),
    )
    assert loads_config(dump_toml(c)) == c

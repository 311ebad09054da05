"""The scenario contract (docs/internals.md §1): `World`, `Judgement`, `Scenario`.

A scenario is a set of pure functions over arrays, all vectorized over W worlds:
`reset`, `step_entities`, `judge`, `observe`, `global_state`, `scripted_policy`. The wrappers
(`fedmarl.sim.parallel.ScenarioParallelEnv`, `fedmarl.sim.vector.VecEnv`) and the distributed runtime are
all built from these, which is why they agree bit for bit.

Conventions every scenario keeps:

* `World.ent [W, E, D]` float64 is the truth; nothing mutates it (copy-on-write).
* `step_entities` is elementwise per entity row: no reduction across entities, so one entity
  stepped alone (k = 1, one process per UAV) gives the same bits as all stepped together.
* `World.active [W, E]` marks entities that are part of the swarm. An entity whose process
  died is marked inactive (`world.with_active(e, False)`): the wrappers stop stepping it,
  `judge` ignores it (no reward, no collision, not counted for capture) and `observe`
  zero-pads it, exactly as if it were out of sensing.
* `Scenario.alive(world) [W, E]` is the in-game life of an entity (a shot-down fighter);
  the ParallelEnv drops agents that are not alive from `agents`. Default: always alive.
* Discrete scenarios use `act_dim == 1`, the column holding the action index.
* A scenario whose reward has team-level terms that need the team's data link sets
  `Scenario.team_link_rewards`; its `judge` then takes `cut_off [W, E]` bool (True: the
  entity hears none of its team this tick) and withholds those terms there. The runtime
  decides the mask with its fault model (`fedmarl.agents.team_link`); the wrappers pass none (every
  link up), and no other scenario is ever given one.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from fedmarl.sim.kinematics import (  # noqa: F401  (re-exported: the contract names sim.core)
    OMEGA,
    PSI,
    UNICYCLE_DIM,
    UnicycleLimits,
    V,
    X,
    Y,
    step_unicycle,
)


@dataclass(frozen=True, eq=False)
class World:
    """The joint state of W worlds. Arrays are never mutated in place; build a new World.

    Attributes:
        ent: `[W, E, D]` float64, the true state row of every entity.
        t: `[W]` int64, tick within the episode (0 right after reset).
        static: per-world arrays that follow from the episode seed (first axis W).
        active: `[W, E]` bool, False for an entity that has left the swarm. Defaults to all True.
    """

    ent: np.ndarray
    t: np.ndarray
    static: dict[str, np.ndarray] = field(default_factory=dict)
    active: np.ndarray | None = None

    def __post_init__(self):
        # `cache` (and `all_active` when it is known) set here, not by the cached properties
        # below on first use: those take a lock, which costs more than a World on the tick path.
        d = self.__dict__
        d["cache"] = {}
        if self.active is None:
            object.__setattr__(self, "active", np.ones(self.ent.shape[:2], dtype=bool))
            d["all_active"] = True

    @functools.cached_property
    def all_active(self) -> bool:
        """True when every entity is active (lets scenarios skip the masking)."""
        return bool(self.active.all())

    @functools.cached_property
    def cache(self) -> dict:
        """Scratch space for quantities derived from this (immutable) World, e.g. pairwise
        geometry shared by judge, observe and the scripted policies of one tick."""
        return {}

    @property
    def num_worlds(self) -> int:
        return self.ent.shape[0]

    @property
    def num_entities(self) -> int:
        return self.ent.shape[1]

    def advanced(self, ent: np.ndarray) -> World:
        """The World one tick later with entity rows `ent` (same static part and activity)."""
        # Built without __init__ (this is on every tick's path); the fields are the same.
        nxt = object.__new__(World)
        nxt.__dict__.update(ent=ent, t=self.t + 1, static=self.static, active=self.active, cache={})
        if "all_active" in self.__dict__:  # activity is shared, so is the cached check
            nxt.__dict__["all_active"] = self.__dict__["all_active"]
        return nxt

    def replace(self, **changes) -> World:
        """A new World with some fields replaced (the others shared, being immutable)."""
        return dataclasses.replace(self, **changes)

    def with_active(self, e: int, flag: bool, worlds=None) -> World:
        """A new World where entity `e` is (in)active, in all worlds or in `worlds` only."""
        act = self.active.copy()
        if worlds is None:
            act[:, e] = flag
        else:
            act[np.asarray(worlds), e] = flag
        return self.replace(active=act)

    def take(self, worlds) -> World:
        """The sub-World of the worlds at indices `worlds` (in that order)."""
        w = np.asarray(worlds)
        return World(self.ent[w], self.t[w], {k: v[w] for k, v in self.static.items()}, self.active[w])

    def put(self, worlds, other: World) -> World:
        """A new World equal to this one except that worlds `worlds` come from `other`."""
        w = np.asarray(worlds)
        ent, t, act = self.ent.copy(), self.t.copy(), self.active.copy()
        ent[w], t[w], act[w] = other.ent, other.t, other.active
        static = {}
        for k, v in self.static.items():
            v = v.copy()
            v[w] = other.static[k]
            static[k] = v
        return World(ent, t, static, act)


class Judgement:
    """What the referee decides for one tick, from the joint true state.

    Attributes:
        world: the joint state after the referee (what every process continues from).
        rewards: `[W, E]` float64 reward of every entity for the tick (0 for non-agents).
        terminated: `[W]` bool, the episode ended by an event of the task.
        truncated: `[W]` bool, the episode hit its time limit without an event.
        outcome: per-episode columns (`Scenario.outcome_keys`), `[W]` float64, meaningful
            where `terminated | truncated`.
        info: per-entity facts (`Scenario.info_keys`), `[W, E]` float64.
        info_array: `[K, W, E]` float64 holding `info` stacked in `info_keys` order (the
            values of `info` may be views into it), or None when built from dicts alone.

    `Judgement(world, rewards, terminated, truncated, outcome, info, info_array=None)` takes
    arrays. `Judgement.from_lanes(...)` takes the lane values a scenario computed (`fedmarl.sim.lanes`)
    and builds the arrays only when one is read: the one-world ParallelEnv reads
    `one_world()` instead, which for one world needs no numpy at all.
    """

    __slots__ = ("world", "_rewards", "_terminated", "_truncated", "_outcome", "_info", "_info_array", "_lanes")

    def __init__(self, world, rewards, terminated, truncated, outcome, info, info_array=None):
        self.world, self._rewards, self._terminated, self._truncated = world, rewards, terminated, truncated
        self._outcome, self._info, self._info_array, self._lanes = outcome, info, info_array, None

    @classmethod
    def from_lanes(
        cls, world, L, rewards: list, terminated, truncated, outcome: list, info: list, outcome_keys, info_keys
    ) -> Judgement:
        """From lane values: `rewards` (E values), `terminated`, `truncated`, `outcome` (one value
        per outcome key), `info` (one list of E values per info key); bools read as 1.0 / 0.0."""
        j = cls.__new__(cls)
        j.world, j._lanes = world, (L, rewards, terminated, truncated, outcome, info, outcome_keys, info_keys)
        j._rewards = j._terminated = j._truncated = j._outcome = j._info = j._info_array = None
        return j

    def _pack(self) -> None:
        # One conversion for everything, in the lanes' own packing (same values as one by one).
        L, rew, term, trunc, outcome, info, okeys, ikeys = self._lanes
        E, K = len(rew), len(info)
        flat = list(rew)
        flat += [term, trunc]
        flat += outcome
        for row in info:
            flat += row
        arr = L.pack(flat)  # [W, E + 2 + O + K*E]
        o = E + 2 + len(outcome)
        self._rewards = arr[:, :E]
        self._terminated, self._truncated = arr[:, E] > 0.5, arr[:, E + 1] > 0.5
        self._outcome = dict(zip(okeys, arr[:, E + 2 : o].T))
        self._info_array = arr[:, o:].reshape(-1, K, E).transpose(1, 0, 2)  # [K, W, E]
        self._info = dict(zip(ikeys, self._info_array))

    def _get(self, name: str):
        if getattr(self, name) is None and self._lanes is not None:
            self._pack()
        return getattr(self, name)

    rewards = property(lambda self: self._get("_rewards"))
    terminated = property(lambda self: self._get("_terminated"))
    truncated = property(lambda self: self._get("_truncated"))
    outcome = property(lambda self: self._get("_outcome"))
    info_array = property(lambda self: self._get("_info_array"))

    @property
    def info(self) -> dict[str, np.ndarray]:
        return self._get("_info")

    def one_world(self, info_keys) -> tuple[list, bool, bool, list]:
        """World 0 as Python values: `(rewards [E], terminated, truncated, info rows [E][K])`,
        every number a float (the same values the arrays hold)."""
        lanes = self._lanes
        if lanes is not None and lanes[0].kind == "scalar" and self._rewards is None:
            _, rew, term, trunc, _, info, _, _ = lanes
            return list(map(float, rew)), bool(term), bool(trunc), [list(map(float, r)) for r in zip(*info)]
        if self.info_array is not None:
            rows = self.info_array[:, 0].T.tolist()
        else:
            rows = np.stack([self.info[k][0] for k in info_keys], axis=1).tolist()
        return self.rewards[0].tolist(), bool(self.terminated[0]), bool(self.truncated[0]), rows

    def __repr__(self) -> str:
        return f"Judgement(rewards={self.rewards!r}, terminated={self.terminated!r}, truncated={self.truncated!r})"


def success_outcome(outcome) -> float:
    """The ``success`` outcome of one episode row as 0.0 / 1.0 (missing or empty: 0): what
    :meth:`Scenario.episode_success` reads unless a scenario says otherwise."""
    v = outcome.get("success")
    return 0.0 if v in (None, "") else float(v)


class Scenario:
    """Base class of a scenario; subclasses fill the attributes and the pure functions.

    Subclasses set, in `__init__`: `entities`, `teams`, `learning`, `entity_dim`, `act_dim`,
    `dt`, `max_steps`, `outcome_keys`, `info_keys`, and the cached spaces `_obs_spaces`,
    `_act_spaces` (one per entity, shared objects for entities of one team) and
    `state_space`.
    """

    name: ClassVar[str] = "scenario"
    config_cls: ClassVar[type] = object

    entities: list[str]
    teams: list[str]
    learning: list[int]
    entity_dim: int
    act_dim: int
    dt: float
    max_steps: int
    outcome_keys: list[str]
    info_keys: list[str]
    episode_peak_keys: tuple[str, ...] = ()
    """Outcome keys an episode reports as their largest value over its ticks instead of the
    last tick's: an event that does not end the episode (e.g. encircle's non-terminal
    collision) is then "it happened at some tick"."""

    def __init__(self, config):
        if not isinstance(config, self.config_cls):
            raise TypeError(f"{type(self).__name__} needs a {self.config_cls.__name__}, got {type(config).__name__}")
        self.config = config

    def episode_success(self, outcome) -> float:
        """1.0 for an episode this scenario counts as a success, from one ``episodes.csv`` row or
        outcome map (numbers, or their text as read back from the CSV; missing or empty: 0).
        The default reads the ``success`` outcome; a scenario without one says what wins."""
        return success_outcome(outcome)

    # -- derived, generic -----------------------------------------------------------------
    @property
    def n_entities(self) -> int:
        return len(self.entities)

    @property
    def agents(self) -> list[str]:
        """Names of the entities that are agents (driven from outside) in this config."""
        return [self.entities[e] for e in self.learning]

    @property
    def scripted(self) -> list[int]:
        """Entity indices driven by `scripted_policy`."""
        return [e for e in range(self.n_entities) if e not in self.learning]

    @property
    def obs_dim(self) -> int:
        """Widest observation over the agents (the vectorized core zero-pads narrower ones)."""
        return max(self.observation_space(e).shape[0] for e in range(self.n_entities))

    @property
    def state_dim(self) -> int:
        return self.state_space.shape[0]

    def entity_index(self, name: str) -> int:
        try:
            return self.entities.index(name)
        except ValueError:
            raise KeyError(f"no entity {name!r} in {self.name}; entities are {self.entities}") from None

    def observation_space(self, e: int):
        """The observation space of entity `e` (the same object on every call)."""
        return self._obs_spaces[e]

    def action_space(self, e: int):
        """The action space of entity `e` (the same object on every call)."""
        return self._act_spaces[e]

    mortal: ClassVar[bool] = False
    """True for scenarios where entities die (they override `alive`); wrappers skip it otherwise."""

    def alive(self, world: World) -> np.ndarray:
        """`[W, E]` bool, in-game life; scenarios where entities die override this."""
        return np.ones(world.ent.shape[:2], dtype=bool)

    def owned_rows(self, e: int) -> np.ndarray:
        """Entity rows stepped and published by the process of agent e (its own row; a
        scenario with missiles adds the shooter's missile slots)."""
        return np.array([e])

    @property
    def process_entities(self) -> list[int]:
        """Entities that are processes (UAVs) in the distributed runtime: every entity, unless a
        scenario sets a list (dogfight_v0: its fighters, whose processes own the missiles)."""
        own = self.__dict__.get("_process_entities")
        return list(range(len(self.entities))) if own is None else list(own)

    @process_entities.setter
    def process_entities(self, entities) -> None:
        self._process_entities = [int(e) for e in entities]

    # -- the pure functions -----------------------------------------------------------------
    def reset(self, seed: int, worlds, episodes) -> World:
        raise NotImplementedError

    def step_entities(self, ent: np.ndarray, idx, actions: np.ndarray, world: World) -> np.ndarray:
        raise NotImplementedError

    team_link_rewards: bool = False
    """True when `judge` takes `cut_off=` (team-level reward terms that a fighter cut off from its
    team's data link does not get: dogfight_v0's focus fire, target share and spread). The
    runtime computes the mask, and passes it, only to such a scenario."""

    def judge(self, prev: World, now: World, actions: np.ndarray, cut_off: np.ndarray | None = None) -> Judgement:
        """The referee on the joint truth. `cut_off [W, E]` bool, only for a scenario with
        `team_link_rewards` (None: every link up, what the ParallelEnv and `make_vec` use)."""
        raise NotImplementedError

    def observe(self, view: World, e: int, age: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def observe_many(self, view: World, es, age: np.ndarray | None = None) -> np.ndarray:
        """`[W, k, obs_dim_e]` for entities `es` of one observation space, each from `view`.

        Each row equals `observe(view, e, age)` bit for bit; scenarios override this with a
        batched version for speed (all es see the same view, as in one process).
        """
        return np.stack([self.observe(view, e, age) for e in es], axis=1)

    def global_state(self, world: World, ego: int | None = None) -> np.ndarray:
        raise NotImplementedError

    def scripted_policy(self, view: World, e: int, rng: np.random.Generator | None = None) -> np.ndarray:
        raise NotImplementedError

    def one_world_stepper(self, groups):
        """Optional fast path of the one-world ParallelEnv, or None (the default: none).

        `groups` are the entity indices of the agents, one tuple per observation space, in the
        env's order. The stepper's `observe(world)` returns one `[k, obs_dim]` float32 array
        per group and `step(world, full)` runs the scripted policies and the tick under `full
        [1, E, act_dim]` float32 (agents' rows filled) and returns `(now, obs_groups, rewards
        [E], terminated, truncated, info_rows [E][K])`: exactly what `scripted_policy`, `tick`,
        `observe_many` and `Judgement.one_world` give, bit for bit. The env uses it only while
        every entity is active and every agent is live.
        """
        return None

    # -- the reference tick ---------------------------------------------------------------
    def joint_actions(self, world: World, agent_idx, agent_actions: np.ndarray) -> np.ndarray:
        """`[W, E, act_dim]` float32: the agents' actions, scripted entities' from the truth."""
        full = np.zeros((world.ent.shape[0], self.n_entities, self.act_dim), dtype=np.float32)
        full[:, agent_idx] = agent_actions
        for e in self.scripted:
            full[:, e] = self.scripted_policy(world, e, None)
        return full

    def tick(self, world: World, actions: np.ndarray) -> Judgement:
        """Step every active entity of `world` under `actions [W, E, act_dim]`, then judge.

        This is what one process does for all rows; the runtime does the same split over
        processes (each `step_entities` on its own rows), so the results are identical.
        """
        ent = self.step_entities(world.ent, self._all_idx, actions, world)
        if not world.all_active:
            ent = np.where(world.active[..., None], ent, world.ent)  # nobody steps a departed UAV
        return self.judge(world, world.advanced(ent), actions)

    @functools.cached_property
    def _all_idx(self) -> np.ndarray:
        """`arange(E)`, one object (scenarios test `idx is self._all_idx` for "every row")."""
        return np.arange(self.n_entities)

    # -- inspection and drawing -----------------------------------------------------------
    def snapshot(self, world: World, w: int = 0) -> dict[str, np.ndarray]:
        """Every entity of world `w` now, as numpy arrays (rows start with x, y, v, psi, omega)."""
        row = world.ent[w]
        snap = {
            "name": np.array(self.entities),
            "team": np.array(self.teams),
            "pos": row[:, [X, Y]].copy(),
            "speed": row[:, V].copy(),
            "heading": row[:, PSI].copy(),
            "omega": row[:, OMEGA].copy(),
            "active": world.active[w].copy(),
            "alive": self.alive(world)[w].copy(),
            "t": np.array(world.t[w]),
        }
        snap.update(self.render_info(world, w))
        return snap

    def render_info(self, world: World, w: int) -> dict[str, np.ndarray]:
        """Extra drawing facts for world `w`: `arena [4]` (xmin, ymin, xmax, ymax), `circles`
        `[n, 3]` (x, y, r) with `circle_kind [n]` strings. Default: nothing."""
        return {}


# -- config helpers --------------------------------------------------------------------------


def check_fields(cfg) -> None:
    """Check every field of a config dataclass against its annotation (int, float, bool, str).

    Ints are accepted for float fields and converted; bools are never accepted as numbers.
    Raises ValueError naming the field.
    """
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        want, val = hints[f.name], getattr(cfg, f.name)
        if want is bool:
            ok = isinstance(val, (bool, np.bool_))
        elif want is int:
            ok = isinstance(val, (int, np.integer)) and not isinstance(val, (bool, np.bool_))
        elif want is float:
            ok = isinstance(val, (int, float, np.integer, np.floating)) and not isinstance(val, (bool, np.bool_))
            if ok:
                object.__setattr__(cfg, f.name, float(val))
                ok = np.isfinite(float(val))
        elif want is str:
            ok = isinstance(val, str)
        else:
            ok = True
        if not ok:
            raise ValueError(
                f"{type(cfg).__name__}.{f.name}: expected a finite {getattr(want, '__name__', want)}, got {val!r}"
            )


def require(cond: bool, cfg, name: str, why: str) -> None:
    """Raise ValueError naming field `name` of `cfg` unless `cond`."""
    if not cond:
        raise ValueError(f"{type(cfg).__name__}.{name}={getattr(cfg, name)!r}: {why}")


def field_docs(cls) -> dict[str, str]:
    """The docstring written under each field of a dataclass, `{field: doc}` (for help texts)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def make_config(config_cls, kwargs: dict[str, Any]):
    """Build `config_cls(**kwargs)`, with a TypeError naming any unknown keyword."""
    names = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise TypeError(
            f"unknown keyword(s) {', '.join(map(repr, unknown))} for {config_cls.__name__}; valid: {', '.join(sorted(names))}"
        )
    return config_cls(**kwargs)

"""A PettingZoo `ParallelEnv` over any `Scenario`: one world, all rows in this process.

Seeding: `reset(seed=s)` starts episode 0 of world `world_index` (default 0) of run seed
`s`; each later `reset()` without a seed starts the next episode number (1, 2, ...), which is
exactly what the vectorized core's auto-reset does for that world. `reset()` with no seed
ever given draws a fresh run seed from the OS.

Scripted entities (the APF intruder) act from the truth before each tick; agents that are
not alive or not active are dropped from `agents`.

A scenario may offer a one-world fast path (`Scenario.one_world_stepper`, e.g.
`fedmarl.sim.scenarios.encircle_one`): the same tick in plain Python, bit for bit. It is used while
every entity is active and every agent live; otherwise the pure functions run as they are.
"""

from __future__ import annotations

import numpy as np
from fedmarl.sim.core import Scenario, World
from fedmarl.sim.render import render_frame, team_pairs
from gymnasium import logger
from pettingzoo import ParallelEnv


class ScenarioParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv of `scenario`; see the scenario module for its card."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "is_parallelizable": True}

    def __init__(self, scenario: Scenario, render_mode: str | None = None, world_index: int = 0):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        if isinstance(world_index, bool) or not isinstance(world_index, (int, np.integer)) or world_index < 0:
            raise ValueError(f"world_index={world_index!r}: expected an int >= 0")
        self.core = scenario
        self.metadata = {**type(self).metadata, "name": scenario.name}
        self.render_mode = render_mode
        self.world_index = int(world_index)
        self.possible_agents = list(scenario.agents)
        self.agents: list[str] = []
        self._ent = {a: scenario.entity_index(a) for a in self.possible_agents}
        self._all_pos = [self._ent[a] for a in self.possible_agents]
        self._first_rows = self._all_pos == list(range(len(self._all_pos)))
        self.observation_spaces = {a: scenario.observation_space(e) for a, e in self._ent.items()}
        self.action_spaces = {a: scenario.action_space(e) for a, e in self._ent.items()}
        self.state_space = scenario.state_space
        self._scripted = scenario.scripted
        self._info_keys = list(scenario.info_keys)
        self._inactive: set[int] = set()
        # Agents that share an observation space are observed in one batched call.
        groups: dict[int, list[str]] = {}
        for a in self.possible_agents:
            groups.setdefault(id(self.observation_spaces[a]), []).append(a)
        self._groups = [(g, tuple(self._ent[a] for a in g)) for g in groups.values()]
        # The scenario's one-world fast path, if it has one (used while everyone takes part).
        self._fast = scenario.one_world_stepper([idx for _, idx in self._groups])
        self._seed: int | None = None
        self._episode = -1
        self.world: World | None = None
        self._history: list[dict] = []
        self._act_buf = np.zeros((1, scenario.n_entities, scenario.act_dim), dtype=np.float32)

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # -- episode ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seed, self._episode = int(seed), 0
        elif self._seed is None:
            self._seed, self._episode = int(np.random.SeedSequence().entropy), 0
        else:
            self._episode += 1
        world = self.core.reset(self._seed, [self.world_index], [self._episode])
        for e in self._inactive:
            world = world.with_active(e, False)
        self.world = world
        self.agents = self._live(self.possible_agents)
        zeros = dict.fromkeys(self._info_keys, 0.0)
        infos = {a: dict(zeros) for a in self.agents}
        self._history = [self.core.snapshot(world, 0)] if self.render_mode else []
        return self._observe(self.agents), infos

    def step(self, actions: dict):
        agents = self.agents
        if not agents:
            raise RuntimeError("step() with no live agents: the episode is over, call reset()")
        core, world, ent = self.core, self.world, self._ent
        full = self._act_buf.copy()
        try:
            for a in agents:
                full[0, ent[a]] = actions[a]
        except KeyError:
            raise ValueError(f"no action for live agent {a!r}") from None
        # One reduction finds any NaN (the sum is NaN); only then look closer (inf - inf).
        total = np.add.reduce(full, axis=None)
        if total != total and np.isnan(full).any():
            bad = [a for a in agents if np.isnan(full[0, ent[a]]).any()]
            raise ValueError(f"NaN in the action of {', '.join(bad)}")
        keys = self._info_keys
        if self._fast is not None and world.all_active and len(agents) == len(self._all_pos):
            now, obs_groups, rew, term_w, trunc_w, info_rows = self._fast.step(world, full)
            self.world = now
            obs = {}
            for (group, _), arr in zip(self._groups, obs_groups):
                obs.update(zip(group, arr))
        else:
            for e in self._scripted:
                full[:, e] = core.scripted_policy(world, e, None)
            j = core.tick(world, full)
            self.world = now = j.world
            obs = self._observe(agents)
            rew, term_w, trunc_w, info_rows = j.one_world(keys)
        # Entity index of each live agent (all of them, in order, on almost every step).
        idx = self._all_pos if len(agents) == len(self._all_pos) else [ent[a] for a in agents]
        if idx is self._all_pos and self._first_rows:  # agents are entities 0, 1, ...: rows in order
            rewards = dict(zip(agents, rew))
            infos = {a: dict(zip(keys, r)) for a, r in zip(agents, info_rows)}
        else:
            rewards = dict(zip(agents, [rew[e] for e in idx]))
            infos = {a: dict(zip(keys, info_rows[e])) for a, e in zip(agents, idx)}
        truncs = dict.fromkeys(agents, trunc_w)
        if core.mortal or not now.all_active:
            gone = (~(core.alive(now)[0] & now.active[0])).tolist()
            terms = {a: term_w or gone[e] for a, e in zip(agents, idx)}
            self.agents = [] if (term_w or trunc_w) else [a for a in agents if not terms[a]]
        else:
            terms = dict.fromkeys(agents, term_w)
            self.agents = [] if (term_w or trunc_w) else list(agents)
        if self.render_mode:
            self._history.append(core.snapshot(now, 0))
        return obs, rewards, terms, truncs, infos

    def _live(self, names):
        ok = self.core.alive(self.world)[0] & self.world.active[0]
        return [a for a in names if ok[self._ent[a]]]

    def _observe(self, names) -> dict:
        obs = {}
        everyone = len(names) == len(self.possible_agents)
        if self._fast is not None and everyone and self.world.all_active:
            for (group, _), arr in zip(self._groups, self._fast.observe(self.world)):
                obs.update(zip(group, arr))
            return obs
        want = None if everyone else set(names)
        for group, idx in self._groups:
            if not everyone:
                sel = [i for i, a in enumerate(group) if a in want]
                if not sel:
                    continue
                group, idx = [group[i] for i in sel], tuple(idx[i] for i in sel)
            obs.update(zip(group, self.core.observe_many(self.world, idx)[0]))
        return obs

    # -- extras ---------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """The global state `[state_dim]` float32 for centralized critics (entity order)."""
        return self.core.global_state(self.world, None)[0]

    def snapshot(self) -> dict[str, np.ndarray]:
        """Every entity now: `pos [E, 2]`, `speed`, `heading`, `omega`, `team`, `name`, ..."""
        return self.core.snapshot(self.world, 0)

    def set_active(self, name: str, flag: bool) -> None:
        """Mark entity `name` as having left (False) or rejoined (True) the swarm.

        Inactive entities are not stepped, are ignored by the referee and are zero-padded in
        others' observations; the mark holds across resets. A departed agent leaves `agents`
        at once; a returning one comes back at the next reset.
        """
        e = self.core.entity_index(name)
        (self._inactive.discard if flag else self._inactive.add)(e)
        if self.world is not None:
            self.world = self.world.with_active(e, flag)
            if not flag:
                self.agents = [a for a in self.agents if a != name]

    def render(self):
        if self.render_mode is None:
            logger.warn("render() without render_mode: make the env with render_mode='rgb_array'")
            return None
        # This env's links are perfect: every team link delivers each tick's state at once.
        links = [(s, d, "delivered") for s, d in team_pairs(self.core)]
        t = int(self._history[-1].get("t", len(self._history) - 1))
        return render_frame(self._history, links=links, caption=f"episode {self._episode} · t {t * self.core.dt:.1f} s")

    def close(self):
        self._history = []

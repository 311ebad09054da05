"""The vectorized core: W independent worlds of any `Scenario`, stepped as arrays.

`reset(seed)` starts world w at episode 0; a world whose episode ends is reset on its own,
in the same `step`, with the next episode number, so world w's k-th episode depends only
on (seed, w, k) and equals `fedmarl.sim.make(name, world_index=w)` after k resets without a seed.

`step(actions [W, n_agents, act_dim])` returns `(obs [W, n_agents, obs_dim] float32,
rewards [W, n_agents] float64, terminated [W], truncated [W], infos)` where `infos` holds

* `"agent"`: `{key: [W, n_agents] float64}`, the scenario's per-agent info;
* `"outcome"`: `{key: [W] float64}`, the episode outcome, meaningful where `"done"`;
* `"done"`: `[W]` bool, `terminated | truncated`;
* `"episode"`: `[W]` int64, the episode number each world was in during this step;
* `"final_obs"`: `[W, n_agents, obs_dim]`, the observation of the state the step reached,
  before auto-reset (bootstrap from it for truncated worlds). It is `obs` itself when no
  world ended.

Agents with narrower observations than `obs_dim` are zero-padded on the right. A scenario
with no agents (all entities scripted) runs too: `n_agents == obs_dim == 0`, observations
`[W, 0, 0]`, actions `[W, 0, act_dim]` (e.g. `np.zeros((W, 0, venv.act_dim))`), rewards `[W, 0]`;
terminations, truncations and the outcome are as usual.
"""

from __future__ import annotations

import numpy as np
from fedmarl.sim.core import Scenario, World
from gymnasium import spaces


class VecEnv:
    """W worlds of one scenario in one process; agents are `scenario.agents`."""

    def __init__(self, scenario: Scenario, num_worlds: int):
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, (int, np.integer)) or num_worlds < 1:
            raise ValueError(f"num_worlds={num_worlds!r}: expected an int >= 1")
        self.core = scenario
        self.num_worlds = int(num_worlds)
        self.agents = list(scenario.agents)
        self.n_agents = len(self.agents)
        self._agent_idx = np.array(scenario.learning, dtype=np.intp)
        # No agents (every entity scripted, e.g. dogfight_v0 with blue_agents=False): the worlds
        # still run, for baselines and evaluation; observations are [W, 0, 0], actions [W, 0, act_dim].
        self.obs_dim = max((scenario.observation_space(e).shape[0] for e in scenario.learning), default=0)
        self.act_dim = scenario.act_dim
        self.state_dim = scenario.state_dim
        self.single_observation_space = spaces.Box(-1.0, 1.0, (self.obs_dim,), np.float32)
        # With no agent, entity 0's space: every entity of a scenario shares act_dim.
        self.single_action_space = scenario.action_space(int(self._agent_idx[0]) if self.n_agents else 0)
        groups: dict[int, list[int]] = {}
        for pos, e in enumerate(scenario.learning):
            groups.setdefault(id(scenario.observation_space(e)), []).append(pos)
        self._groups = [
            (np.array(p), self._agent_idx[p], scenario.observation_space(int(self._agent_idx[p[0]])).shape[0])
            for p in groups.values()
        ]
        self._scripted = scenario.scripted
        self._inactive: set[int] = set()
        self._seed: int | None = None
        self.episodes = np.zeros(self.num_worlds, dtype=np.int64)
        self.world: World | None = None

    # -- episodes ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start episode 0 of every world; returns `[W, n_agents, obs_dim]` float32."""
        self._seed = int(np.random.SeedSequence().entropy) if seed is None else int(seed)
        self.episodes = np.zeros(self.num_worlds, dtype=np.int64)
        self.world = self._fresh(np.arange(self.num_worlds))
        return self._observe(self.world)

    def step(self, actions):
        if self.world is None:
            raise RuntimeError("step() before reset()")
        acts = np.asarray(actions, dtype=np.float32)
        want = (self.num_worlds, self.n_agents, self.act_dim)
        if acts.shape != want:
            raise ValueError(f"actions have shape {acts.shape}, expected {want}")
        if np.isnan(acts).any():
            raise ValueError("NaN in actions")
        core, world = self.core, self.world
        full = np.zeros((self.num_worlds, core.n_entities, self.act_dim), dtype=np.float32)
        full[:, self._agent_idx] = acts
        for e in self._scripted:
            full[:, e] = core.scripted_policy(world, e, None)
        j = core.tick(world, full)
        now = j.world
        obs = self._observe(now)
        done = j.terminated | j.truncated
        infos = {
            "agent": {k: v[:, self._agent_idx] for k, v in j.info.items()},
            "outcome": j.outcome,
            "done": done,
            "episode": self.episodes.copy(),
            "final_obs": obs,
        }
        if done.any():
            idx = np.flatnonzero(done)
            self.episodes[idx] += 1
            fresh = self._fresh(idx)
            now = now.put(idx, fresh)
            obs = obs.copy()
            obs[idx] = self._observe(fresh)
        self.world = now
        return obs, j.rewards[:, self._agent_idx], j.terminated, j.truncated, infos

    def _fresh(self, idx: np.ndarray) -> World:
        w = self.core.reset(self._seed, idx, self.episodes[idx])
        for e in self._inactive:
            w = w.with_active(e, False)
        return w

    def _observe(self, world: World) -> np.ndarray:
        out = np.zeros((world.ent.shape[0], self.n_agents, self.obs_dim), dtype=np.float32)
        for pos, ents, dim in self._groups:
            out[:, pos, :dim] = self.core.observe_many(world, ents)
        return out

    # -- extras ---------------------------------------------------------------------------
    def state(self, ego: int | None = None) -> np.ndarray:
        """`[W, state_dim]` float32 global state, entity `ego` first (None: entity order)."""
        return self.core.global_state(self.world, ego)

    def snapshot(self, w: int = 0) -> dict[str, np.ndarray]:
        return self.core.snapshot(self.world, w)

    def set_active(self, name: str, flag: bool) -> None:
        """Mark entity `name` (in)active in every world, now and after every reset."""
        e = self.core.entity_index(name)
        (self._inactive.discard if flag else self._inactive.add)(e)
        if self.world is not None:
            self.world = self.world.with_active(e, flag)

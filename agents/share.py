"""Work that the in-process agents of ``fedmarl debug`` share: done once per tick, not once per UAV.

In ``fedmarl run`` every UAV process referees the joint truth, resets the worlds that ended
and observes on its own: identical inputs, identical code, identical results (docs/internals.md,
§1). In ``debug`` the same agents sit side by side in one interpreter and would repeat that
work once per UAV. A :class:`TickShare`, handed to them by ``fedmarl.coordinator.debug.drive``,
memoizes those pure functions. A result is reused only for inputs that are the same bytes as
the ones it was computed from, so every agent gets exactly what it would have computed itself
(and ``run`` and ``debug`` keep writing the same rows); anything else is computed as before.

Shared, per tick:

* the referee's :class:`fedmarl.sim.core.Judgement` (``judge``) and the resets of ended worlds
  (``reset_put``): every agent then holds the same ``World`` objects, so the geometry a scenario
  caches on a World (``World.cache``) serves them all;
* the observations (``observe``): when an agent observes a World the share itself produced
  (its view is the truth, as with perfect links), ``observe_many`` runs once for every
  in-process entity of that observation space; likewise the critics' global states
  (``global_state``) where the scenario has a ``global_state_many``;
* the forward pass of a learner several agents feed (``learner.shared``): one batched pass for
  all of them (``forward``), when this machine's kernels give every row the same bits as the
  per-agent passes (checked once per shape, :func:`rows_exact`). Each agent's exploration is
  still drawn by the learner itself, in the agents' usual order;
* the agents' own dynamics (``step_own``): each agent's request is held until the first of
  them is read (the next tick's state messages), then every in-process agent's rows on the
  same judged World are stepped by one ``step_entities`` call, where that gives each agent the
  bits of its own call (checked on the first batches of each layout, :class:`_OwnSteps`).

Same bytes is not same layout: a shared observation is a row of one row-major stack, where the
scenario's own ``observe`` may return another layout (encircle_v0's is column-major). Whatever
consumes it must depend on the values only; the actors do (``fedmarl.agents.policy.canonical``: at 2-3
rows a transposed input took another matmul kernel, other bits, and debug left run's rows).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fedmarl.agents.stepper import step_rows


def _eq(a, b) -> bool:
    """Same array bytes (and shape and dtype); identity first."""
    if a is b:
        return True
    if a is None or b is None:
        return False
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def same_world(a, b) -> bool:
    """``a`` and ``b`` hold the same World bytes (truth, ticks, activity, static part)."""
    if a is b:
        return True
    if a is None or b is None:
        return False
    if not (_eq(a.ent, b.ent) and _eq(a.t, b.t) and _eq(a.active, b.active)):
        return False
    sa, sb = a.static, b.static
    if sa is sb:
        return True
    return sa.keys() == sb.keys() and all(_eq(np.asarray(sa[k]), np.asarray(sb[k])) for k in sa)


def rows_exact(net, rows: int, blocks: int, obs_dim: int, trials: int = 32) -> bool:
    """Whether one pass of ``net`` over ``blocks`` stacked blocks of ``rows`` rows gives each
    block the bits a pass over that block alone gives.

    It depends on the shapes only (the BLAS kernel a batch size gets), not on the values:
    here (MKL, AVX2) batches of a multiple of 8 rows agree, others do not. A mismatch shows in
    most random trials, so ``trials`` of them all agreeing means the kernels agree.
    """
    import torch  # lazy: torch, which a swarm without learners never loads

    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for _ in range(trials):
            x = torch.rand((rows * blocks, obs_dim), generator=g) * 2.0 - 1.0
            full = net(x)
            parts = torch.cat([net(x[k * rows : (k + 1) * rows].clone()) for k in range(blocks)])
            if full.shape != parts.shape or full.numpy().tobytes() != parts.numpy().tobytes():
                return False
    return True


def _param_version(params) -> tuple:
    """Changes whenever one of ``params`` is written in place (optimizer step, target copy,
    ``set_params``): torch counts every in-place write of a tensor."""
    return tuple([p._version for p in params])


class _Precomputed:
    """Stands in for ``learner.policy`` during one ``act`` call: the batched pass already holds
    this agent's rows, returned for exactly this input; any other input goes to the policy."""

    def __init__(self, real, x: np.ndarray, out):
        self._real, self._x, self._out = real, x, out

    def __getattr__(self, name):
        return getattr(self._real, name)

    def output_tensor(self, x):
        if tuple(x.shape) == self._x.shape and x.numpy().tobytes() == self._x.tobytes():
            return self._out
        return self._real.output_tensor(x)

    def act_tensor(self, x):
        return self._real.mode(self.output_tensor(x))

    def sample_tensor(self, x, gen):
        return self._real.draw(self.output_tensor(x), gen)


class _ObsEntry:
    __slots__ = ("world", "age", "sc", "stack", "rows", "pos", "forward")

    def __init__(self, world, age, sc, stack, es):
        self.world, self.age, self.sc = world, age, sc
        self.stack = stack  # [k, W, obs_dim] contiguous, one block per entity of es
        self.rows = [stack[k] for k in range(len(es))]  # the arrays handed out (identity marks them)
        self.pos = {e: k for k, e in enumerate(es)}
        self.forward: dict[int, tuple] = {}  # id(learner) -> (param version, output, members)


class _OwnSteps:
    """The own-dynamics requests of the in-process agents on one World, stepped in one call.

    ``step_entities`` works row by row, so stepping the rows of several processes at once gives
    each the values of its own call; whether it gives the same *bits* depends on the loops numpy
    picks for the shapes (a one-row view can count as contiguous where a wider one does not).
    So the first ``CHECKS`` batches of each layout are also stepped request by request and
    compared; one difference and that layout is stepped request by request from then on.
    """

    CHECKS = 16

    def __init__(self, share, sc, world):
        self.share, self.sc, self.world = share, sc, world
        self.requests: list[tuple[np.ndarray, np.ndarray]] = []  # (rows, action [W, A]) per request
        self.out: list[np.ndarray] = []  # the stepped entity table of each request computed so far

    def add(self, rows: np.ndarray, act: np.ndarray):
        k = len(self.requests)
        self.requests.append((rows, np.array(act, copy=True)))  # the caller's array may change
        return lambda: self.result(k)

    def _alone(self, rows, act) -> np.ndarray:
        return step_rows(self.sc, self.world, rows, act)

    def result(self, k: int) -> np.ndarray:
        if k >= len(self.out):
            self._step(self.requests[len(self.out) :])
        return self.out[k]

    def _step(self, todo) -> None:
        w = self.world
        layout = (id(self.sc), w.ent.shape, tuple(tuple(r.tolist()) for r, _ in todo))
        left = self.share._step_checks.get(layout, self.CHECKS)
        if len(todo) == 1 or left is False:
            stepped = [self._alone(r, a) for r, a in todo]
        else:
            idx = np.concatenate([r for r, _ in todo])
            acts = np.concatenate([np.repeat(a[:, None, :], len(r), axis=1) for r, a in todo], axis=1)
            joint = self.sc.step_entities(w.ent[:, idx], idx, acts, w)
            cuts = np.cumsum([len(r) for r, _ in todo])[:-1]
            stepped = np.split(joint, cuts, axis=1)
            if left:  # still checking this layout against each request's own call
                alone = [self._alone(r, a) for r, a in todo]
                same = all(x.tobytes() == y.tobytes() for x, y in zip(stepped, alone))
                self.share._step_checks[layout] = left - 1 if same else False
                stepped = alone
            else:
                self.share.hits["own"] += len(todo) - 1  # calls saved
        for (rows, _), part in zip(todo, stepped):
            ent = w.ent.copy()
            ent[:, rows] = part
            self.out.append(ent)


class TickShare:
    """Memo of one debug swarm's per-tick pure functions (see the module docstring).

    Args:
        agents: the in-process ``UavAgent`` objects (others are ignored).
    """

    KEEP = 6  # observation entries kept: the worlds of this tick and the last (before and after resets)

    def __init__(self, agents):
        self.agents = [a for a in agents if hasattr(a, "share")]
        ents = sorted({a.e for a in self.agents})
        self._group: dict[int, list[int]] = {}  # entity -> in-process entities of its observation space
        for a in self.agents:
            space = a.sc.observation_space(a.e)
            self._group[a.e] = [j for j in ents if a.sc.observation_space(j) is space]
        # Agents feeding one learner, in entity order (the rows of its batched pass).
        self._members: dict[int, list[int]] = {}
        for a in self.agents:
            if a.learner is not None:
                self._members.setdefault(id(a.learner), []).append(a.e)
        for m in self._members.values():
            m.sort()
        self._egos = sorted({a.e for a in self.agents if a.learner is not None})  # who needs a global state
        self._gs: tuple | None = None
        self._judged: tuple | None = None
        self._put: tuple | None = None
        self._worlds: dict[int, Any] = {}  # id -> World this share produced (kept alive: ids stay unique)
        # (id(World), the group's first entity) -> its observations: one entry per observation
        # space, so a team's entry outlives the other team's observing the same World.
        self._obs: dict[tuple[int, int], _ObsEntry] = {}
        self._keep_obs = self.KEEP * max(1, len({g[0] for g in self._group.values()}))
        self._exact: dict[tuple, bool] = {}
        self._params: dict[int, list] = {}  # id(net) -> its parameters (walking the modules is slow)
        self._steps: dict[int, _OwnSteps] = {}  # id(World) -> the own-dynamics requests on it
        self._step_checks: dict[tuple, int | bool] = {}  # layout -> batches left to check, False: inexact
        self.hits = {"judge": 0, "reset": 0, "observe": 0, "state": 0, "forward": 0, "own": 0}
        self.misses = dict(self.hits)

    def attach(self) -> TickShare:
        for a in self.agents:
            a.share = self
        return self

    def _produced(self, world) -> None:
        self._worlds[id(world)] = world
        while len(self._worlds) > 2 * self.KEEP:
            self._worlds.pop(next(iter(self._worlds)))

    # -- the referee and the resets -------------------------------------------------------
    def judge(self, sc, prev, now, actions, cut_off=None):
        """``sc.judge(prev, now, actions[, cut_off=])``, once for every agent holding the same
        inputs (the team-link mask is one of them: ``fedmarl.agents.team_link``)."""
        c = self._judged
        if (
            c is not None
            and c[0] is sc
            and _eq(c[3], actions)
            and _eq(c[4], cut_off)
            and same_world(c[2], now)
            and same_world(c[1], prev)
        ):
            self.hits["judge"] += 1
            return c[5]
        self.misses["judge"] += 1
        j = sc.judge(prev, now, actions) if cut_off is None else sc.judge(prev, now, actions, cut_off=cut_off)
        mask = None if cut_off is None else np.array(cut_off, copy=True)
        self._judged = (sc, prev, now, np.array(actions, copy=True), mask, j)
        self._produced(j.world)
        return j

    def reset_put(self, sc, seed: int, now, idx: np.ndarray, episodes: np.ndarray, active: np.ndarray, members_only):
        """``now.put(idx, members_only(sc.reset(seed, idx, episodes)))``, once per tick."""
        c = self._put
        if (
            c is not None
            and c[0] is sc
            and c[1] == seed
            and same_world(c[2], now)
            and _eq(c[3], idx)
            and _eq(c[4], episodes)
            and _eq(c[5], active)
        ):
            self.hits["reset"] += 1
            return c[6]
        self.misses["reset"] += 1
        out = now.put(idx, members_only(sc.reset(seed, idx, episodes)))
        self._put = (sc, seed, now, idx.copy(), episodes.copy(), active.copy(), out)
        self._produced(out)
        return out

    # -- observations ----------------------------------------------------------------------
    def observe(self, sc, world, e: int, age):
        """``sc.observe(world, e, age)``; for a World this share produced, one ``observe_many``
        for every in-process entity of e's observation space, each then taking its row."""
        es = self._group.get(e, [e])
        key = (id(world), es[0])
        ent = self._obs.get(key)
        if ent is not None and ent.world is world and ent.sc is sc and _eq(ent.age, age) and e in ent.pos:
            self.hits["observe"] += 1
            return ent.rows[ent.pos[e]]
        if self._worlds.get(id(world)) is not world:
            return sc.observe(world, e, age)  # this agent's own view: nobody else sees it
        self.misses["observe"] += 1
        # [W, k, d] -> [k, W, d]: each entity's rows contiguous, as observe gives them.
        stack = np.ascontiguousarray(sc.observe_many(world, es, age).transpose(1, 0, 2))
        ent = _ObsEntry(world, None if age is None else np.array(age, copy=True), sc, stack, es)
        self._obs[key] = ent
        while len(self._obs) > self._keep_obs:
            self._obs.pop(next(iter(self._obs)))
        return ent.rows[ent.pos[e]]

    def global_state(self, sc, world, e: int):
        """``sc.global_state(world, e)``; for a World this share produced and a scenario with
        ``global_state_many``, one pass for every in-process learner's ego."""
        c = self._gs
        if c is not None and c[0] is world and c[1] is sc and e in c[2]:
            self.hits["state"] += 1
            return c[3][c[2][e]]
        many = getattr(sc, "global_state_many", None)
        if many is None or e not in self._egos or self._worlds.get(id(world)) is not world:
            return sc.global_state(world, e)
        self.misses["state"] += 1
        rows = np.ascontiguousarray(many(world, self._egos).transpose(1, 0, 2))
        self._gs = (world, sc, {j: k for k, j in enumerate(self._egos)}, list(rows))
        return self._gs[3][self._gs[2][e]]

    # -- own dynamics ------------------------------------------------------------------------
    def step_own(self, sc, now, rows: np.ndarray, act: np.ndarray):
        """A function returning ``now.ent`` with ``rows`` stepped by ``act`` (``sc.step_entities``,
        the agent's own rows), computed when first called, together with every other request
        on the same World that is in by then (see :class:`_OwnSteps`)."""
        batch = self._steps.get(id(now))
        if batch is None or batch.world is not now or batch.sc is not sc:
            batch = self._steps[id(now)] = _OwnSteps(self, sc, now)
            while len(self._steps) > self.KEEP:
                self._steps.pop(next(iter(self._steps)))
        return batch.add(rows, act)

    # -- acting -------------------------------------------------------------------------------
    def forward(self, agent, obs: np.ndarray):
        """The rows of ``agent`` in one batched pass of its learner's network over every member's
        observation of this tick, or None (not shared, not from one shared observation, or a
        batch this machine's kernels would not give the same bits)."""
        learner = agent.learner
        members = self._members.get(id(learner))
        if members is None or len(members) < 2:
            return None
        ent = None
        for cand in reversed(self._obs.values()):
            k = cand.pos.get(agent.e)
            if k is not None and cand.rows[k] is obs:
                ent = cand
                break
        if ent is None or any(m not in ent.pos for m in members):
            self.misses["forward"] += 1
            return None
        policy = getattr(learner, "policy", None)
        net = getattr(policy, "net", None)
        if net is None or not hasattr(policy, "output_tensor"):
            return None
        W, d = obs.shape
        shape = (id(learner), W, len(members), d)
        exact = self._exact.get(shape)
        if exact is None:
            exact = self._exact[shape] = rows_exact(net, W, len(members), d)
        if not exact:
            self.misses["forward"] += 1
            return None
        import torch  # lazy: torch (as in rows_exact)

        params = self._params.get(id(net))
        if params is None:
            params = self._params[id(net)] = list(net.parameters())
        version = _param_version(params)
        f = ent.forward.get(id(learner))
        if f is None or f[0] != version:
            pos = [ent.pos[m] for m in members]
            x = ent.stack[pos[0] : pos[-1] + 1] if pos == list(range(pos[0], pos[-1] + 1)) else ent.stack[pos]
            out = policy.output_tensor(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32).reshape(-1, d)))
            f = ent.forward[id(learner)] = (version, out, members)
            self.misses["forward"] += 1
        else:
            self.hits["forward"] += 1
        k = f[2].index(agent.e)
        return f[1][k * W : (k + 1) * W]

    def act(self, agent, obs: np.ndarray, explore: bool, **kw) -> np.ndarray | None:
        """``agent.learner.act(obs, explore, stream=agent.e, **kw)`` on the batched pass, or None
        (``kw``: the decision clock's ``decide`` mask, ``fedmarl.agents.decisions``)."""
        out = self.forward(agent, obs)
        if out is None:
            return None
        learner = agent.learner
        real = learner.policy
        learner.policy = _Precomputed(real, obs, out)
        try:
            return learner.act(obs, explore=explore, stream=agent.e, **kw)
        finally:
            learner.policy = real

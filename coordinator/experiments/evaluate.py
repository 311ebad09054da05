"""`fedmarl eval`: fly a trained policy without learning and tabulate the scenario's outcomes.

    fedmarl eval RUN_DIR|CHECKPOINT|zoo:ROW/SEED [--episodes N] [--seed S] [--set k=v ...] [--out DIR]

What is evaluated (``fedmarl.coordinator.policy_sources.resolve_source``):
- a run directory: each learning UAV flies its own learner's actor (``checkpoints/agents/<uav>``),
  or with ``--policy global`` every member of a federation group flies the group's latest
  global model (``checkpoints/latest.json``);
- a learner checkpoint directory (``.../checkpoints/agents/defender_0``): that one actor for
  every learning UAV;
- a directory of learner checkpoints, one per UAV (``checkpoints/agents``, a snapshot
  ``checkpoints/snapshots/e_0002000`` or ``checkpoints/best`` made by ``fedmarl select``): each
  learning UAV flies its own, as from a run directory;
- a global model (``.../round_000012/defender.safetensors`` or the ``round_000012`` folder);
- ``zoo:<row>/<seed>``: a published policy of docs/results/zoo.toml (``fedmarl.coordinator.zoo``),
  resolved to its path; ``fedmarl eval`` also applies the entry's evaluation arguments.
The run's ``config.toml`` (found in the nearest parent) is the base config; ``--set`` changes
it (faults, team size, worlds, ...). The policies are inference-only (``fedmarl.agents.policy``):
no learner, critic, buffer or exploration noise is built.

How: the debug runtime (the whole swarm in this process on the in-memory bus), so every fault
setting applies exactly as in training, with ``fed.enabled = false`` and a policy in place of
every learner. The evaluated episodes are a fixed set — episodes ``0 .. m-1`` of every world,
``m = ceil(N / W)``, the first N of them in (episode, world) order — run on a tick budget
long enough for all of them to end, and stopped as soon as every world has finished its m;
so they do not depend on how fast the policy finishes episodes, and two settings are
compared on the same initial conditions. The seed defaults to
the run's seed + 1000, so evaluation episodes are not the training episodes.

Zero-shot team sizes: a UAV the trained run did not have flies the policy of the trained
teammate with its index modulo the trained team size. If the observation size then differs
and the scenario has ``obs_teammates`` / ``obs_intruders`` keys, they are set to the trained
team's counts (unless given with ``--set``); otherwise the evaluation fails, saying so.

Outputs, in ``--out`` (default ``<run>/eval/<digest of the arguments>``): ``eval.json``,
``eval.md`` and the evaluation's own run files (``config.toml``, ``episodes.csv``, ...).
Same inputs give the same numbers.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fedmarl.agents.view import message_state
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.experiments import stats
from fedmarl.coordinator.plan import NO_LEARNER, plan_from_config, source_plan
from fedmarl.coordinator.policy_sources import Loaded, Source, assign, trained_policies
from fedmarl.coordinator.summary import write_summary
from fedmarl.sim.core import World

from fedmarl import config as fconfig
from fedmarl import sim, streams
from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import ConfigError

EVAL_SEED_OFFSET = streams.EVAL_SEED_OFFSET  # (fedmarl.streams)
DEFAULT_EPISODES = 100
OBS_KEYS = ("obs_teammates", "obs_intruders")
MARKER = ".eval"


def policy_round(src: Source) -> int | None:
    """The federation round of what is flown: a global model's own round (``round_NNNNNN``); for
    a run's learners (the run directory, ``checkpoints/agents`` or one of them) the run's last
    kept round (``checkpoints/latest.json``), which they had adopted; None where the run kept no
    round (it did not federate) or the policy is a snapshot taken between rounds."""
    if src.kind == "global":
        m = re.fullmatch(r"round_(\d+)", next(iter(src.files.values())).parent.name)
        return int(m.group(1)) if m else None
    agents_dir = src.run_dir / "checkpoints" / "agents"
    if src.kind == "agents" and src.path != agents_dir.resolve():
        return None
    if src.kind == "learner" and src.path.parent != agents_dir.resolve():
        return None
    latest = src.run_dir / "checkpoints" / "latest.json"
    try:
        rounds = [int(v["round"]) for v in json.loads(latest.read_text()).values()]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return max(rounds) if rounds else None


# --------------------------------------------------------------------------- config


def _set_keys(sets) -> set[str]:
    return {s.partition("=")[0].strip() for s in sets}


def _obs_fix(trained, team: str) -> dict[str, int]:
    """The trained team's observed counts: its teammates and its opponents."""
    sc = trained.scenario
    n_team = sum(1 for t in sc.teams if t == team)
    fixed = {"obs_teammates": n_team - 1, "obs_intruders": len(sc.teams) - n_team}
    for k in OBS_KEYS:  # the trained run may have pinned them itself (-1: "the team's own count")
        v = trained.config.scenario.params.get(k)
        if isinstance(v, int) and v >= 0:
            fixed[k] = v
    return fixed


def _mismatch(plan, pol: dict[str, Loaded]) -> list[tuple[str, int, int]]:
    out = []
    for u, lp in pol.items():
        d = int(plan.scenario.observation_space(plan.scenario.entity_index(u)).shape[0])
        if d != lp.policy.obs_dim:
            out.append((u, lp.policy.obs_dim, d))
    return out


def eval_sets(base_cfg, user_sets, seed: int | None, episodes: int) -> tuple[list[str], int]:
    """The overrides of an evaluation: the user's, then no federation and the eval seed."""
    s = base_cfg.run.seed + EVAL_SEED_OFFSET if seed is None else int(seed)
    return [*user_sets, "fed.enabled=false", "fed.byzantine=[]", f"run.seed={s}"], s


@dataclass
class EvalPlan:
    """A validated evaluation: the runtime's Plan plus its policies and episode selection."""

    plan: object
    trained: object
    policies: dict[str, Loaded]
    sets: list[str]
    seed: int
    episodes: int
    per_world: int
    source: Source
    sample: bool = False  # actions drawn from the policies' distributions (--sample), not their modes


def prepare(
    arg,
    sets=(),
    episodes: int = DEFAULT_EPISODES,
    seed: int | None = None,
    out: str | Path | None = None,
    policy: str = "uav",
    sample: bool = False,
) -> EvalPlan:
    """Validate everything and create the output directory; nothing runs yet."""
    if episodes < 1:
        raise ConfigError("--episodes", f"expected at least 1, got {episodes}")
    if policy not in ("uav", "global"):
        raise ConfigError("--policy", f"expected 'uav' or 'global', got {policy!r}")
    src, trained = source_plan(arg)
    base_path, base = src.run_dir / "config.toml", trained.config
    user_sets = list(sets)
    if "scenario.worlds" not in _set_keys(user_sets):
        user_sets.append(f"scenario.worlds={min(base.scenario.worlds, episodes)}")  # no world runs for nothing
    all_sets, s = eval_sets(base, user_sets, seed, episodes)
    cfg = fconfig.load_config(base_path, all_sets)
    plan = plan_from_config(cfg, None, "debug")
    learned = cfg.learner.algo != NO_LEARNER
    pol: dict[str, Loaded] = {}
    if learned:
        pol = assign(plan, trained, trained_policies(src, trained, policy))
        bad = _mismatch(plan, pol)
        if bad:
            spec = sim.registry()[cfg.scenario.name]
            fields = {f.name for f in dataclasses.fields(spec.config_cls)}
            given = _set_keys(user_sets)
            fixable = [k for k in OBS_KEYS if k in fields and f"scenario.{k}" not in given]
            if fixable:
                team = plan.scenario.teams[plan.scenario.entity_index(bad[0][0])]
                fix = _obs_fix(trained, team)
                all_sets = all_sets + [f"scenario.{k}={fix[k]}" for k in fixable]
                cfg = fconfig.load_config(base_path, all_sets)
                plan = plan_from_config(cfg, None, "debug")
                pol = assign(plan, trained, trained_policies(src, trained, policy))
                bad = _mismatch(plan, pol)
            if bad:
                u, want, got = bad[0]
                hint = (
                    f"set scenario.{OBS_KEYS[0]} / scenario.{OBS_KEYS[1]} to the trained team's counts"
                    if any(k in fields for k in OBS_KEYS)
                    else f"scenario {cfg.scenario.name!r} has no {OBS_KEYS[0]} / {OBS_KEYS[1]} keys to keep the "
                    "trained observation size, so this team size cannot be evaluated zero-shot"
                )
                raise ConfigError(
                    "scenario", f"{u} observes {got} values here but its policy was trained on {want}; {hint}"
                )
    W = cfg.scenario.worlds
    m = math.ceil(episodes / W)
    # Episode k of a world ends by tick (k + 1) * max_steps: this budget lets all m of every world end.
    all_sets = all_sets + ["run.episodes=0", f"run.max_ticks={m * int(plan.scenario.max_steps) + 1}"]
    cfg = fconfig.load_config(base_path, all_sets)
    if sample:
        from fedmarl.agents.policy import Policy  # lazy: torch (as in run)

        kinds = sorted({lp.policy.spec["kind"] for lp in pol.values()} - set(Policy.STOCHASTIC))
        if kinds or not pol:
            raise ConfigError(
                "--sample",
                f"needs stochastic policies ({', '.join(Policy.STOCHASTIC)}); this run's are {kinds or 'none'}",
            )
    out_dir = Path(out) if out else src.run_dir / "eval" / _digest(src, all_sets, episodes, policy, sample)
    _clear_eval_dir(out_dir)
    plan = plan_from_config(cfg, out_dir, "debug")
    plan.rundir.write_text("config.toml", fconfig.dump_toml(cfg))
    return EvalPlan(plan, trained, pol, all_sets, s, episodes, m, src, sample)


def _digest(src: Source, sets, episodes, policy, sample=False) -> str:
    parts = [str(src.path), list(sets), episodes, policy] + (["sample"] if sample else [])  # old digests stay
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:10]


def _acting(ep: EvalPlan, u: str, lp: Loaded | None):
    """What UAV ``u`` flies: its policy's mode, or with ``--sample`` a draw from it, from a
    generator of its own (the evaluation's seed and the UAV's index)."""
    if lp is None:
        return None
    if not ep.sample:
        return lp.policy.act
    from fedmarl.agents.policy import SampledPolicy  # lazy: torch (as in run)

    e = ep.plan.scenario.entity_index(u)
    return SampledPolicy(lp.policy, int(streams.sequence(ep.seed, streams.EVAL_SAMPLING, e).generate_state(1)[0]))


def _clear_eval_dir(d: Path) -> None:
    """An evaluation overwrites its own earlier output (marked ``.eval``), never anything else."""
    if d.exists() and not d.is_dir():
        raise ConfigError("--out", f"{d} is a file")
    if d.is_dir() and any(d.iterdir()):
        if not (d / MARKER).exists() or (d / "checkpoints").exists():
            raise ConfigError("--out", f"{d} holds something other than an earlier evaluation; choose another --out")
        shutil.rmtree(d)
    d.mkdir(parents=True, exist_ok=True)
    (d / MARKER).write_text("fedmarl eval output; `fedmarl eval --out` here replaces it\n")


# --------------------------------------------------------------------------- running


class TrajectoryRecorder:
    """Joint true states of every evaluated episode, taken at the referee (``judge``).

    Wraps the scenario of ONE agent (every agent judges the same joint truth): ``wrap(sc)``
    returns a stand-in that forwards everything and records ``judge``'s result per
    ``(world, episode)``; ``bind(agent)`` tells it which episode each world is in.
    ``links=True`` also keeps every directed team link's state per tick (:class:`LinkRecorder`,
    attached by ``bind(agent, agents)`` to every agent's view).
    """

    def __init__(self, want: set[tuple[int, int]] | None = None, links: bool = False):
        self.want = want
        self.agent = None
        self.sc = None
        self.frames: dict[tuple[int, int], list] = {}  # (w, k) -> [(ent [E, D], t, active [E], tick)]
        self.static: dict[tuple[int, int], dict] = {}
        self.links = LinkRecorder() if links else None

    def wrap(self, scenario):
        self.sc = scenario
        return _Recording(scenario, self)

    def bind(self, agent, agents=()) -> None:
        self.agent = agent
        if self.links is not None:
            self.links.attach(agents)

    def _take(self, world, w: int, tick: int):
        return (world.ent[w].copy(), int(world.t[w]), np.asarray(world.active[w]).copy(), tick)

    def on_judge(self, prev, j) -> None:
        if self.agent is None:
            return
        eps = self.agent.episode_index
        tick = int(self.agent.prog.tick)  # the swarm's tick being judged (agents.uav: _tick(prog.tick))
        for w in range(prev.ent.shape[0]):
            key = (w, int(eps[w]))
            if self.want is not None and key not in self.want:
                continue
            fr = self.frames.get(key)
            if fr is None:
                fr = self.frames[key] = [self._take(prev, w, tick - 1)]  # the episode's start state
                self.static[key] = {k: np.asarray(v)[w : w + 1].copy() for k, v in prev.static.items()}
            fr.append(self._take(j.world, w, tick))

    def ticks(self, world: int, episode: int) -> list[int]:
        """The swarm tick of every snapshot of the episode (the index of the state messages sent with it)."""
        return [f[3] for f in self.frames[(world, episode)]]

    def snapshots(self, world: int, episode: int) -> list[dict]:
        """The episode as ``sim`` snapshots (one per tick), for ``fedmarl.sim.render.save_episode_png``."""
        key = (world, episode)
        if key not in self.frames:
            raise KeyError(f"episode {episode} of world {world} was not recorded")
        st = self.static[key]
        return [
            self.sc.snapshot(World(ent=e[None], t=np.array([t]), static=st, active=a[None]), 0)
            for e, t, a, _ in self.frames[key]
        ]


class LinkRecorder:
    """Every directed team link's state, tick by tick, as the receivers' views took it.

    ``attach(agents)`` puts a recording stand-in in front of each team link of every agent's
    view (``agents.view.ViewTracker.links``), so the evaluation's own messages are classified
    (``agents.view.message_state``) as they pass; nothing runs where no recorder is attached.
    One message carries every world, so a tick's states hold for all W worlds alike.
    """

    def __init__(self):
        self.states: dict[int, list[tuple[str, str, str]]] = {}  # tick -> [(src, dst, state)]

    def attach(self, agents) -> None:
        for a in agents:
            tr = a.tracker
            for j, lk in list(tr.links.items()):
                if tr.link_class[j] == "team":
                    tr.links[j] = _RecordingLink(lk, self, tr.dt, tr.history)

    def at(self, tick: int) -> list[tuple[str, str, str]]:
        """The team links' states of ``tick`` (sorted; empty where no team message was sent)."""
        return sorted(self.states.get(tick, []))


class _RecordingLink:
    """A view's ``fedmarl.faults.Link`` that also tells a :class:`LinkRecorder` what each message became."""

    def __init__(self, link, rec: LinkRecorder, dt: float, history: int):
        self._link, self._rec, self._dt, self._history = link, rec, dt, history

    def __getattr__(self, name):
        return getattr(self._link, name)

    def send(self, index: int, send_time_s: float, size_bytes: int = 0):
        d = self._link.send(index, send_time_s, size_bytes)
        lk = self._link
        self._rec.states.setdefault(index, []).append((lk.src, lk.dst, message_state(d, self._dt, self._history)))
        return d


class _Recording:
    def __init__(self, sc, rec: TrajectoryRecorder):
        self._sc = sc
        self._rec = rec

    def __getattr__(self, name):
        return getattr(self._sc, name)

    def judge(self, prev, now, actions, **kw):  # kw: the team-link mask (agents.team_link)
        j = self._sc.judge(prev, now, actions, **kw)
        self._rec.on_judge(prev, j)
        return j


# Stop an evaluation once every world has played the episodes it keeps (False: fly on to the
# tick budget; the same rows, only slower — the tests compare the two).
STOP_WHEN_PLAYED = True


def run(ep: EvalPlan, recorder: TrajectoryRecorder | None = None, progress=None) -> dict:
    """Run the evaluation, write ``eval.json`` / ``eval.md``; returns what eval.json holds plus
    ``rows``, the evaluated episodes' ``episodes.csv`` rows. ``progress``: a
    ``fedmarl.coordinator.progress.Progress`` shown the coordinator's progress (None: none)."""
    import torch  # lazy: torch, which the tooling that only plans or reads evaluations never loads

    plan = ep.plan
    torch.set_num_threads(plan.config.run.threads)
    hub = MemoryHub()
    buses = [MemoryBus(hub) for _ in range(len(plan.entities) + 1)]
    t0 = time.monotonic()
    coord = build_coordinator(plan, buses[0], on_progress=progress)
    agents = []
    for i, (u, b) in enumerate(zip(plan.entities, buses[1:])):
        p = plan
        if recorder is not None and i == 0:
            p = dataclasses.replace(plan, scenario=recorder.wrap(plan.scenario))
        agents.append(build_agent(p, u, b, policy=_acting(ep, u, ep.policies.get(u))))
    if recorder is not None:
        recorder.bind(agents[0], agents)
    lead = agents[0]

    def played_enough() -> bool:
        # Every world has finished its episodes 0 .. per_world-1, the only ones kept: stop
        # instead of flying on to max_ticks (avoid_v0's episodes end ~10x sooner than it).
        playing = getattr(lead, "episode_index", None)  # set when the first epoch starts
        if STOP_WHEN_PLAYED and playing is not None and bool((playing >= ep.per_world).all()):
            coord.request_stop("evaluated")
        return False

    try:
        drive(coord, agents, stop_check=played_enough)
    finally:
        for b in buses:
            b.close()
        if progress is not None:
            progress.close(coord.progress())
    wall = time.monotonic() - t0
    summary = write_summary(plan, coord, wall_s=wall)
    rows = selected_rows(plan.rundir.read_csv("episodes.csv"), ep.per_world, ep.episodes)
    if len(rows) < ep.episodes:
        raise RuntimeError(
            f"evaluation ended with {len(rows)} of {ep.episodes} episodes "
            f"(status {summary['status']}); see {plan.run_dir}"
        )
    keys = list(plan.scenario.outcome_keys)
    result = {
        "source": str(ep.source.path),
        "run_dir": str(ep.source.run_dir),
        "out": str(plan.run_dir),
        "scenario": plan.config.scenario.name,
        "algo": plan.config.learner.algo,
        "seed": ep.seed,
        "episodes": ep.episodes,
        "worlds": plan.config.scenario.worlds,
        "overrides": ep.sets,
        "policies": {u: lp.origin for u, lp in sorted(ep.policies.items())},
        "actions": "sampled" if ep.sample else "greedy",
        "outcome_keys": keys,
        "metrics": stats.episode_metrics(rows, keys),
        "timing": {"wall_s": round(wall, 3), "world_steps": summary["world_steps"]},
    }
    plan.rundir.write_json("eval.json", stats.json_safe(result))
    plan.rundir.write_text("eval.md", markdown(result))
    return {**result, "rows": rows}  # the evaluated episodes' rows too (not in eval.json)


def selected_rows(rows: list[dict], per_world: int, n: int) -> list[dict]:
    """Episodes ``0 .. per_world-1`` of every world, the first ``n`` in (episode, world) order."""
    done = [r for r in rows if r.get("status") == "done" and int(r["episode"]) < per_world]
    done.sort(key=lambda r: (int(r["episode"]), int(r["world"])))
    return done[:n]


def evaluated_rows(out: str | Path) -> tuple[dict, list[dict]]:
    """An evaluation's ``eval.json`` and the episodes it counted, from its directory: the first
    ``episodes`` in (episode, world) order, not the extra ones other worlds finished meanwhile."""
    out = Path(out)
    doc = json.loads((out / "eval.json").read_text())
    n, w = int(doc["episodes"]), max(1, int(doc.get("worlds") or 1))
    path = out / "episodes.csv"
    rows = list(csv.DictReader(path.open(newline="", encoding="utf-8"))) if path.is_file() else []
    return doc, selected_rows(rows, math.ceil(n / w), n)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{v:.4g}"


def markdown(result: dict) -> str:
    m = result["metrics"]
    lines = [
        f"# Evaluation of {result['source']}",
        "",
        f"{result['episodes']} episodes of {result['scenario']}, seed {result['seed']}, "
        f"{result['worlds']} worlds, {result.get('actions', 'greedy')} actions; "
        f"overrides: `{' '.join(result['overrides'])}`",
        "",
    ]
    if result["policies"]:
        lines += ["Policies: " + "; ".join(f"{u} ← `{o}`" for u, o in result["policies"].items()), ""]
    lines += ["| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in m.items()]
    return "\n".join(lines) + "\n"


def evaluate(
    arg,
    sets=(),
    episodes: int = DEFAULT_EPISODES,
    seed: int | None = None,
    out=None,
    policy: str = "uav",
    recorder: TrajectoryRecorder | None = None,
    sample: bool = False,
    progress=None,
) -> dict:
    """:func:`prepare` then :func:`run`."""
    return run(prepare(arg, sets, episodes, seed, out, policy, sample), recorder, progress)

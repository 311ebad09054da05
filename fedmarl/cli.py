"""The `fedmarl` command line: small verbs over one set of flags.

    fedmarl run [CONFIG] [--set k=v ...] [--out DIR] [--resume DIR]
    fedmarl debug [CONFIG] [--set k=v ...] [--out DIR]
    fedmarl coordinator [CONFIG] [--set ...] --listen EP [--connect EP ...] [--out DIR]
    fedmarl agent --uav ID [CONFIG] [--set ...] [--listen EP] [--connect EP ...] [--run-id ID]
    fedmarl configs
    fedmarl certs DIR [--run CONFIG] [--set ...] [--host H ...]
    fedmarl sweep [CONFIG] --grid KEY=V1,V2,... [--seeds 0,1,2] [--mode run|debug] [--jobs J] [--out DIR]
    fedmarl sweep --eval RUN_DIR|CHECKPOINT [--episodes N] --grid KEY=V1,V2,... [--seeds S1,S2] [--jobs J]
    fedmarl eval RUN_DIR|CHECKPOINT|zoo:ROW/SEED [--episodes N] [--seed S] [--set k=v ...] [--out DIR] [--video X.gif]
    fedmarl select RUN_DIR [--episodes N] [--seed S] [--metric KEY]
    fedmarl report RUN_DIR... [--out DIR]
    fedmarl watch [RUN_DIR] [--port N] [--connect EP]

CONFIG is a TOML file or the name of a shipped config (`fedmarl configs` lists them); none
means the embedded default (encircle_v0 3v1, three federated MATD3 defenders, APF intruder).
Every Zenoh flag (`--listen`, `--connect`, `--zenoh-config`) is defined once, below.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from fedmarl import config as fconfig
from fedmarl.agents.checkpoint import CheckpointError
from fedmarl.agents.process import ignore_sigint_when_supervised, pin_to_cpus
from fedmarl.config import ConfigError, shipped_configs
from fedmarl.coordinator import plan as planner
from fedmarl.coordinator import runners, zoo
from fedmarl.coordinator.launcher import Launcher
from fedmarl.coordinator.watch import watch
from fedmarl.keys import COORDINATOR, OBSERVER
from fedmarl.security import CertError, access_control, make_certs
from fedmarl.sim.video import VideoError, check_writer


def _zenoh_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="EP",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="EP",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable)",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="your own Zenoh JSON5 config file, passed through")


def _config_flags(p: argparse.ArgumentParser, positional: bool = True) -> None:
    if positional:
        p.add_argument("config", nargs="?", help="TOML file or shipped config name (default: the embedded default)")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key, e.g. --set run.episodes=200 (repeatable)",
    )


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fedmarl", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)

    p = sub.add_parser("run", help="coordinator + one OS process per UAV over Zenoh")
    _config_flags(p)
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<name>-<time>)")
    p.add_argument(
        "--resume",
        metavar="DIR",
        help="continue a stopped run from its last checkpoint; --set may then only extend run.episodes / run.max_ticks",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or line")

    p = sub.add_parser("debug", help="the whole swarm in one process on the in-memory bus")
    _config_flags(p)
    p.add_argument("--out", metavar="DIR")
    p.add_argument(
        "--resume", metavar="DIR", help="continue a stopped run (made by run or debug) from its last checkpoint"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or line")

    p = sub.add_parser("coordinator", help="only the coordinator (agents are started by hand)")
    _config_flags(p)
    _zenoh_flags(p)
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("agent", help="one UAV process")
    _config_flags(p)
    _zenoh_flags(p)
    p.add_argument("--uav", required=True, help="entity name, e.g. defender_0 or intruder_0")
    p.add_argument("--run-dir", metavar="DIR", help="the run directory (its config.toml is used)")
    p.add_argument("--run-id", help="run id on the wire (default: from run.name)")
    p.add_argument("--cpus", metavar="LIST", help="run this process on these CPUs only, e.g. 0 or 2,3 (Linux)")
    p.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)

    sub.add_parser("configs", help="list the shipped configs")

    p = sub.add_parser("certs", help="a run CA and a certificate per process of a run, for transport.secure")
    p.add_argument("dir", metavar="DIR", help="where the certificates go (kept if there: only missing ones are made)")
    p.add_argument(
        "--run",
        dest="run_config",
        metavar="CONFIG",
        default=None,
        help="the run's config (TOML file or shipped name; default: the embedded default)",
    )
    _config_flags(p, positional=False)
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="H",
        help="an address or DNS name the processes listen on, put in every certificate "
        "(repeatable; default 127.0.0.1 and localhost)",
    )

    p = sub.add_parser("sweep", help="a grid of configs x seeds, one run each, then a results table and plots")
    _config_flags(p)
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a swept key and its values, parsed like --set values (repeatable: the grid is the product)",
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="comma-separated seeds, each cell runs once per seed (default 0,1,2; with --eval the "
        "evaluation seeds, default the run's seed + 1000,1001,1002)",
    )
    p.add_argument(
        "--mode",
        choices=("run", "debug"),
        default=None,
        help="how each cell runs: `fedmarl debug` (one process, default) or `fedmarl run` (one per UAV)",
    )
    p.add_argument("--jobs", type=int, default=1, help="cells run at once (capped so the cores are not oversubscribed)")
    p.add_argument(
        "--last",
        default=None,
        metavar="K",
        help="metrics over each run's last K episodes: a fraction (0.2, 20%%) or a count (default 0.2)",
    )
    p.add_argument(
        "--eval",
        dest="eval_source",
        metavar="RUN_DIR|CHECKPOINT",
        help="eval mode: every cell is `fedmarl eval` of this trained policy under the cell's --set "
        "(nothing is trained; no CONFIG, --mode or --last)",
    )
    p.add_argument("--episodes", type=int, default=None, help="with --eval: episodes evaluated per cell (default 100)")
    p.add_argument(
        "--policy",
        choices=("uav", "global"),
        default=None,
        help="with --eval: each UAV's own learner (default) or its group's latest global model",
    )
    p.add_argument(
        "--sample",
        action="store_true",
        help="with --eval: actions drawn from a stochastic policy (fedmarl eval --sample)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="sweep directory (default <run.out>/sweep-<name>-<digest>); "
        "a rerun with the same DIR skips finished cells",
    )
    p.add_argument("--results-only", action="store_true", help="only (re)write the results of finished cells")
    p.add_argument(
        "--quiet", action="store_true", help="no progress (bar, a line per cell); results and failures still"
    )

    p = sub.add_parser("eval", help="run a trained policy without learning and tabulate the outcomes")
    p.add_argument(
        "source",
        metavar="RUN_DIR|CHECKPOINT|zoo:ROW/SEED",
        help="a run directory, a learner checkpoint (checkpoints/agents/<uav>), a directory of them "
        "(checkpoints/best, checkpoints/snapshots/e_NNNNNNN), a global model, or a published policy "
        "of docs/results/zoo.toml by name, flown with the evaluation arguments of its figure",
    )
    _config_flags(p, positional=False)
    p.add_argument("--episodes", type=int, help="evaluated episodes (default 100, or the zoo entry's)")
    p.add_argument(
        "--seed", type=int, help="seed of the evaluation episodes (default: the run's seed + 1000, or the zoo entry's)"
    )
    p.add_argument(
        "--policy",
        choices=("uav", "global"),
        help="each UAV's own learner (default) or its federation group's latest global model",
    )
    p.add_argument(
        "--sample",
        action="store_true",
        help="draw each action from a stochastic policy's distribution (PPO), as in training; "
        "default: its most likely action",
    )
    p.add_argument(
        "--out", metavar="DIR", help="output directory (default RUN_DIR/eval/<digest>; zoo: runs/zoo/<row>_s<seed>/...)"
    )
    p.add_argument("--zoo", metavar="PATH", help="the zoo manifest (default: docs/results/zoo.toml, or $FEDMARL_ZOO)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or line (the table is still printed)")
    p.add_argument(
        "--video",
        metavar="PATH",
        help="also write the first evaluated episodes to a video (.gif, or .mp4 with imageio-ffmpeg): the "
        "arena, the team links by state (delivered, delayed, lost, partitioned) and the policy's round",
    )
    p.add_argument(
        "--video-episodes", type=int, metavar="K", help="with --video: episodes in the video (default 4, at most N)"
    )
    p.add_argument(
        "--video-every",
        type=int,
        metavar="TICKS",
        help="with --video: ticks per frame (default: 0.1 s of simulated time); 10 frames a second",
    )

    p = sub.add_parser(
        "select", help="evaluate a run's snapshots on validation episodes, keep the best as checkpoints/best"
    )
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--episodes", type=int, default=100, help="validation episodes per candidate (default 100)")
    p.add_argument("--seed", type=int, help="seed of the validation episodes (default: the run's seed + 2000)")
    p.add_argument("--metric", help="evaluation metric to maximise (default success_rate, else mean_return)")
    p.add_argument("--quiet", action="store_true", help="no progress (bar, a line per candidate); the choice still")

    p = sub.add_parser("report", help="learning curves, a comparison table and best/worst trajectories of runs")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR")
    _config_flags(p, positional=False)
    p.add_argument(
        "--out", metavar="DIR", help="report directory (default RUN_DIR/report, or <parent>/report-<digest>)"
    )
    p.add_argument("--last", default="0.2", metavar="K", help="training metrics over the last K episodes (default 0.2)")
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=10,
        help="episodes evaluated per run for the trajectories (0: none; default 10)",
    )
    p.add_argument("--seed", type=int, help="seed of the evaluation episodes (default: the run's seed + 1000)")

    p = sub.add_parser("watch", help="a live view of a running swarm in the browser, read off its bus (read-only)")
    p.add_argument("run_dir", nargs="?", metavar="RUN_DIR", help="the run (default: the newest under runs/)")
    p.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (default 8765; 0: any free one)")
    p.add_argument("--fps", type=float, default=15.0, help="frames per second sent to the page at most (default 15)")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="EP",
        help="a Zenoh endpoint of the run (default: the coordinator's, from RUN_DIR/processes.json)",
    )
    return ap


def _fail(msg: str, code: int = 2) -> int:
    print(f"fedmarl: error: {msg}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 the job finished; 1 it failed (one line on stderr says why); 2 bad usage,
    config or input files; 130 stopped before its end (Ctrl-C; a run can then be resumed)."""
    args = parser().parse_args(argv)
    try:
        return VERBS[args.verb](args)
    except ConfigError as exc:
        return _fail(f"bad config: {exc}")
    except FileNotFoundError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print(f"fedmarl {args.verb}: interrupted", file=sys.stderr)
        return 130
    except (RuntimeError, TimeoutError, OSError) as exc:  # the job could not finish: say why, in one line
        return _fail(f"{args.verb} did not finish: {type(exc).__name__}: {exc}", 1)


def cmd_configs(args) -> int:
    for name, desc in shipped_configs().items():
        print(f"{name:24s} {desc}")
    return 0


def cmd_certs(args) -> int:
    plan = planner.plan_from_config(fconfig.load_config(args.run_config, args.sets), None, "run")
    names = [COORDINATOR, *plan.entities, OBSERVER]
    try:
        d = make_certs(Path(args.dir), names, hosts=args.host or ("127.0.0.1", "localhost"))
    except CertError as exc:
        return _fail(str(exc), 1)
    # For reading only: every process derives the same rules from the config when it starts.
    (d / "access_control.json").write_text(
        json.dumps(access_control(plan.run_id, plan.entities, plan.groups), indent=1) + "\n"
    )
    _say(f"certs: run CA {d / 'ca.pem'} and a certificate per process: {', '.join(names)}")
    _say(
        "each process needs ca.pem, <name>.pem and <name>.key; start them with "
        "--set transport.secure=true --set transport.certs=DIR and tls/ endpoints (docs/security.md)"
    )
    return 0


def cmd_run(args) -> int:
    if args.resume:
        if args.config or args.out:
            return _fail("--resume DIR continues that run: give no CONFIG or --out with it")
        plan = planner.plan_resume(Path(args.resume), args.sets)
    else:
        plan = planner.plan_new(args.config, args.sets, args.out, mode="run")
    print(f"run directory: {plan.run_dir}", file=sys.stderr)
    return Launcher(plan, show_progress=not args.quiet).run()


def cmd_debug(args) -> int:
    if args.resume:
        if args.config or args.out:
            return _fail("--resume DIR continues that run: give no CONFIG or --out with it")
        plan = planner.plan_resume(Path(args.resume), args.sets, mode="debug")
    else:
        plan = planner.plan_new(args.config, args.sets, args.out, mode="debug")
    print(f"run directory: {plan.run_dir}", file=sys.stderr)
    return runners.run_debug(plan, show_progress=not args.quiet)


def cmd_coordinator(args) -> int:
    plan = planner.plan_new(args.config, args.sets, args.out, mode="run", zenoh_config=args.zenoh_config)
    listen = args.listen or list(plan.config.transport.listen)
    print(f"run directory: {plan.run_dir}; run id {plan.run_id}; listening on {listen}", file=sys.stderr)
    return runners.run_coordinator_only(plan, listen=args.listen, connect=args.connect, show_progress=not args.quiet)


def cmd_agent(args) -> int:
    ignore_sigint_when_supervised(args.supervised)
    if args.cpus is not None:  # first: the threads Zenoh and torch start inherit it
        try:
            cpus = [int(c) for c in args.cpus.split(",")]
        except ValueError:
            return _fail(f"--cpus: {args.cpus!r} is not a comma-separated list of CPU numbers")
        try:
            pin_to_cpus(cpus)
        except ValueError as exc:
            return _fail(str(exc))
    if args.run_dir:
        plan = planner.plan_existing(Path(args.run_dir), uav=args.uav)
    else:
        plan = planner.plan_new(
            args.config, args.sets, None, mode="agent", run_id=args.run_id, zenoh_config=args.zenoh_config, uav=args.uav
        )
    rc = runners.run_agent(plan, args.uav, listen=args.listen, connect=args.connect, zenoh_config=args.zenoh_config)
    # An agent process ends here: its files are closed and its session too. Skip the
    # interpreter's final garbage collection over torch's objects, which took 4-5 s of a busy
    # machine's CPU after a lost coordinator (benchmarks/bench_reaction.py); the OS frees it all.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def cmd_sweep(args) -> int:
    from fedmarl.coordinator.experiments import sweep, tables  # lazy: the experiment tooling, not in a UAV process

    if zoo.is_ref(args.eval_source):  # its evaluation arguments would not reach the cells
        e = zoo.lookup(args.eval_source)
        raise ConfigError(
            "--eval",
            f"{e.ref} is a zoo name; give its path and arguments: --eval {e.path} --episodes {e.episodes} "
            f"--seeds {e.eval_seed}"
            + (f" --policy {e.policy}" if e.policy != "uav" else "")
            + (" --sample" if e.sample else "")
            + "".join(f" --set {s}" for s in e.sets),
        )
    sw = sweep.plan_sweep(
        args.config,
        args.grid,
        seeds=args.seeds,
        mode=args.mode,
        jobs=args.jobs,
        out=args.out,
        sets=args.sets,
        last=args.last,
        say=_say,
        eval_source=args.eval_source,
        episodes=args.episodes,
        policy=args.policy,
        sample=args.sample,
    )
    if args.results_only:
        res = tables.write_results(sw)
        _say(f"sweep: results in {res['csv']} and {res['md']}")
        return 0
    return sweep.run_sweep(sw, say=_say, quiet=args.quiet)


def cmd_eval(args) -> int:
    from fedmarl.coordinator.experiments import evaluate  # lazy: the experiment tooling, not in a UAV process
    from fedmarl.coordinator.progress import Progress  # lazy: the experiment tooling, not in a UAV process

    if args.video is None and (args.video_episodes is not None or args.video_every is not None):
        raise ConfigError("--video-episodes", "--video-episodes and --video-every need --video PATH")
    if args.video is not None:
        try:
            check_writer(args.video)  # a missing imageio is said before anything runs
        except VideoError as exc:
            return _fail(f"--video: {exc}")
        for flag, v in (("--video-episodes", args.video_episodes), ("--video-every", args.video_every)):
            if v is not None and v < 1:
                raise ConfigError(flag, f"expected at least 1, got {v}")
    given = {"episodes": args.episodes, "seed": args.seed, "policy": args.policy, "sample": args.sample}
    if zoo.is_ref(args.source):  # the entry's arguments, as if given here, then the user's own
        entry = zoo.lookup(args.source, args.zoo)
        kw = entry.eval_args(**given, sets=args.sets)
        out = args.out or entry.default_out(kw)
        _say(f"eval: {entry.ref} is {entry.path} ({entry.table}, docs/results/{entry.page})")
    elif args.zoo:
        raise ConfigError("--zoo", "goes with a zoo:<row>/<seed> SOURCE")
    else:
        episodes = evaluate.DEFAULT_EPISODES if args.episodes is None else args.episodes
        kw = {**given, "source": args.source, "sets": args.sets, "episodes": episodes, "policy": args.policy or "uav"}
        out = args.out
    try:
        ep = evaluate.prepare(kw["source"], kw["sets"], kw["episodes"], kw["seed"], out, kw["policy"], kw["sample"])
        rec, shown = None, 0
        if args.video is not None:
            from fedmarl.coordinator.experiments import video  # lazy: drawing, only when asked for

            rec, shown = video.prepare_recorder(ep, args.video_episodes)
        res = evaluate.run(ep, rec, Progress(enabled=not args.quiet, total=kw["episodes"], desc="eval"))
    except CheckpointError as exc:
        return _fail(f"bad checkpoint: {exc}")
    print(evaluate.markdown(res), end="")
    _say(f"eval: eval.json and eval.md in {res['out']}")
    if args.video is not None:
        v = video.write(ep, res, rec, shown, args.video, args.video_every)
        _say(f"eval: {v['path']}: {v['episodes']} episodes, {v['frames']} frames, {v['bytes'] / 1024:.0f} KiB")
    return 0


def cmd_select(args) -> int:
    from fedmarl.coordinator.experiments import selection  # lazy: the experiment tooling, not in a UAV process

    try:
        res = selection.select(
            args.run_dir, episodes=args.episodes, seed=args.seed, metric=args.metric, say=_say, quiet=args.quiet
        )
    except CheckpointError as exc:
        return _fail(f"bad checkpoint: {exc}")
    _say(
        f"select: {res['chosen']} ({res['metric']} {res['value']:.4g} on {res['validation_episodes']} validation "
        f"episodes, seed {res['validation_seed']}) copied to {res['best']}"
    )
    return 0


def cmd_report(args) -> int:
    from fedmarl.coordinator.experiments import report  # lazy: the experiment tooling, not in a UAV process

    try:
        res = report.make_report(
            args.runs,
            out=args.out,
            last=args.last,
            eval_episodes=args.eval_episodes,
            seed=args.seed,
            sets=args.sets,
            say=_say,
        )
    except (CheckpointError, ValueError) as exc:  # a broken checkpoint, a bad --last
        return _fail(str(exc))
    _say(f"report: {res['root'] / 'report.md'} ({len(res['plots'])} pictures)")
    return 0


def cmd_watch(args) -> int:
    return watch(args.run_dir, port=args.port, fps=args.fps, connect=args.connect, say=_say)


VERBS = {
    "run": cmd_run,
    "debug": cmd_debug,
    "coordinator": cmd_coordinator,
    "agent": cmd_agent,
    "configs": cmd_configs,
    "certs": cmd_certs,
    "sweep": cmd_sweep,
    "eval": cmd_eval,
    "select": cmd_select,
    "report": cmd_report,
    "watch": cmd_watch,
}


if __name__ == "__main__":
    sys.exit(main())

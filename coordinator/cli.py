"""The `fedmarl` command line: small verbs over one set of flags.

    fedmarl run [CONFIG] [--set k=v ...] [--out DIR] [--resume DIR]
    fedmarl debug [CONFIG] [--set k=v ...] [--out DIR]
    fedmarl coordinator [CONFIG] [--set ...] --listen EP [--connect EP ...] [--out DIR]
    fedmarl agent --uav ID [CONFIG] [--set ...] [--listen EP] [--connect EP ...] [--run-id ID]
    fedmarl configs

CONFIG is a TOML file or the name of a shipped config (`fedmarl configs` lists them); none
means the embedded default (encircle_v0 3v1, three federated MATD3 defenders, APF intruder).
Every Zenoh flag (`--listen`, `--connect`, `--zenoh-config`) is defined once, below.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _zenoh_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="your own Zenoh JSON5 config file, passed through")


def _config_flags(p: argparse.ArgumentParser, positional: bool = True) -> None:
    if positional:
        p.add_argument("config", nargs="?", help="TOML file or shipped config name (default: the embedded default)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key, e.g. --set run.episodes=200 (repeatable)")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fedmarl", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)

    p = sub.add_parser("run", help="coordinator + one OS process per UAV over Zenoh")
    _config_flags(p)
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<name>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue a stopped run from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress line")

    p = sub.add_parser("debug", help="the whole swarm in one process on the in-memory bus")
    _config_flags(p)
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--quiet", action="store_true")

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
    p.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)

    sub.add_parser("configs", help="list the shipped configs")
    return ap


def _fail(msg: str, code: int = 2) -> int:
    print(f"fedmarl: error: {msg}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from fedmarl.config import ConfigError

    try:
        return VERBS[args.verb](args)
    except ConfigError as exc:
        return _fail(f"bad config: {exc}")
    except FileNotFoundError as exc:
        return _fail(str(exc))


def cmd_configs(args) -> int:
    from fedmarl.config import shipped_configs

    for name, desc in shipped_configs().items():
        print(f"{name:24s} {desc}")
    return 0


def cmd_run(args) -> int:
    from coordinator import assemble
    from coordinator.launcher import Launcher

    if args.resume:
        plan = assemble.plan_resume(Path(args.resume), args.sets)
    else:
        plan = assemble.plan_new(args.config, args.sets, args.out, mode="run")
    print(f"run directory: {plan.run_dir}", file=sys.stderr)
    return Launcher(plan, show_progress=not args.quiet).run()


def cmd_debug(args) -> int:
    from coordinator import assemble

    plan = assemble.plan_new(args.config, args.sets, args.out, mode="debug")
    print(f"run directory: {plan.run_dir}", file=sys.stderr)
    return assemble.run_debug(plan, show_progress=not args.quiet)


def cmd_coordinator(args) -> int:
    from coordinator import assemble

    plan = assemble.plan_new(args.config, args.sets, args.out, mode="run", zenoh_config=args.zenoh_config)
    print(f"run directory: {plan.run_dir}; run id {plan.run_id}; listening on {args.listen}", file=sys.stderr)
    return assemble.run_coordinator_only(plan, listen=args.listen, connect=args.connect,
                                         show_progress=not args.quiet)


def cmd_agent(args) -> int:
    from agents.process import ignore_sigint_when_supervised
    from coordinator import assemble

    ignore_sigint_when_supervised(args.supervised)
    if args.run_dir:
        plan = assemble.plan_existing(Path(args.run_dir), uav=args.uav)
    else:
        plan = assemble.plan_new(args.config, args.sets, None, mode="agent", run_id=args.run_id,
                                 zenoh_config=args.zenoh_config, uav=args.uav)
    return assemble.run_agent(plan, args.uav, listen=args.listen, connect=args.connect,
                              zenoh_config=args.zenoh_config)


VERBS = {"run": cmd_run, "debug": cmd_debug, "coordinator": cmd_coordinator, "agent": cmd_agent,
         "configs": cmd_configs}


if __name__ == "__main__":
    sys.exit(main())

"""Where the run's scalars go besides its CSV files: TensorBoard, W&B, MLflow (``[log]``).

The coordinator hands every scalar it has to :class:`Loggers` as ``log_scalars(step, {name:
value}, group)``; a value's tag is ``<group>/<name>``. The groups (docs/internals.md, "Logging"):

- ``episode``: one call per completed episode row, step = completed world-episodes;
- ``learner/<uav>``: one per learner summary a learning UAV sent, step = its world-episodes;
- ``round/<group>``: one per federation round, step = the round;
- ``refused``: the coordinator's refusals by reason, at each round and at the end;
- ``link/<class>/<src>_to_<dst>`` and ``refused/<uav>``: at the end, from comm.csv and the
  UAVs' Done records.

The CSV files are the run's record and always written; a logger is a sink beside them. Every
backend's package is optional and checked by :func:`check` before anything runs. A backend
that fails during the run is dropped with one line on stderr: the run goes on, its CSV files
hold everything.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

from fedmarl.config import ConfigError, LogConfig
from fedmarl.schema import to_plain

__all__ = ["Logger", "Loggers", "TensorBoardLogger", "WandbLogger", "MlflowLogger", "check", "open_loggers"]

# [log] key -> (the module it needs, how to install it)
PACKAGES = {
    "tensorboard": ("tensorboard", "pip install fedmarl[tb]"),
    "wandb": ("wandb", "pip install wandb"),
    "mlflow": ("mlflow", "pip install mlflow"),
}

TB_DIR = "tb"  # under the run directory


class Logger(Protocol):
    def log_scalars(self, step: int, scalars: Mapping[str, float], group: str) -> None: ...

    def close(self) -> None: ...


def _finite(scalars: Mapping[str, float]) -> dict[str, float]:
    """The numbers among ``scalars`` (NaN, an episode without a capture time, is left out)."""
    out = {}
    for k, v in scalars.items():
        if isinstance(v, bool):
            v = float(v)
        if isinstance(v, (int, float)) and math.isfinite(v):
            out[k] = float(v)
    return out


def check(cfg: LogConfig) -> None:
    """Raise :class:`ConfigError` naming the ``[log]`` key and the ``pip install`` when a logger
    it turns on has no package here."""
    for key, (module, install) in PACKAGES.items():
        if getattr(cfg, key) and importlib.util.find_spec(module) is None:
            raise ConfigError(f"log.{key}", f"needs the {module} package, which is not installed: {install}")


class TensorBoardLogger:
    """Event files in ``logdir``, through TensorBoard's own writer (no torch, no TensorFlow)."""

    def __init__(self, logdir: Path, flush_s: float = 10.0):
        from tensorboard.compat.proto.event_pb2 import Event  # lazy: optional (the tb extra), ~1 s to import
        from tensorboard.compat.proto.summary_pb2 import Summary  # lazy: optional (the tb extra)
        from tensorboard.summary.writer.event_file_writer import EventFileWriter  # lazy: optional (the tb extra)

        Path(logdir).mkdir(parents=True, exist_ok=True)
        self._event, self._summary = Event, Summary
        self._writer = EventFileWriter(str(logdir), flush_secs=flush_s)

    def log_scalars(self, step: int, scalars: Mapping[str, float], group: str) -> None:
        values = [self._summary.Value(tag=f"{group}/{k}", simple_value=v) for k, v in scalars.items()]
        if values:
            self._writer.add_event(
                self._event(wall_time=time.time(), step=int(step), summary=self._summary(value=values))
            )

    def close(self) -> None:
        self._writer.close()


class WandbLogger:
    """A W&B run; every group has a step of its own (``<group>/step``), since rounds and
    world-episodes count differently and W&B's own step must only grow."""

    def __init__(self, project: str, name: str, directory: Path, config: dict):
        import wandb  # lazy: optional (log.wandb)

        self._run = wandb.init(project=project, name=name, dir=str(directory), config=config)
        self._groups: set[str] = set()

    def log_scalars(self, step: int, scalars: Mapping[str, float], group: str) -> None:
        if group not in self._groups:
            self._groups.add(group)
            self._run.define_metric(f"{group}/step")
            self._run.define_metric(f"{group}/*", step_metric=f"{group}/step")
        self._run.log({f"{group}/step": int(step), **{f"{group}/{k}": v for k, v in scalars.items()}})

    def close(self) -> None:
        self._run.finish()


class MlflowLogger:
    """An MLflow run of ``experiment``; each value a metric ``<group>/<name>`` at ``step``."""

    def __init__(self, uri: str, experiment: str, name: str, params: dict):
        import mlflow  # lazy: optional (log.mlflow)

        self._mlflow = mlflow
        if uri:
            mlflow.set_tracking_uri(uri)
        mlflow.set_experiment(experiment)
        self._run = mlflow.start_run(run_name=name)
        mlflow.log_params(params)

    def log_scalars(self, step: int, scalars: Mapping[str, float], group: str) -> None:
        self._mlflow.log_metrics({f"{group}/{k}": v for k, v in scalars.items()}, step=int(step))

    def close(self) -> None:
        self._mlflow.end_run()


class Loggers:
    """Every logger of a run: one call reaches them all; a failing one is dropped (said once)."""

    def __init__(self, loggers: list | None = None, on_drop=None):
        self.loggers = list(loggers or [])
        self._on_drop = on_drop

    def __bool__(self) -> bool:
        return bool(self.loggers)

    def log_scalars(self, step: int, scalars: Mapping[str, float], group: str) -> None:
        if not self.loggers:
            return
        values = _finite(scalars)
        if not values:
            return
        for lg in list(self.loggers):
            try:
                lg.log_scalars(step, values, group)
            except Exception as exc:  # a sink's failure (a network, a disk) must not stop the run
                self._drop(lg, exc)

    def _drop(self, lg, exc: Exception) -> None:
        self.loggers.remove(lg)
        why = f"{type(lg).__name__} failed and is off for the rest of the run: {type(exc).__name__}: {exc}"
        print(f"fedmarl: {why}", file=sys.stderr)
        if self._on_drop is not None:
            self._on_drop(type(lg).__name__, why)

    def close(self) -> None:
        for lg in self.loggers:
            try:
                lg.close()
            except Exception as exc:
                print(f"fedmarl: closing {type(lg).__name__}: {type(exc).__name__}: {exc}", file=sys.stderr)
        self.loggers = []


def open_loggers(plan) -> Loggers:
    """The loggers ``plan.config.log`` turns on, writing beside the run directory's files."""
    cfg = plan.config.log
    check(cfg)
    name = plan.run_dir.name
    out: list = []
    if cfg.tensorboard:
        out.append(TensorBoardLogger(plan.run_dir / TB_DIR))
    if cfg.wandb or cfg.mlflow:
        plain = to_plain(plan.config)
        if cfg.wandb:
            out.append(WandbLogger(cfg.wandb_project, name, plan.run_dir, plain))
        if cfg.mlflow:
            flat = _flatten(plain)
            out.append(MlflowLogger(cfg.mlflow_uri, cfg.mlflow_experiment, name, flat))
    return Loggers(out, on_drop=lambda who, why: plan.rundir.event("logger_failed", logger=who, reason=why))


def _flatten(d: Mapping, prefix: str = "") -> dict[str, str]:
    """A nested config as ``{"run.seed": "0", ...}`` (MLflow params are flat strings)."""
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = str(v)[:500]  # (MLflow's limit on a param's value)
    return out

"""The files of one run directory, in the runtime's own terms, on top of `fedmarl.rundir.RunDir`.

config.toml        the resolved config
episodes.csv       one row per (world, episode): simulation facts only
rounds.csv         one row per (group, round): simulation facts only
comm.csv           per-link counters (receiver side)
events.jsonl       joins, losses, rejoins, pauses, checkpoints, stop — with wall time
processes.json     role, UAV id and pid of every OS process, the coordinator's endpoint
checkpoints/       round_NNNNNN/<group>.safetensors (global models), latest.json,
                   agents/<uav>/ (each learner's full state, replaced atomically),
                   snapshots/e_NNNNNNN/<uav>/ (run.snapshot_every: the learners, no buffers)
summary.json       totals at the end
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import time
from pathlib import Path

from fedmarl.rundir import RunDir

EPISODE_KEY = ("world", "episode")


def replace_dir(final: Path, fill) -> None:
    """``final`` becomes the directory ``fill(tmp)`` writes, swapped in by renames so a crash
    leaves the old one (kept as ``.<name>.old`` between the two renames) or the new one."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    old = final.with_name(f".{final.name}.old")
    shutil.rmtree(tmp, ignore_errors=True)
    fill(tmp)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)


class RunFiles:
    """Typed access to a run directory; every write is append-only or atomic."""

    def __init__(self, path: Path, episode_columns: list[str]):
        self.path = Path(path)
        self.rd = RunDir(self.path)
        self.episode_columns = list(episode_columns)

    # ------------------------------------------------------------------ rows
    def read_csv(self, name: str) -> list[dict]:
        p = self.path / name
        if not p.exists():
            return []
        with p.open(newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))

    def append_csv(self, name: str, rows: list[dict], key) -> list[dict]:
        """Append rows not written before (by ``key``); returns the rows that were new."""
        if name == "episodes.csv":
            # Fixed columns: an aborted row (few facts) may be the first one written.
            rows = [{c: row.get(c) for c in self.episode_columns} for row in rows]
        return [row for row in rows if self.rd.append_csv(name, [row], key=key)]

    def write_csv(self, name: str, rows: list[dict]) -> None:
        """Replace a whole CSV atomically (comm.csv, written once at the end)."""
        cols: list[str] = []
        for r in rows:
            cols.extend(c for c in r if c not in cols)
        out = io.StringIO()
        w = csv.DictWriter(out, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        self.rd.write_text_atomic(name, out.getvalue())

    def event(self, kind: str, **fields) -> None:
        self.rd.append_jsonl("events.jsonl", [{"time": round(time.time(), 6), "event": kind, **fields}])

    def write_json(self, name: str, obj) -> None:
        self.rd.write_json_atomic(name, obj)

    def write_text(self, name: str, text: str) -> None:
        self.rd.write_text_atomic(name, text)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(
        self, rnd: int, group: str, params: dict, server: dict | None = None, server_meta: dict | None = None
    ) -> Path:
        """The global model of a round (safetensors), the federation server's state beside it
        (FedAvgM's velocity, FedBuff's buffer: safetensors; its counters: in the pointer), then
        the pointer to them (JSON), each atomic."""
        name = f"checkpoints/round_{rnd:06d}/{group}.safetensors"
        path = self.rd.save_tensors_atomic(name, params, metadata={"round": rnd, "group": group})
        entry = {"round": rnd, "file": name}
        if server:
            entry["server_file"] = f"checkpoints/round_{rnd:06d}/{group}.server.safetensors"
            self.rd.save_tensors_atomic(entry["server_file"], server, metadata={"round": rnd, "group": group})
        if server_meta is not None:
            entry["server"] = dict(server_meta)
        latest = self.rd.read_json("checkpoints/latest.json") if self.rd.exists("checkpoints/latest.json") else {}
        latest[group] = entry
        self.rd.write_json_atomic("checkpoints/latest.json", latest)
        return path

    def read_resume(self) -> dict:
        """What a resumed coordinator starts from: the latest global model of each group, and its
        server state (``{"globals": {g: (round, params)}, "server": {g: (arrays, counters)}}``)."""
        if not self.rd.exists("checkpoints/latest.json"):
            return {}
        latest = self.rd.read_json("checkpoints/latest.json")
        out = {
            "globals": {g: (int(v["round"]), self.rd.load_tensors(v["file"])) for g, v in latest.items()},
            "server": {},
        }
        for g, v in latest.items():
            arrays = self.rd.load_tensors(v["server_file"]) if v.get("server_file") else {}
            out["server"][g] = (arrays, v.get("server"))
        return out

    def _agent_dir(self, uav: str) -> Path:
        return self.path / "checkpoints" / "agents" / uav

    def agent_saver(self, uav: str):
        """``save(learner, with_buffer=False)``: the learner's full state (its replay buffer too
        when asked), swapped in so a crash leaves old or new."""
        final = self._agent_dir(uav)
        return lambda learner, with_buffer=False: replace_dir(
            final, lambda tmp: learner.save(tmp, include_buffer=with_buffer)
        )

    def snapshot_saver(self, uav: str):
        """``snap(learner, e_done)``: the learner's state without its buffer, kept as
        ``checkpoints/snapshots/e_<e_done>/<uav>`` (a resumed run passing a mark again replaces it)."""
        snaps = self.path / "checkpoints" / "snapshots"
        return lambda learner, e_done: replace_dir(
            snaps / f"e_{e_done:07d}" / uav, lambda tmp: learner.save(tmp, include_buffer=False)
        )

    def latest_agent_checkpoint(self, uav: str) -> Path | None:
        d = self._agent_dir(uav)
        if d.is_dir():
            return d
        old = d.with_name(f".{uav}.old")  # a crash between the two renames
        return old if old.is_dir() else None

"""Checkpoint files: one safetensors file of named arrays plus one small JSON document.

A checkpoint directory holds ``state.safetensors`` (every array: parameters, optimizer
moments, RNG states, optionally the replay buffer) and ``meta.json`` (algorithm, config,
spaces, counters, numpy RNG state). Nothing is pickled and nothing is loaded with
``torch.load``. Each file is written to a temporary name and renamed, so a crash never
leaves a half-written file under the real name. ``meta.json`` keeps the SHA-256 of
``state.safetensors`` and of its own other entries: a damaged or cut file fails to load
(``CheckpointError``) instead of loading other numbers. (Checkpoints written before these
digests load unchecked.)
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

FORMAT = "fedmarl.agents.checkpoint"
VERSION = 1
TENSORS = "state.safetensors"
META = "meta.json"
TENSORS_PREV = "state.prev.safetensors"  # the previous pair, only while a write is under way
META_PREV = "meta.prev.json"


class CheckpointError(ValueError):
    """A checkpoint directory is missing, malformed or of another format/version."""


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)


def write_checkpoint(directory: str | os.PathLike, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Path:
    """Write ``arrays`` and ``meta`` (JSON-serialisable) into ``directory`` (created).

    A process killed at any point of this leaves a checkpoint that loads: the new one, or the
    one before. While the new pair is put in place the previous pair waits beside it as
    ``state.prev.safetensors`` / ``meta.prev.json`` (removed once ``meta.json``, written last,
    is the new one), and the readers take it when ``meta.json`` and ``state.safetensors`` do
    not belong together.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    flat = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    tmp = d / f".{TENSORS}.tmp{os.getpid()}"
    save_file(flat, str(tmp))
    doc = {"format": FORMAT, "version": VERSION, **meta, "state_sha256": _sha256(tmp)}
    doc["meta_sha256"] = _doc_digest(doc)
    text = json.dumps(doc, indent=1, sort_keys=True)
    if _consistent(d / META, d / TENSORS):  # keep the last good pair until the new one is whole
        _atomic_write(d / META_PREV, lambda p: p.write_bytes((d / META).read_bytes()))
        os.replace(d / TENSORS, d / TENSORS_PREV)
    os.replace(tmp, d / TENSORS)
    _atomic_write(d / META, lambda p: p.write_text(text))
    for name in (TENSORS_PREV, META_PREV):
        (d / name).unlink(missing_ok=True)
    return d


def _consistent(meta_path: Path, tensors_path: Path) -> bool:
    """Whether this meta.json and arrays file are one checkpoint (the digest matches)."""
    try:
        doc = json.loads(meta_path.read_text())
        return isinstance(doc, dict) and doc.get("state_sha256") == _sha256(tensors_path)
    except (OSError, ValueError):
        return False


def _pair(directory: str | os.PathLike) -> tuple[Path, Path]:
    """The (meta, arrays) files to read: the current pair, or the previous one when a write was
    cut between them (see :func:`write_checkpoint`)."""
    d = Path(directory)
    if (
        (d / META_PREV).exists()
        and not _consistent(d / META, d / TENSORS)
        and _consistent(d / META_PREV, d / TENSORS_PREV)
    ):
        return d / META_PREV, d / TENSORS_PREV
    return d / META, d / TENSORS


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _doc_digest(doc: Mapping[str, Any]) -> str:
    body = json.dumps({k: v for k, v in doc.items() if k != "meta_sha256"}, indent=1, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def read_meta(directory: str | os.PathLike) -> dict[str, Any]:
    """The JSON document of a checkpoint, checked for format and version."""
    path = _pair(directory)[0]
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise CheckpointError(f"no checkpoint at {directory}: {path.name} missing") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(doc, dict):
        raise CheckpointError(f"{path}: not a checkpoint document")
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: format {doc.get('format')!r} v{doc.get('version')!r}, expected {FORMAT!r} v{VERSION}"
        )
    if "meta_sha256" in doc and doc["meta_sha256"] != _doc_digest(doc):
        raise CheckpointError(f"{path}: damaged (its entries do not match their SHA-256)")
    return doc


def read_arrays(directory: str | os.PathLike, prefixes: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Arrays of a checkpoint; with ``prefixes``, only the names starting with one of them."""
    meta_path, path = _pair(directory)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {directory}: {path.name} missing")
    pre = tuple(prefixes) if prefixes is not None else None
    data = path.read_bytes()
    want = None
    if meta_path.exists():
        want = read_meta(directory).get("state_sha256")
    if want is not None and hashlib.sha256(data).hexdigest() != want:
        raise CheckpointError(f"{path}: damaged (its SHA-256 is not the one {META} recorded)")
    del data
    out: dict[str, np.ndarray] = {}
    try:
        with safe_open(str(path), framework="numpy") as f:
            for k in f.keys():
                if pre is None or k.startswith(pre):
                    out[k] = f.get_tensor(k)
    except Exception as e:  # safetensors raises its own error types for a malformed file
        raise CheckpointError(f"{path}: not a safetensors file ({type(e).__name__}: {e})") from None
    return out


def space_to_json(space: gym.Space) -> dict[str, Any]:
    """A JSON description of a Box, Discrete or MultiDiscrete action space."""
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "low": space.low.tolist(), "high": space.high.tolist(), "shape": list(space.shape)}
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, gym.spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": space.nvec.tolist()}
    raise CheckpointError(f"cannot describe action space {space!r}")


def space_from_json(doc: Mapping[str, Any]) -> gym.Space:
    kind = doc.get("type")
    if kind == "Box":
        return gym.spaces.Box(np.asarray(doc["low"], np.float32), np.asarray(doc["high"], np.float32), dtype=np.float32)
    if kind == "Discrete":
        return gym.spaces.Discrete(int(doc["n"]), start=int(doc.get("start", 0)))
    if kind == "MultiDiscrete":
        return gym.spaces.MultiDiscrete(np.asarray(doc["nvec"], dtype=np.int64))
    raise CheckpointError(f"unknown action space description {doc!r}")

"""The run directory writer: append-only CSV/JSONL that resume without duplicates, atomic files.

``RunDir(path)`` creates the directory. :meth:`RunDir.append_csv` writes the header once and
remembers the key of every row; reopening the directory (a resumed run) reads the keys back,
so a row written before a crash is never written twice. A torn last line (a crash mid-write)
is cut off on reopen. JSON, text and tensors (safetensors) are written atomically: a temporary
file in the same directory, fsync, then ``os.replace``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import threading
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load, save

__all__ = ["RunDir"]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, (np.generic,)):
        v = v.item()
    return str(v)


class _Table:
    """One append-only CSV file: its columns and the keys already written."""

    def __init__(self, path: Path, key: Sequence[str]):
        self.path = path
        self.key = tuple(key)
        self.columns: list[str] | None = None
        self.seen: set[tuple[str, ...]] = set()
        if path.exists():
            _cut_torn_tail(path)
            with path.open(newline="", encoding="utf-8") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header:
                    self.columns = header
                    missing = [k for k in self.key if k not in header]
                    if missing:
                        raise ValueError(f"{path}: key columns {missing} not in its header {header}")
                    pos = [header.index(k) for k in self.key]
                    for row in reader:
                        if len(row) == len(header):
                            self.seen.add(tuple(row[p] for p in pos))

    def append(self, rows: Iterable[Mapping[str, Any]]) -> int:
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        n = 0
        for row in rows:
            if self.columns is None:
                self.columns = list(row)
                missing = [k for k in self.key if k not in self.columns]
                if missing:
                    raise ValueError(f"{self.path.name}: key columns {missing} not in row {list(row)}")
                w.writerow(self.columns)
            unknown = [k for k in row if k not in self.columns]
            if unknown:
                raise ValueError(f"{self.path.name}: columns {unknown} are not in its header {self.columns}")
            k = tuple(_cell(row.get(c)) for c in self.key)
            if self.key and k in self.seen:
                continue
            self.seen.add(k)
            w.writerow([_cell(row.get(c)) for c in self.columns])
            n += 1
        if out.tell():
            with self.path.open("a", newline="", encoding="utf-8") as f:
                f.write(out.getvalue())
                f.flush()
        return n


def _cut_torn_tail(path: Path) -> None:
    """Drop a last line without its newline (left by a crash mid-write)."""
    with path.open("rb+") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        # Walk back to the previous newline.
        pos = size - 1
        chunk = 4096
        while pos > 0:
            start = max(0, pos - chunk)
            f.seek(start)
            data = f.read(pos - start)
            nl = data.rfind(b"\n")
            if nl >= 0:
                f.truncate(start + nl + 1)
                return
            pos = start
        f.truncate(0)


class RunDir:
    """A run directory (``runs/<name>/``); names are relative paths inside it."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self._tables: dict[str, _Table] = {}
        self._jsonl_seen: dict[str, tuple[tuple[str, ...], set]] = {}
        self._lock = threading.Lock()

    def file(self, name: str) -> Path:
        """The path of ``name`` inside the run directory (parents created)."""
        p = self.path / name
        if not p.resolve().is_relative_to(self.path.resolve()):
            raise ValueError(f"{name!r} is outside the run directory")
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def exists(self, name: str) -> bool:
        return (self.path / name).exists()

    # ------------------------------------------------------------------ append-only
    def append_csv(self, name: str, rows: Iterable[Mapping[str, Any]], key: Sequence[str] = ()) -> int:
        """Append ``rows`` to CSV ``name``; rows whose ``key`` columns were written before are skipped.

        The first row ever written fixes the columns; a later row with a column not in the header
        is an error, a missing column is left empty. Returns the number of rows written.
        """
        with self._lock:
            t = self._tables.get(name)
            if t is None:
                t = self._tables[name] = _Table(self.file(name), key)
            elif tuple(key) != t.key:
                raise ValueError(f"{name}: key {tuple(key)} differs from the key it was opened with {t.key}")
            return t.append(rows)

    def append_jsonl(self, name: str, records: Iterable[Mapping[str, Any]], key: Sequence[str] = ()) -> int:
        """Append JSON lines; with a ``key``, records whose key values were written before are skipped."""
        with self._lock:
            path = self.file(name)
            entry = self._jsonl_seen.get(name)
            if entry is None:
                seen: set = set()
                if path.exists():
                    _cut_torn_tail(path)
                    if key:
                        with path.open(encoding="utf-8") as f:
                            for line in f:
                                if line.strip():
                                    rec = json.loads(line)
                                    seen.add(tuple(json.dumps(rec.get(k)) for k in key))
                entry = self._jsonl_seen[name] = (tuple(key), seen)
            keys, seen = entry
            lines = []
            for rec in records:
                if keys:
                    k = tuple(json.dumps(rec.get(c)) for c in keys)
                    if k in seen:
                        continue
                    seen.add(k)
                lines.append(json.dumps(rec, default=_json_default) + "\n")
            if lines:
                with path.open("a", encoding="utf-8") as f:
                    f.write("".join(lines))
            return len(lines)

    # ------------------------------------------------------------------ atomic
    def write_bytes_atomic(self, name: str, data: bytes) -> Path:
        """Write ``data`` to ``name`` so that readers see the old file or the new one, never a part."""
        path = self.file(name)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return path

    def write_text_atomic(self, name: str, text: str) -> Path:
        return self.write_bytes_atomic(name, text.encode("utf-8"))

    def write_json_atomic(self, name: str, obj: Any) -> Path:
        return self.write_text_atomic(name, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")

    def read_json(self, name: str) -> Any:
        return json.loads((self.path / name).read_text(encoding="utf-8"))

    def save_tensors_atomic(
        self, name: str, tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str] | None = None
    ) -> Path:
        """Save named arrays as safetensors, atomically."""
        arrays = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
        meta = {str(k): str(v) for k, v in (metadata or {}).items()} or None
        return self.write_bytes_atomic(name, _sorted_header(save(arrays, metadata=meta)))

    def load_tensors(self, name: str) -> dict[str, np.ndarray]:
        """The arrays of a safetensors file written by :meth:`save_tensors_atomic`."""
        return load((self.path / name).read_bytes())

    def load_tensor_metadata(self, name: str) -> dict[str, str]:
        with safe_open(str(self.path / name), framework="numpy") as f:
            return dict(f.metadata() or {})


def _sorted_header(data: bytes) -> bytes:
    """The same safetensors file with its JSON header's keys sorted.

    safetensors writes the metadata map in hash order, which changes from one process to the
    next: the same tensors would give different bytes. The tensor bytes and their offsets stay
    as they are; the header is padded with spaces to 8 bytes, as the format asks.
    """
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + n :]


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serializable")

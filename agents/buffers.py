"""Experience storage: an off-policy replay ring buffer and an on-policy rollout buffer.

Both are plain numpy, float32, with every field a block of columns of ONE 2-D array, so
that sampling a minibatch is a single gather (``np.take``) whatever the number of fields,
and the learner turns it into torch with one zero-copy ``torch.from_numpy``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def _columns(fields: Mapping[str, int]) -> tuple[dict[str, slice], int]:
    cols: dict[str, slice] = {}
    start = 0
    for name, width in fields.items():
        if int(width) < 1:
            raise ValueError(f"field {name!r} has width {width}; expected >= 1")
        cols[name] = slice(start, start + int(width))
        start += int(width)
    return cols, start


def _as_rows(name: str, value: np.ndarray, n: int, width: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim == 1 and width == 1:
        arr = arr[:, None]
    elif arr.ndim > 2:
        arr = arr.reshape(arr.shape[0], -1)
    if arr.shape != (n, width):
        raise ValueError(
            f"field {name!r}: expected shape ({n}, {width}) (or ({n},) for width 1), got {np.shape(value)}"
        )
    return arr


class ReplayBuffer:
    """Uniform-sampling ring buffer sized in transitions.

    Memory: ``capacity × row_width × 4`` bytes, ``row_width`` = sum of the field widths.
    For 1e6 transitions of the MATD3 encircle agent (3 defenders, obs 16, state 20,
    act 2: obs 16 + state 20 + joint action 6 + reward 1 + next joint obs 48 + next state 20 +
    terminated 1 = 112 columns) that is 1e6 × 112 × 4 B ≈ 448 MB; for MAD3QN (obs 52,
    fields obs, action, reward, next_obs, terminated = 107 columns) 1e5 transitions ≈ 43 MB.
    The array is allocated with ``np.zeros`` (lazily committed pages), so resident memory
    grows as the buffer fills.

    Args:
        capacity: maximum number of transitions kept; the oldest are overwritten.
        fields: ordered ``name -> width`` (float32 columns per transition). Booleans and
            discrete indices are stored as float32 (exact for integers below 2**24).
    """

    def __init__(self, capacity: int, fields: Mapping[str, int]) -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.fields = {k: int(v) for k, v in fields.items()}
        self.cols, self.row_width = _columns(self.fields)
        self.data = np.zeros((self.capacity, self.row_width), dtype=np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **arrays: np.ndarray) -> None:
        """Insert a batch of W transitions at once: each field ``[W, width]`` (or ``[W]``)."""
        missing = set(self.fields) - set(arrays)
        extra = set(arrays) - set(self.fields)
        if missing or extra:
            raise ValueError(f"ReplayBuffer.add: missing fields {sorted(missing)}, unknown fields {sorted(extra)}")
        n = len(np.asarray(next(iter(arrays.values()))))
        rows = {k: _as_rows(k, v, n, self.fields[k]) for k, v in arrays.items()}
        if n > self.capacity:  # only the newest `capacity` survive
            rows = {k: v[n - self.capacity :] for k, v in rows.items()}
            n = self.capacity
        first = min(n, self.capacity - self.pos)
        for k, v in rows.items():
            c = self.cols[k]
            self.data[self.pos : self.pos + first, c] = v[:first]
            if first < n:
                self.data[: n - first, c] = v[first:]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample_rows(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``[batch_size, row_width]`` rows drawn uniformly with replacement using ``rng``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return np.take(self.data, idx, axis=0)

    def split(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Field views into a block of rows (numpy or torch) returned by ``sample_rows``."""
        return {k: rows[:, c] for k, c in self.cols.items()}

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A dict of ``[batch_size, width]`` field views of one uniform draw."""
        return self.split(self.sample_rows(batch_size, rng))

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The filled rows and the ring position, for a checkpoint."""
        return {"data": self.data[: self.size].copy(), "pos_size": np.array([self.pos, self.size], dtype=np.int64)}

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        data = np.asarray(arrays["data"], dtype=np.float32)
        pos, size = (int(x) for x in np.asarray(arrays["pos_size"]))
        if data.shape != (size, self.row_width) or size > self.capacity or not 0 <= pos < self.capacity:
            raise ValueError(
                f"replay buffer state does not fit: data {data.shape}, pos {pos}, size {size}, "
                f"capacity {self.capacity}, row width {self.row_width}"
            )
        self.data[:size] = data
        self.pos, self.size = pos, size


class RolloutBuffer:
    """Time-major on-policy storage: ``steps`` rows of ``streams`` parallel transitions.

    Each ``add`` is one time step of every stream, in the same stream order every call (a
    stream is one world, or one (world, agent) pair for a parameter-shared learner), so
    that GAE can run backwards along each stream.

    Args:
        steps: time steps kept before the buffer is full.
        streams: transitions per step (fixed for the buffer's life).
        fields: ordered ``name -> width`` of float32 columns.
    """

    def __init__(self, steps: int, streams: int, fields: Mapping[str, int]) -> None:
        if steps < 1 or streams < 1:
            raise ValueError(f"RolloutBuffer needs steps >= 1 and streams >= 1, got {steps}, {streams}")
        self.steps, self.streams = int(steps), int(streams)
        self.fields = {k: int(v) for k, v in fields.items()}
        self.cols, self.row_width = _columns(self.fields)
        self.data = np.zeros((self.steps, self.streams, self.row_width), dtype=np.float32)
        self.t = 0

    @property
    def full(self) -> bool:
        return self.t >= self.steps

    def add(self, **arrays: np.ndarray) -> None:
        """Append one time step: each field ``[streams, width]`` (or ``[streams]``)."""
        if self.full:
            raise RuntimeError("RolloutBuffer is full; consume it (update) before adding more")
        if set(arrays) != set(self.fields):
            raise ValueError(f"RolloutBuffer.add: expected fields {sorted(self.fields)}, got {sorted(arrays)}")
        for k, v in arrays.items():
            self.data[self.t, :, self.cols[k]] = _as_rows(k, v, self.streams, self.fields[k])
        self.t += 1

    def field(self, name: str) -> np.ndarray:
        """``[t, streams, width]`` view of one field over the steps filled so far."""
        return self.data[: self.t, :, self.cols[name]]

    def clear(self) -> None:
        self.t = 0

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {"data": self.data[: self.t].copy()}

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        data = np.asarray(arrays["data"], dtype=np.float32)
        if data.ndim != 3 or data.shape[0] > self.steps or data.shape[1:] != (self.streams, self.row_width):
            raise ValueError(
                f"rollout state {data.shape} does not fit ({self.steps}, {self.streams}, {self.row_width})"
            )
        self.t = data.shape[0]
        self.data[: self.t] = data


class NStepWindow:
    """Turns one-step transitions of parallel streams into n-step ones, before the replay.

    Each ``push`` is one tick of every stream (a world), in the same stream order every call.
    Once ``n`` ticks are held, ``push`` returns the oldest tick's transitions with
    ``reward = Σ_{k<m} γ^k r_k``, ``discount = γ^m`` and the ``tail`` fields (the next
    observation / state) and ``terminated`` of step ``m - 1``, where ``m ≤ n`` stops at the first
    step that ended its episode (terminated or truncated): nothing is summed across a reset.
    The TD target is then ``reward + discount · (1 − terminated) · Q'(tail)``.

    Args:
        n: horizon in ticks (>= 2; one step needs no window).
        gamma: discount per tick.
        head: fields taken from the oldest tick (observation, state, action).
        tail: fields taken from the step where the horizon ends (next observation, next state).
    """

    def __init__(self, n: int, gamma: float, head: tuple[str, ...], tail: tuple[str, ...]) -> None:
        if int(n) < 2:
            raise ValueError(f"NStepWindow needs n >= 2, got {n}")
        self.n, self.gamma = int(n), float(gamma)
        self.head, self.tail = tuple(head), tuple(tail)
        self.ticks: list[dict[str, np.ndarray]] = []

    def push(self, reward, terminated, truncated, **fields: np.ndarray) -> dict[str, np.ndarray] | None:
        """Add one tick; the n-step transitions of the tick ``n - 1`` pushes ago, or None while filling."""
        names = set(self.head) | set(self.tail)
        if set(fields) != names:
            raise ValueError(f"NStepWindow.push: expected fields {sorted(names)}, got {sorted(fields)}")
        tick = {k: np.array(v, dtype=np.float32) for k, v in fields.items()}
        tick["reward"] = np.asarray(reward, dtype=np.float32).reshape(-1)
        tick["terminated"] = np.asarray(terminated, dtype=bool).reshape(-1)
        tick["done"] = tick["terminated"] | np.asarray(truncated, dtype=bool).reshape(-1)
        if self.ticks and len(tick["reward"]) != len(self.ticks[0]["reward"]):
            raise ValueError(
                f"NStepWindow: {len(tick['reward'])} streams this tick, {len(self.ticks[0]['reward'])} before; "
                "n-step returns need the same streams every tick"
            )
        self.ticks.append(tick)
        if len(self.ticks) < self.n:
            return None
        out = self._oldest()
        self.ticks.pop(0)
        return out

    def _oldest(self) -> dict[str, np.ndarray]:
        b = len(self.ticks[0]["reward"])
        ret = np.zeros(b, dtype=np.float32)
        discount = np.zeros(b, dtype=np.float32)
        last = np.zeros(b, dtype=np.int64)
        terminated = np.zeros(b, dtype=bool)
        open_ = np.ones(b, dtype=bool)  # the horizon of this stream has not ended yet
        g = 1.0
        for k, tick in enumerate(self.ticks):
            ret += np.where(open_, np.float32(g) * tick["reward"], np.float32(0.0))
            g *= self.gamma
            discount = np.where(open_, np.float32(g), discount)
            last = np.where(open_, k, last)
            terminated = np.where(open_, tick["terminated"], terminated)
            open_ &= ~tick["done"]
        rows = np.arange(b)
        out = {k: self.ticks[0][k] for k in self.head}
        for k in self.tail:
            stacked = np.stack([t[k] for t in self.ticks])
            out[k] = stacked[last, rows]
        out.update(reward=ret, terminated=terminated.astype(np.float32), discount=discount)
        return out

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The ticks held, one array per field stacked over ticks (for a checkpoint)."""
        if not self.ticks:
            return {}
        return {k: np.stack([t[k] for t in self.ticks]) for k in self.ticks[0]}

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        if not arrays:
            self.ticks = []
            return
        need = set(self.head) | set(self.tail) | {"reward", "terminated", "done"}
        if set(arrays) != need:
            raise ValueError(f"n-step window state: expected fields {sorted(need)}, got {sorted(arrays)}")
        count = {len(np.asarray(v)) for v in arrays.values()}
        if len(count) != 1 or next(iter(count)) >= self.n:
            raise ValueError(f"n-step window state: {sorted(count)} ticks held, expected one count below {self.n}")
        t = next(iter(count))
        self.ticks = [
            {
                k: (np.asarray(v[i], dtype=bool) if k in ("terminated", "done") else np.asarray(v[i], dtype=np.float32))
                for k, v in arrays.items()
            }
            for i in range(t)
        ]

"""The run directory: append-only rows that resume without duplicates; atomic files; tensors."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from fedmarl.rundir import RunDir


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_append_csv_writes_header_once_and_skips_duplicate_keys(tmp_path):
    rd = RunDir(tmp_path / "run")
    rows = [{"world": w, "episode": e, "return": 0.5 * w + e} for w in range(2) for e in range(3)]
    assert rd.append_csv("episodes.csv", rows[:4], key=("world", "episode")) == 4
    assert rd.append_csv("episodes.csv", rows, key=("world", "episode")) == 2  # 4 already there
    got = _read_csv(rd.path / "episodes.csv")
    assert [(int(r["world"]), int(r["episode"])) for r in got] == [
        (r["world"], r["episode"]) for r in rows[:4] + rows[4:]
    ]
    assert float(got[1]["return"]) == rows[1]["return"]


def test_reopened_run_continues_without_duplicating(tmp_path):
    rows = [{"round": r, "participants": 3, "dropped": 0} for r in range(10)]
    RunDir(tmp_path).append_csv("rounds.csv", rows[:6], key=("round",))
    rd = RunDir(tmp_path)  # a resumed run replays rounds 4..9
    assert rd.append_csv("rounds.csv", rows[4:], key=("round",)) == 4
    got = _read_csv(tmp_path / "rounds.csv")
    assert [int(r["round"]) for r in got] == list(range(10))


def test_torn_last_line_is_cut_on_reopen(tmp_path):
    RunDir(tmp_path).append_csv("e.csv", [{"k": 1, "v": "a"}, {"k": 2, "v": "b"}], key=("k",))
    with open(tmp_path / "e.csv", "a") as f:
        f.write("3,c-half-writ")  # crash mid-row
    rd = RunDir(tmp_path)
    assert rd.append_csv("e.csv", [{"k": 3, "v": "c"}], key=("k",)) == 1
    assert [r["v"] for r in _read_csv(tmp_path / "e.csv")] == ["a", "b", "c"]


def test_csv_columns_are_fixed_by_the_first_row(tmp_path):
    rd = RunDir(tmp_path)
    rd.append_csv("x.csv", [{"a": 1, "b": 2}], key=("a",))
    rd.append_csv("x.csv", [{"a": 2}], key=("a",))  # missing column: empty cell
    assert _read_csv(tmp_path / "x.csv")[1] == {"a": "2", "b": ""}
    with pytest.raises(ValueError, match="not in its header"):
        rd.append_csv("x.csv", [{"a": 3, "c": 1}], key=("a",))
    with pytest.raises(ValueError, match="key"):
        rd.append_csv("x.csv", [{"a": 4}], key=("b",))


def test_append_jsonl_with_and_without_key(tmp_path):
    rd = RunDir(tmp_path)
    assert rd.append_jsonl("log.jsonl", [{"tick": 1, "x": np.float32(0.5)}, {"tick": 2}], key=("tick",)) == 2
    rd2 = RunDir(tmp_path)
    assert rd2.append_jsonl("log.jsonl", [{"tick": 2}, {"tick": 3, "arr": np.arange(2)}], key=("tick",)) == 1
    lines = [json.loads(l) for l in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [l["tick"] for l in lines] == [1, 2, 3] and lines[0]["x"] == 0.5 and lines[2]["arr"] == [0, 1]
    assert rd2.append_jsonl("free.jsonl", [{"a": 1}, {"a": 1}]) == 2


def test_atomic_writes_replace_whole_files_and_leave_no_temp(tmp_path):
    rd = RunDir(tmp_path)
    rd.write_json_atomic("summary.json", {"b": 1, "a": [1, 2]})
    rd.write_json_atomic("summary.json", {"done": True})
    assert rd.read_json("summary.json") == {"done": True}
    rd.write_text_atomic("config.toml", "x = 1\n")
    assert (tmp_path / "config.toml").read_text() == "x = 1\n"
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    with pytest.raises(ValueError, match="outside"):
        rd.write_text_atomic("../escape.txt", "no")


def test_failed_atomic_write_keeps_the_old_file(tmp_path):
    rd = RunDir(tmp_path)
    rd.write_json_atomic("s.json", {"v": 1})
    with pytest.raises(TypeError):
        rd.write_json_atomic("s.json", {"v": object()})
    assert rd.read_json("s.json") == {"v": 1}
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_tensors_round_trip_atomically(tmp_path):
    rd = RunDir(tmp_path)
    t = {
        "actor.w": np.random.default_rng(0).standard_normal((4, 3)).astype(np.float32),
        "step": np.array([7], np.int64),
    }
    rd.save_tensors_atomic("checkpoints/round_3.safetensors", t, metadata={"round": 3})
    back = rd.load_tensors("checkpoints/round_3.safetensors")
    assert set(back) == set(t)
    for k in t:
        np.testing.assert_array_equal(back[k], t[k])
        assert back[k].dtype == t[k].dtype
    assert rd.load_tensor_metadata("checkpoints/round_3.safetensors") == {"round": "3"}
    assert (tmp_path / "checkpoints/round_3.safetensors").read_bytes()[:8] != b"\x80\x04"  # not a pickle


WRITE = r"""
import sys
import numpy as np
from fedmarl.rundir import RunDir
t = {"b": np.arange(5, dtype=np.float32), "a": np.ones((2, 3)), "c": np.array([1], np.int64)}
RunDir(sys.argv[1]).save_tensors_atomic("m.safetensors", t, metadata={k: i for i, k in enumerate("uvwxyz")})
"""


def test_the_same_tensors_give_the_same_bytes_in_any_process(tmp_path):
    """safetensors writes its metadata in hash order; ours sorts it, so checkpoints of equal
    runs are equal files (the metadata has six keys: a fixed order by chance is 1 in 720)."""
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    files = []
    for i in range(3):
        subprocess.run([sys.executable, "-c", WRITE, str(tmp_path / str(i))], cwd=root, check=True)
        files.append((tmp_path / str(i) / "m.safetensors").read_bytes())
    assert files[0] == files[1] == files[2]
    rd = RunDir(tmp_path / "0")
    assert rd.load_tensor_metadata("m.safetensors") == {k: str(i) for i, k in enumerate("uvwxyz")}
    np.testing.assert_array_equal(rd.load_tensors("m.safetensors")["b"], np.arange(5, dtype=np.float32))
    assert (8 + int.from_bytes(files[0][:8], "little")) % 8 == 0  # the data starts 8-byte aligned

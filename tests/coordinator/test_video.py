"""`fedmarl eval --video`: team links recorded by state as the views take them, drawn in their
colours, written to a GIF or an MP4 that reads back; the errors said before anything runs."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from fedmarl.agents.view import ViewTracker, message_state
from fedmarl.coordinator.experiments import evaluate, video
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.policy_sources import resolve_source
from fedmarl.coordinator.runners import run_debug
from fedmarl.sim.render import LINK_COLORS, LINK_STATES, render_frame
from fedmarl.sim.video import read_video

from fedmarl import cli
from fedmarl.faults import FaultModel, FaultsConfig
from fedmarl.schema import coerce
from tests.coordinator.conftest import ROOT, TINY

# Random defenders (no torch to train), one world, short episodes: a run to evaluate in seconds.
RANDOM = [s for s in TINY if not s.startswith("learner.")] + [
    "learner.algo=random",
    "scenario.worlds=1",
    "scenario.max_steps=24",
    "run.episodes=1",
]
DEFENDERS = ["defender_0", "defender_1", "defender_2"]
TEAM = {(s, d) for s in DEFENDERS for d in DEFENDERS if s != d}  # every directed team link


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("video") / "run"
    plan = plan_new(None, RANDOM, str(out), mode="debug")
    assert run_debug(plan, show_progress=False) == 0
    return out


def _eval(run_dir, tmp_path, sets=(), episodes=1):
    ep = evaluate.prepare(run_dir, list(sets), episodes=episodes, out=tmp_path / "ev")
    rec, n = video.prepare_recorder(ep, None)
    res = evaluate.run(ep, rec)
    return ep, res, rec, n


def _states(rec) -> dict[int, dict[tuple[str, str], str]]:
    """``{tick: {(src, dst): state}}`` of a TrajectoryRecorder's links or of a LinkRecorder."""
    links = getattr(rec, "links", rec)
    return {t: {(s, d): st for s, d, st in links.at(t)} for t in links.states}


def _count(img: np.ndarray, state: str) -> int:
    rgb = tuple(int(LINK_COLORS[state][i : i + 2], 16) for i in (1, 3, 5))
    return int((img == np.array(rgb, np.uint8)).all(axis=2).sum())


def _drawn(rec, w=0, k=0, i=-1) -> set[str]:
    """The link states whose colour a frame shows outside its legend (which lists all four):
    its pixels of each colour against the same frame with no link drawn."""
    snaps, ticks = rec.snapshots(w, k), rec.ticks(w, k)
    i = i % len(snaps)
    img = render_frame(snaps[: i + 1], video.SIZE, links=rec.links.at(ticks[i]), compact=True)
    bare = render_frame(snaps[: i + 1], video.SIZE, links=[], compact=True)
    return {s for s in LINK_STATES if _count(img, s) > _count(bare, s)}


@pytest.mark.parametrize(
    "sets, state",
    [
        ([], "delivered"),
        (["faults.team.loss_p=1.0"], "lost"),
        (["faults.team.latency_ms=120"], "delayed"),  # 2.4 ticks of 50 ms: seen 3 ticks late
        (["faults.team.blackout_every_s=10.0", "faults.team.blackout_duration_s=10.0"], "partitioned"),
    ],
)
def test_every_team_link_in_the_state_its_fault_gives_and_in_its_colour(run_dir, tmp_path, sets, state):
    ep, res, rec, n = _eval(run_dir, tmp_path, sets)
    st = _states(rec)
    ticks = rec.ticks(0, 0)
    assert n == 1 and ticks == list(range(ticks[0], ticks[0] + len(ticks)))
    for t in ticks:  # every frame's tick: all six directed team links, none to the intruder
        assert set(st[t]) == TEAM, t
        assert set(st[t].values()) == {state}, t
    assert _drawn(rec) == {state}


def test_a_partition_window_cuts_the_links_across_it_only_while_it_lasts(run_dir, tmp_path):
    # defender_0 apart from the others from 0.4 s to 0.8 s (ticks 8 to 15 at 50 ms a tick).
    part = 'faults.partitions=[{groups=[["defender_0"], ["defender_1", "defender_2"]], start_s=0.4, end_s=0.8}]'
    ep, res, rec, _ = _eval(run_dir, tmp_path, [part])
    st = _states(rec)
    cut = {p for p in TEAM if "defender_0" in p}
    for t in rec.ticks(0, 0):
        for pair, s in st[t].items():
            assert s == ("partitioned" if pair in cut and 8 <= t < 16 else "delivered"), (t, pair)
    during = rec.ticks(0, 0).index(10)
    assert _drawn(rec, i=during) == {"partitioned", "delivered"}
    assert _drawn(rec, i=-1) == {"delivered"}


def test_recorded_states_are_what_the_view_shows():
    """Through a real ViewTracker under latency, jitter, loss and blackouts: `delivered` is the
    tick's message in the view at that tick, `delayed` a message that shows later, `lost` and
    `partitioned` ones that never do."""
    ents = ["a", "b", "c"]
    faults = coerce(
        FaultsConfig,
        {
            "team": {
                "latency_ms": 40,
                "jitter_ms": 40,
                "loss_p": 0.2,
                "blackout_every_s": 2.0,
                "blackout_duration_s": 0.3,
            },
            "links": [{"src": "b", "latency_ms": 0.0, "jitter_ms": 0.0}],  # b's messages on time when they arrive
        },
        "faults",
    )
    tr = ViewTracker(ents, 0, [None, "team", "team"], FaultModel(3, faults), dt=0.05, history=64)
    rec = evaluate.LinkRecorder()
    rec.attach([type("A", (), {"tracker": tr})()])
    ent = np.zeros((1, 3, 4))
    shown_at: dict[tuple[str, int], int] = {}
    T = 200
    for t in range(T):
        ent[..., 0] = t  # each tick's truth carries its tick
        tr.record(t, ent.copy(), [1, 2], [64, 64], started=np.array([t == 0]))
        view, _ = tr.view(t, ent, np.zeros(1, np.int64))
        for j, name in ((1, "b"), (2, "c")):
            shown_at.setdefault((name, int(view[0, j, 0])), t)
    st = _states(rec)
    seen = set()
    for t in range(T - 10):  # (a message of the last ticks may still be in flight)
        for (src, dst), s in st[t].items():
            assert dst == "a"
            seen.add(s)
            if s == "delivered":
                assert shown_at.get((src, t)) == t, (t, src)
            elif s == "delayed":
                assert shown_at.get((src, t), t + 1) > t, (t, src)  # (a later message may overtake it)
            else:
                assert (src, t) not in shown_at or t == 0, (t, src, s)
    assert seen == set(LINK_STATES)  # all four happen here


def test_message_state_of_each_delivery():
    from fedmarl.faults import Delivery

    assert message_state(Delivery(), 0.05, 10) == "delivered"
    assert message_state(Delivery(delay_s=0.01), 0.05, 10) == "delayed"
    assert message_state(Delivery(delay_s=0.05), 0.05, 10) == "delayed"
    assert message_state(Delivery(delay_s=0.6), 0.05, 10) == "lost"  # past the history: expired
    assert message_state(Delivery(corrupt=True), 0.05, 10) == "lost"
    assert message_state(Delivery(dropped="queue"), 0.05, 10) == "lost"
    assert message_state(Delivery(dropped="loss"), 0.05, 10) == "lost"
    assert message_state(Delivery(dropped="partition"), 0.05, 10) == "partitioned"
    assert message_state(Delivery(dropped="blackout"), 0.05, 10) == "partitioned"


def test_policy_round_of_each_source(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints" / "agents" / "u").mkdir(parents=True)
    (run / "checkpoints" / "round_000012").mkdir()
    (run / "config.toml").write_text("")
    (run / "checkpoints" / "agents" / "u" / "meta.json").write_text("{}")
    g = run / "checkpoints" / "round_000012" / "defender.safetensors"
    g.write_bytes(b"")
    assert evaluate.policy_round(resolve_source(g)) == 12
    assert evaluate.policy_round(resolve_source(run)) is None  # it kept no round
    (run / "checkpoints" / "latest.json").write_text(json.dumps({"defender": {"round": 40, "file": "x"}}))
    assert evaluate.policy_round(resolve_source(run)) == 40
    assert evaluate.policy_round(resolve_source(run / "checkpoints" / "agents")) == 40
    assert evaluate.policy_round(resolve_source(run / "checkpoints" / "agents" / "u")) == 40
    best = run / "checkpoints" / "best" / "u"
    best.mkdir(parents=True)
    (best / "meta.json").write_text("{}")
    assert evaluate.policy_round(resolve_source(best.parent)) is None  # a snapshot between rounds


def _cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "fedmarl", *args], cwd=ROOT, capture_output=True, text=True, timeout=240, **kw
    )


@pytest.mark.skipif(importlib.util.find_spec("imageio") is None, reason="imageio is not installed (fedmarl[video])")
def test_eval_video_gif_reads_back_with_its_frames(run_dir, tmp_path):
    gif = tmp_path / "x.gif"
    p = _cli("eval", str(run_dir), "--episodes", "1", "--video", str(gif), "--out", str(tmp_path / "ev"))
    assert p.returncode == 0, p.stderr
    m = re.search(r"x\.gif: 1 episodes, (\d+) frames, \d+ KiB", p.stderr)
    assert m, p.stderr
    length = int(evaluate.evaluated_rows(tmp_path / "ev")[1][0]["length"])
    every = video.default_every(0.05)
    hold = int(video.HOLD_S * video.FPS)
    written = len(range(0, length, every)) + hold  # frames up to the end, the last one held
    assert int(m.group(1)) == written
    frames = read_video(gif, fps=video.FPS)  # the held frame is one GIF frame shown for 1 s
    assert frames.shape == (written, 320, 320, 3)
    assert len(read_video(gif)) == written - hold + 1
    assert _count(frames[0], "delivered") > 20  # the GIF kept the links' exact colour


@pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is None, reason="imageio-ffmpeg is not installed")
def test_eval_video_mp4(run_dir, tmp_path):
    mp4 = tmp_path / "x.mp4"
    args = ["eval", str(run_dir), "--episodes", "2", "--video", str(mp4), "--video-every", "3"]
    p = _cli(*args, "--out", str(tmp_path / "ev"), "--set", "faults.team.loss_p=1.0")
    assert p.returncode == 0, p.stderr
    n = int(re.search(r"2 episodes, (\d+) frames", p.stderr).group(1))
    frames = read_video(mp4)
    assert frames.shape == (n, 320, 320, 3)
    # H.264 blurs colours a little: the lost links' red is there, near enough.
    red = np.array([255, 0, 0])
    assert (np.abs(frames[0].astype(int) - red).sum(axis=2) < 60).any()


@pytest.mark.parametrize(
    "flag, words",
    [
        (["--video", "x.avi"], ".gif or .mp4"),
        (["--video", "x.gif", "--video-episodes", "0"], "--video-episodes"),
        (["--video-every", "2"], "need --video"),
    ],
)
def test_bad_video_flags_exit_2_before_anything_runs(run_dir, tmp_path, capsys, flag, words):
    out = tmp_path / "ev"
    assert cli.main(["eval", str(run_dir), "--episodes", "1", "--out", str(out), *flag]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_without_imageio_the_video_fails_naming_the_extra_before_anything_runs(run_dir, tmp_path):
    out = tmp_path / "ev"
    code = (
        "import sys; sys.modules['imageio'] = None; from fedmarl import cli; "  # None: `import imageio` fails
        f"sys.exit(cli.main(['eval', {str(run_dir)!r}, '--video', 'x.gif', '--out', {str(out)!r}]))"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "pip install fedmarl[video]" in p.stderr
    assert not out.exists() and not (tmp_path / "x.gif").exists()

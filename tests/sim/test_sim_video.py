"""Videos of any PettingZoo ParallelEnv rendering rgb_array, team links in the frames,
side-by-side videos; the writer's errors."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest
from fedmarl.sim import render, video

from fedmarl import sim

needs_imageio = pytest.mark.skipif(
    importlib.util.find_spec("imageio") is None, reason="the video extra (pip install fedmarl[video]) is not installed"
)


def _gids(ax, prefix: str) -> set[str]:
    return {a.get_gid()[len(prefix) :] for a in ax.get_children() if (a.get_gid() or "").startswith(prefix)}


@needs_imageio
def test_gif_of_the_projects_parallel_env_reads_back(tmp_path):
    env = sim.make("encircle_v0", render_mode="rgb_array", n_defenders=3, max_steps=9)
    frames = list(video.rollout_frames(env, seed=3, every=4, episodes=2))
    assert len(frames) == 2 * 4  # ticks 0, 4, 8 and the last (9) of each episode
    path = video.write_video(frames, tmp_path / "a" / "ep.gif", fps=5)
    back = video.read_video(path, fps=5)
    assert back.shape == (8, 480, 480, 3)
    # Links and caption are the env's own: perfect links, every team link delivered.
    green = np.array([0x00, 0xB0, 0x50], np.uint8)
    assert (frames[-1] == green).all(axis=2).sum() > 0
    assert (back == np.stack(frames)).mean() > 0.99  # a GIF of an antialiased frame: nearly every pixel kept


def test_parallel_env_frames_draw_each_team_link_and_the_episode():
    env = sim.make("dogfight_v0", render_mode="rgb_array", n_blue=2, n_red=3, max_steps=5)
    env.reset(seed=0)
    pairs = render.team_pairs(env.core)
    assert set(pairs) == {("blue_0", "blue_1"), ("blue_1", "blue_0")} | {
        (f"red_{a}", f"red_{b}") for a in range(3) for b in range(3) if a != b
    }
    fig = render._figure((300, 300))
    ax = fig.add_subplot(1, 1, 1)
    snap = env.snapshot()
    snap["alive"] = snap["alive"].copy()
    snap["alive"][env.core.entity_index("red_2")] = False  # a shot-down fighter has no link drawn
    render.draw(ax, [snap], links=[(s, d, "lost") for s, d in pairs], caption="x")
    want = {f"{s}>{d}:lost" for s, d in pairs if "red_2" not in (s, d)}
    assert _gids(ax, "link:") == want
    assert ax.get_title() == "x"
    with pytest.raises(ValueError, match="not one of"):
        render.draw(ax, [snap], links=[("blue_0", "blue_1", "late")])
    with pytest.raises(ValueError, match="no entity"):
        render.draw(ax, [snap], links=[("blue_0", "blue_9", "lost")])


def test_compact_frames_have_few_colours_and_the_asked_size():
    env = sim.make("avoid_v0", render_mode="rgb_array", n_uavs=4, max_steps=6)
    env.reset(seed=1)
    for _ in range(5):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    links = [(s, d, "delayed") for s, d in render.team_pairs(env.core)]
    img = render.render_frame(env._history, (320, 240), links=links, caption="a\nb", compact=True)
    assert img.shape == (240, 320, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) < 256  # a GIF keeps every colour


@pytest.mark.skipif(importlib.util.find_spec("mpe2") is None, reason="mpe2 is not installed (pip install mpe2==1.2.0)")
@needs_imageio
def test_gif_of_mpe2_simple_spread(tmp_path):
    from mpe2 import simple_spread_v4

    env = simple_spread_v4.parallel_env(render_mode="rgb_array", max_cycles=4)
    path = video.write_video(video.rollout_frames(env, seed=0), tmp_path / "spread.gif")
    back = video.read_video(path)
    assert back.shape[0] >= 2 and back.shape[1:] == env.render().shape


def test_side_by_side_holds_the_shorter_and_pads_the_lower():
    a = [np.full((4, 3, 3), v, np.uint8) for v in (10, 20, 30)]
    b = [np.full((2, 5, 3), 99, np.uint8)]
    out = video.side_by_side([a, b])
    assert len(out) == 3 and out[0].shape == (4, 8, 3)
    assert (out[2][:, :3] == 30).all() and (out[2][:2, 3:] == 99).all() and (out[2][2:, 3:] == 255).all()
    lab = video.side_by_side([a, b], ["trained", "untrained"])
    assert lab[0].shape[0] == 4 + 18 and set(np.unique(lab[0][:18])) <= {0, 255}
    with pytest.raises(ValueError, match="labels"):
        video.side_by_side([a, b], ["one"])


@needs_imageio
def test_stack_command_keeps_each_videos_timing(tmp_path):
    red, blue = np.zeros((16, 16, 3), np.uint8), np.zeros((16, 16, 3), np.uint8)
    red[..., 0], blue[..., 2] = 255, 255
    video.write_video([red] * 5 + [blue], tmp_path / "a.gif")  # five equal frames: one, shown 0.5 s
    video.write_video([blue, red], tmp_path / "b.gif")
    assert len(video.read_video(tmp_path / "a.gif")) == 2
    out = tmp_path / "ab.gif"
    p = subprocess.run(
        [sys.executable, "-m", "fedmarl.sim.video", "stack", str(tmp_path / "a.gif"), str(tmp_path / "b.gif")]
        + ["--label", "a", "--label", "b", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    f = video.read_video(out, fps=video.DEFAULT_FPS)
    assert f.shape == (6, 18 + 16, 32, 3)
    left, right = f[:, 18:, :16], f[:, 18:, 16:]
    assert [int(x[..., 0].mean()) for x in left] == [255] * 5 + [0]
    assert [int(x[..., 2].mean()) for x in right] == [255] + [0] * 5  # b's red held to the end
    assert video.main(["stack", str(tmp_path / "missing.gif"), "--out", str(out)]) == 2
    assert video.main(["stack", str(tmp_path / "a.gif"), "--seconds", "0.3", "--out", str(out)]) == 0
    assert video.read_video(out, fps=video.DEFAULT_FPS).shape[0] == 3


@needs_imageio
def test_writer_errors(tmp_path, monkeypatch):
    with pytest.raises(video.VideoError, match=".gif or .mp4"):
        video.check_writer(tmp_path / "x.webm")
    with pytest.raises(ValueError, match="no frames"):
        video.write_video([], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="shape"):
        video.write_video([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)], tmp_path / "x.gif")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(video.VideoError, match="pip install imageio-ffmpeg"):
        video.check_writer(tmp_path / "x.mp4")
    monkeypatch.setitem(sys.modules, "imageio", None)
    with pytest.raises(video.VideoError, match=r"pip install fedmarl\[video\]"):
        video.check_writer(tmp_path / "x.gif")


def test_import_of_the_video_module_stays_light():
    code = (
        "import sys; from fedmarl.sim import video; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'zenoh', 'imageio', 'matplotlib')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_trail_and_camera_of_a_video_frame():
    env = sim.make("encircle_v0", render_mode="rgb_array", max_steps=30)
    env.reset(seed=2)
    for _ in range(25):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    snaps = env._history
    fig = render._figure((300, 300))
    ax = fig.add_subplot(1, 1, 1)
    x0, y0, x1, y1 = view = render.extent(snaps)
    render.draw(ax, snaps, trail=5, bounds=view)
    seg = [np.column_stack(ln.get_data()) for ln in ax.lines if ln.get_gid() == "trail:defender_0"]
    assert len(seg) == 1 and len(seg[0]) == 6  # the last 5 ticks' moves
    assert ax.get_xlim() == (x0, x1) and ax.get_ylim() == (y0, y1)
    assert np.isclose(x1 - x0, y1 - y0)  # square
    pos = np.concatenate([s["pos"] for s in snaps])
    assert (pos >= [x0, y0]).all() and (pos <= [x1, y1]).all()
    arena = snaps[-1]["arena"]
    assert x1 - x0 <= 1.03 * (arena[2] - arena[0]) + 1e-9

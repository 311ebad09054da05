"""Videos of episodes: frames to a GIF or an MP4 through imageio, for any PettingZoo ParallelEnv.

    from fedmarl import sim
    from fedmarl.sim import video

    env = sim.make("encircle_v0", render_mode="rgb_array")
    video.write_video(video.rollout_frames(env, seed=0), "episode.gif")

`write_video` takes RGB frames (`[H, W, 3]` uint8, e.g. `env.render()` of any ParallelEnv made
with `render_mode="rgb_array"`) and writes `.gif` through imageio's Pillow plugin or `.mp4`
through imageio-ffmpeg. imageio is an optional dependency (`pip install fedmarl[video]`);
`check_writer` says before anything runs whether a path can be written, and why not.

`side_by_side` puts videos next to each other, each under a label, the shorter ones holding
their last frame; `python -m fedmarl.sim.video stack A.gif B.gif --label a --label b --out C.gif
[--seconds S]` does it to files (and cuts the result after S seconds).

Imports numpy only at import; imageio and Pillow when something is written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

SUFFIXES = (".gif", ".mp4")
DEFAULT_FPS = 10.0
INSTALL = "pip install fedmarl[video]"


class VideoError(ValueError):
    """A video path this installation cannot write (its suffix, or a missing package)."""


def check_writer(path) -> str:
    """The format of `path` (``gif`` or ``mp4``) if it can be written here, else `VideoError`."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise VideoError(f"{path}: a video is .gif or .mp4, not {suffix or 'no suffix'!r}")
    try:
        import imageio  # noqa: F401  # lazy: imageio, the optional video extra: is it there?
    except ImportError:
        raise VideoError(f"{path}: writing a video needs imageio: {INSTALL}") from None
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401  # lazy: the optional video extra: is it there?
        except ImportError:
            raise VideoError(
                f"{path}: an .mp4 needs imageio-ffmpeg (pip install imageio-ffmpeg, or {INSTALL}); or write a .gif"
            ) from None
    else:
        try:
            import PIL  # noqa: F401  # lazy: Pillow: is it there?
        except ImportError:
            raise VideoError(f"{path}: a .gif needs Pillow: pip install pillow") from None
    return suffix[1:]


def _rgb(frame) -> np.ndarray:
    f = np.asarray(frame)
    if f.ndim != 3 or f.shape[2] not in (3, 4):
        raise ValueError(f"expected RGB frames [H, W, 3], got shape {f.shape}")
    return np.ascontiguousarray(f[..., :3].astype(np.uint8, copy=False))


def write_video(frames: Iterable[np.ndarray], path, fps: float = DEFAULT_FPS) -> Path:
    """Write RGB frames (all of one size) to `path` (.gif or .mp4, parents made); returns the path.

    A GIF keeps every frame's exact colours when a frame has at most 256 of them (frames drawn
    with ``render_frame(..., antialiased=False)`` have a few dozen) and loops forever; an MP4
    is H.264 at `fps`, its sides padded up to a multiple of 16 by imageio-ffmpeg.
    """
    kind = check_writer(path)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    it = iter(frames)
    first = next(it, None)
    if first is None:
        raise ValueError(f"{path}: no frames to write")
    first = _rgb(first)

    def checked() -> Iterator[np.ndarray]:
        yield first
        for f in it:
            f = _rgb(f)
            if f.shape != first.shape:
                raise ValueError(f"{path}: a frame of shape {f.shape} after frames of {first.shape}")
            yield f

    import imageio.v3 as iio  # lazy: imageio, the optional video extra, only when a video is written

    if kind == "gif":
        # Pillow turns each RGB frame into a palette image; frames of few colours stay exact.
        iio.imwrite(path, list(checked()), extension=".gif", plugin="pillow", duration=1000.0 / fps, loop=0)
    else:
        import imageio.v2 as iio2  # lazy: imageio, the optional video extra, only when a video is written

        with iio2.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=16) as w:
            for f in checked():
                w.append_data(f)
    return path


def read_video(path, fps: float | None = None) -> np.ndarray:
    """All frames of a GIF or MP4 as `[T, H, W, 3]` uint8 (for tests and `stack`).

    A GIF stores a run of equal frames as one frame shown longer; with `fps`, each frame of a
    GIF is repeated for as many frames of `fps` as it is shown (so its timing survives a
    `side_by_side`); without, each stored frame comes once.
    """
    import imageio.v3 as iio  # lazy: imageio, the optional video extra, only when a video is read

    path = Path(path)
    if path.suffix.lower() != ".gif":
        return np.stack(list(iio.imiter(path, plugin="FFMPEG")))[..., :3]
    frames = iio.imread(path, index=None, plugin="pillow", mode="RGB")[..., :3]
    if fps is None:
        return frames
    reps = []
    for i in range(len(frames)):
        ms = float(iio.immeta(path, index=i, plugin="pillow").get("duration") or 1000.0 / fps)
        reps.append(max(1, round(ms * fps / 1000.0)))
    return np.repeat(frames, reps, axis=0)


def rollout_frames(
    env,
    policy=None,
    episodes: int = 1,
    seed: int | None = None,
    every: int = 1,
    max_steps: int | None = None,
) -> Iterator[np.ndarray]:
    """`env.render()` every `every` steps of `episodes` episodes of a PettingZoo ParallelEnv.

    Args:
        env: a ParallelEnv made with ``render_mode="rgb_array"``.
        policy: ``policy(agent, observation) -> action``; default: a sample of the agent's action space.
        seed: the first reset's seed (later episodes reset without one, as the env continues).
        every: steps between frames; each episode's first and last frame are always given.
        max_steps: stop an episode after this many steps (default: when the env ends it).
    """
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(f"rollout_frames needs an env made with render_mode='rgb_array', not {env.render_mode!r}")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    for k in range(episodes):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        yield _rgb(env.render())
        steps, shown = 0, 0
        while env.agents and (max_steps is None or steps < max_steps):
            act = {a: (policy(a, obs[a]) if policy else env.action_space(a).sample()) for a in env.agents}
            obs, *_ = env.step(act)
            steps += 1
            if steps % every == 0:
                shown = steps
                yield _rgb(env.render())
        if shown != steps:
            yield _rgb(env.render())


def _label_strip(width: int, text: str, height: int = 18) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont  # lazy: Pillow, only when a label is drawn

    im = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(im)
    font = ImageFont.load_default(size=height - 5)
    w = draw.textlength(text, font=font)
    draw.text(((width - w) / 2, 1), text, fill="black", font=font)
    # Two colours only: the label adds nothing to the frames' palette but black and white.
    return np.where(np.asarray(im)[..., :1] < 128, 0, 255).repeat(3, axis=2).astype(np.uint8)


def side_by_side(videos: Sequence[Sequence[np.ndarray]], labels: Sequence[str] | None = None) -> list[np.ndarray]:
    """Frames of `videos` next to each other, left to right, each under its label (if given).

    The videos may differ in length (a shorter one holds its last frame) and in height (padded
    white at the bottom).
    """
    vids = [[_rgb(f) for f in v] for v in videos]
    if not vids or any(not v for v in vids):
        raise ValueError("side_by_side needs at least one video, each of at least one frame")
    if labels is not None and len(labels) != len(vids):
        raise ValueError(f"{len(labels)} labels for {len(vids)} videos")
    H = max(v[0].shape[0] for v in vids)
    strips = [_label_strip(v[0].shape[1], lab) for v, lab in zip(vids, labels)] if labels else None
    out = []
    for t in range(max(len(v) for v in vids)):
        cols = []
        for i, v in enumerate(vids):
            f = v[min(t, len(v) - 1)]
            if f.shape[0] < H:
                f = np.concatenate([f, np.full((H - f.shape[0],) + f.shape[1:], 255, np.uint8)])
            cols.append(np.concatenate([strips[i], f]) if strips else f)
        out.append(np.concatenate(cols, axis=1))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fedmarl.sim.video", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="verb", required=True)
    s = sub.add_parser("stack", help="put videos side by side, each under a label")
    s.add_argument("videos", nargs="+", metavar="VIDEO")
    s.add_argument("--label", action="append", help="one per video, in order")
    s.add_argument("--out", required=True, metavar="PATH", help=".gif or .mp4")
    s.add_argument("--fps", type=float, default=DEFAULT_FPS)
    s.add_argument("--seconds", type=float, help="end the video after this long (default: when the longest ends)")
    args = p.parse_args(argv)
    try:
        check_writer(args.out)
        for v in args.videos:
            if not Path(v).is_file():
                raise VideoError(f"{v}: no such file")
        frames = side_by_side([read_video(v, fps=args.fps) for v in args.videos], args.label)
        if args.seconds is not None:
            if not args.seconds > 0:
                raise VideoError(f"--seconds must be > 0, got {args.seconds}")
            frames = frames[: max(1, round(args.seconds * args.fps))]
        write_video(frames, args.out, fps=args.fps)
    except (VideoError, ValueError) as exc:
        print(f"video: {exc}", file=sys.stderr)
        return 2
    print(f"video: {args.out} ({len(frames)} frames, {Path(args.out).stat().st_size / 1024:.0f} KiB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

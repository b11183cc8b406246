"""Videos of an episode from the environment's ``rgb_array`` frames, with the chosen controller and the speed
written on each frame.

There is one frame for the start and one after every coordinator step (the environment's vehicles are
synchronised for drawing once per coordinator step), so a ``K``-step episode gives ``K + 1`` frames. GIF is
encoded with Pillow, MP4 (H.264) with imageio-ffmpeg, in memory, then written atomically.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hctrl_sumo.errors import ConfigError
from hctrl_sumo.eval.figures import display_name
from hctrl_sumo.eval.rollout import EpisodeRecord, rollout_policies
from hctrl_sumo.fileio import atomic_open, check_file

VIDEO_SUFFIXES = (".gif", ".mp4")
TEXT_BAND_PX = 46  # height of the dark band at the top of each frame that carries the text


def check_video_path(out: str | Path) -> Path:
    """``out`` as a path, checked to end with ``.gif`` or ``.mp4`` and to be writable
    (:func:`~hctrl_sumo.fileio.check_file`).

    :raises ConfigError: another suffix, or ``out`` is a folder.
    :raises OutputError: no file can be written there (the path and the system's reason).
    """
    path = Path(out)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"{path}: video output must end with {' or '.join(VIDEO_SUFFIXES)}")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a file")
    return check_file(path)


def frame_caption(trace: EpisodeRecord, k: int) -> tuple[str, str]:
    """The two text lines of frame ``k``: time, speed and progress; the controller chosen next (or the outcome).

    :param trace: a rendered episode.
    :param k: frame index, 0 (start) to ``trace.steps``.
    """
    v = float(trace.ego[k, 2])
    first = (f"{display_name(trace.policy)}  t = {trace.t[k]:4.1f} s  v = {v:4.1f} m/s  "
             f"progress {100 * trace.progress[k]:3.0f} %")
    if k < trace.steps:
        c = int(trace.controllers[k])
        if c >= 0:
            second = f"chooses {trace.controller_names[c]} (v_ref {trace.v_refs[c]:g} m/s)"
        else:
            second = "driven by SUMO's driver model"
    else:
        second = f"end: {trace.outcome}"
    return first, second


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow before 10.1 has only the fixed bitmap font
        return ImageFont.load_default()


def annotate(frame: np.ndarray, lines: tuple[str, ...]) -> np.ndarray:
    """``frame`` (H, W, 3 uint8) with ``lines`` written in white on a dark band across its top."""
    image = Image.fromarray(np.ascontiguousarray(frame[..., :3]).astype(np.uint8))
    draw = ImageDraw.Draw(image, "RGBA")
    draw.rectangle([0, 0, image.width, TEXT_BAND_PX], fill=(0, 0, 0, 170))
    font = _font(16)
    for i, text in enumerate(lines):
        draw.text((8, 4 + 20 * i), text, fill=(255, 255, 255, 255), font=font)
    return np.asarray(image)


def annotated_frames(trace: EpisodeRecord) -> list[np.ndarray]:
    """The trace's frames with :func:`frame_caption` written on each.

    :raises ConfigError: the trace was not rendered.
    """
    if len(trace.frames) != trace.steps + 1:
        raise ConfigError(f"episode of '{trace.policy}' has {len(trace.frames)} frames for {trace.steps} steps; "
                          "trace it with render=True")
    return [annotate(f, frame_caption(trace, k)) for k, f in enumerate(trace.frames)]


def write_video(frames: list[np.ndarray], out: str | Path, fps: float = 2.0) -> Path:
    """Write ``frames`` as a GIF (looping) or an MP4 to ``out``, atomically.

    :param frames: (H, W, 3) uint8 images, all the same size.
    :param out: ``.gif`` or ``.mp4``.
    :param fps: frames per second (default 2, i.e. the episode at twice real time at 1 Hz coordinator steps).
    :raises ConfigError: a bad suffix, no frames, or a non-positive ``fps``.
    """
    path = check_video_path(out)
    if not frames:
        raise ConfigError(f"{path}: no frames to write")
    if not (fps > 0 and math.isfinite(fps)):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    if path.suffix.lower() == ".gif":
        data = iio.imwrite("<bytes>", frames, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        # H.264 in yuv420p plays everywhere; 8-pixel blocks keep the env's 600 x 600 frames unscaled.
        data = iio.imwrite("<bytes>", frames, extension=".mp4", plugin="FFMPEG", fps=fps, codec="libx264",
                           pixelformat="yuv420p", macro_block_size=8, quality=8)
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return path


def render_episode(scenario: str, policy: str, seed: int, out: str | Path, dataset_dir: str | Path | None = None,
                   agents: str | None = None, duration: float | None = None, fps: float = 2.0,
                   progress: bool = False, env_config: Mapping[str, Any] | None = None) -> tuple[Path, EpisodeRecord]:
    """Run ``policy`` on the seeded episode (test split) and write its annotated video to ``out``.

    :param out: ``.gif`` or ``.mp4``.
    :param fps: frames per second of the video.
    :param duration: episode time limit (s), the env's default when ``None``.
    :param progress: show the episode's progress on stderr.
    :param env_config: env config keys over the scenario's (``controllers``: another bank).
    :return: the path written and the episode's trace.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    path = check_video_path(out)
    if not (fps > 0 and math.isfinite(fps)):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    # Frames are drawn off screen; without a display SDL would otherwise probe for one and complain on stderr.
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    (trace,) = rollout_policies(scenario, [policy], seed, dataset_dir, agents, duration, render=True,
                              progress=progress, env_config=env_config)
    return write_video(annotated_frames(trace), path, fps=fps), trace

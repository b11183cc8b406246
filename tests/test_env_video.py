"""The coordinator env as gymnasium's and highway-env's tools use it: registered on ``import hctrl_sumo``, videos
recorded with gymnasium's RecordVideo at real time, nothing printed by SUMO's or SDL's plumbing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import pytest
from gymnasium.wrappers import RecordVideo

import hctrl_sumo  # noqa: F401  (registers the hctrl/ ids)

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "XDG_RUNTIME_DIR",
                                                            "SDL_VIDEODRIVER")}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                          env={**env, "PYTHONPATH": str(ROOT)})


def test_import_hctrl_sumo_registers_the_ids():
    run = _run("import gymnasium, hctrl_sumo\n"
               "print(sorted(k for k in gymnasium.registry if k.startswith('hctrl/')))\n")
    assert run.stdout == "['hctrl/INTERACTION-v0', 'hctrl/Intersection-v0', 'hctrl/Roundabout-v0']\n", run.stderr


def _episode(env: gym.Env) -> int:
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(3)
        steps += 1
        done = terminated or truncated
    env.close()
    return steps


def _video(folder: Path) -> tuple[int, float]:
    (path,) = folder.glob("*.mp4")
    reader = imageio.get_reader(path)
    fps = float(reader.get_meta_data()["fps"])
    frames = sum(1 for _ in reader)
    reader.close()
    return frames, fps


@pytest.mark.parametrize("substeps", [False, True], ids=["RecordVideo", "with highway-env's hook"])
def test_recorded_video_plays_at_real_time(tmp_path, substeps):
    """Videos used to play 5-10x too fast: 10 fps declared, highway-env's 2 or 20 on reset, one frame a second."""
    env = gym.make("hctrl/Roundabout-v0", config={"duration": 3.0}, render_mode="rgb_array")
    video = RecordVideo(env, str(tmp_path), episode_trigger=lambda episode: True, disable_logger=True)
    if substeps:
        env.unwrapped.set_record_video_wrapper(video)
    steps = _episode(video)
    frames, fps = _video(tmp_path)
    per_second = 10 if substeps else 1  # the env's simulation and coordinator (policy) frequencies
    assert fps == per_second and frames == 1 + steps * per_second  # the first state, then each step's states
    assert steps == 3  # frames / fps is the episode's 3 s of simulated time, plus its first frame


def test_the_gymnasium_checker_on_two_envs_prints_nothing_of_sumo_or_sdl():
    """Two simulations in one process (the second through traci) and off-screen rendering used to print
    " Retrying in 1 seconds" and "error: XDG_RUNTIME_DIR is invalid or not set in the environment."."""
    run = _run(
        "import warnings\n"
        "import gymnasium as gym, hctrl_sumo\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "warnings.simplefilter('ignore')\n"
        "envs = [gym.make(i, config={'duration': 3.0}, render_mode='rgb_array')\n"
        "        for i in ('hctrl/Roundabout-v0', 'hctrl/Intersection-v0')]\n"
        "for env in envs:\n"
        "    check_env(env.unwrapped)\n"
        "for env in envs:\n"
        "    env.close()\n"
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout == "" and run.stderr == ""

"""Evaluations and sweeps on a real Ray: a two-node cluster on loopback (tests/ray_cluster.py), started once.

The same bytes as the local engine, a worker killed mid-episode, a sweep killed and resumed, and bad input.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hctrl_sumo.cli import main
from ray_cluster import REPO, LoopbackCluster, actor_pids, child_env, free_port

TINY = "tiny_env:Crossing-v0"
RESULTS = ("results.md", "results.csv", "results.json")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    c = LoopbackCluster()
    try:
        yield c.start()
    finally:
        c.stop()


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _journal_episodes(out: Path) -> dict[str, list[int]]:
    found = {}
    for path in sorted((out / "episodes").glob("*.jsonl")):
        lines = path.read_text().split("\n")[:-1]  # whole lines only: the evaluation may be writing one
        if lines:
            found[json.loads(lines[0])["policy"]] = [json.loads(ln)["episode"] for ln in lines[1:]]
    return found


def _python(code: str, *args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], env=child_env(), cwd=REPO,
                            start_new_session=True, **kwargs)


# 3 policies x 4 episodes of the tiny env, 2 at once; an env step takes 50 ms, so an episode lasts about 1 s.
TINY_EVALUATION = """
import functools, sys
from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env
from hctrl_sumo.agents.policies import make_policies
from hctrl_sumo.eval.evaluate import evaluate

def remote(cfg):
    return SubprocessEnv(functools.partial(make_env, "tiny_env:Crossing-v0", {"duration": 20.0, "split": "test",
                                                                          "step_seconds": 0.05, **cfg}))

if __name__ == "__main__":
    out, engine, address = sys.argv[1], sys.argv[2], (sys.argv[3] if len(sys.argv) > 3 else None)
    probe = remote({})
    policies = make_policies("cilqr:0,cilqr:4,random", probe.observation_space, probe.action_space,
                             {0.0: 0, 2.0: 1, 4.0: 2})
    probe.close()
    evaluate(remote, policies, 4, 30, out, progress=False, jobs=2, engine=engine, address=address)
"""


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny evaluation with the local engine, the reference for the Ray runs."""
    out = tmp_path_factory.mktemp("local") / "out"
    plain = _python(TINY_EVALUATION, str(out), "local", stderr=subprocess.PIPE, text=True)
    assert plain.wait(timeout=240) == 0, plain.stderr.read()
    return out


def test_evaluation_across_two_nodes_writes_the_bytes_of_the_local_engine(cluster, local_run, tmp_path):
    out = tmp_path / "ray"
    run = _python(TINY_EVALUATION, str(out), "ray", cluster.address, stderr=subprocess.PIPE, text=True)
    assert run.wait(timeout=240) == 0, run.stderr.read()
    assert _journal_episodes(out) == {name: [0, 1, 2, 3] for name in ("cilqr:0", "cilqr:4", "random")}
    assert set(_tree(out)) == {*RESULTS, *(f"episodes/{p.name}" for p in (out / "episodes").iterdir())}
    assert _tree(out) == _tree(local_run)


def test_a_worker_killed_mid_episode_runs_its_episode_again_once(cluster, local_run, tmp_path):
    killed_out = tmp_path / "killed"
    proc = _python(TINY_EVALUATION, str(killed_out), "ray", cluster.address, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 180
    try:
        while time.monotonic() < deadline and proc.poll() is None and killed is None:
            journaled = sum(map(len, _journal_episodes(killed_out).values())) if killed_out.is_dir() else 0
            running = actor_pids("ray::EpisodeRunner.run")
            if journaled >= 1 and running:
                killed = running[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert killed is not None, "no episode was running to kill"
    assert proc.returncode == 0, err
    assert not Path(f"/proc/{killed}").exists() or _state(killed) == "Z"
    assert _journal_episodes(killed_out) == {name: [0, 1, 2, 3] for name in ("cilqr:0", "cilqr:4", "random")}
    assert _tree(killed_out) == _tree(local_run)


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


_TINY_SWEEP = """
import sys
from hctrl_sumo.agents.runspec import RunSpec
from hctrl_sumo.eval.sweep import run_sweep

SPEC = RunSpec(hidden_layers=(16, 16), learning_starts=30, buffer_size=500, batch_size=16, checkpoint_every=30,
               eval_every=60, eval_episodes=2, target_update_interval=30)
if __name__ == "__main__":
    run_sweep({tiny!r}, {{"duration": 10.0, "step_seconds": 0.02}}, SPEC, ["learning_rate=1e-3,5e-4"], "0-1", 120,
              sys.argv[1], engine="ray", address=sys.argv[2], episodes=2, progress=False)
"""


def test_a_killed_sweep_resumes_without_running_a_trial_again(cluster, tmp_path):
    out = tmp_path / "sweep"
    code = _TINY_SWEEP.format(tiny=TINY)
    proc = _python(code, str(out), cluster.address, stderr=subprocess.PIPE, text=True)
    trials = out / "trials"
    finished, partial = {}, {}
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            models = {p.parent: p.stat().st_mtime_ns for p in trials.glob("*/seed*/model.zip")}
            ckpts = {p.parent.parent: json.loads(p.read_text())["num_timesteps"]
                     for p in trials.glob("*/seed*/checkpoints/latest.json")}
            started = {k: v for k, v in ckpts.items() if k not in models and 0 < v < 120}
            if models and started:
                finished, partial = models, started
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert finished and partial, "the sweep was not caught with one trial finished and one half way"
    assert not (out / "sweep.json").exists()
    resumed = _python(code, str(out), cluster.address, stderr=subprocess.PIPE, text=True)
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()
    summary = json.loads((out / "sweep.json").read_text())
    assert len(summary["trials"]) == 4 and {t["seed"] for t in summary["trials"]} == {0, 1}
    for folder, mtime in finished.items():  # finished trials were not trained again
        assert (folder / "model.zip").stat().st_mtime_ns == mtime
        assert len((folder / "command.txt").read_text().splitlines()) == 1
    for folder, steps in partial.items():  # the interrupted ones went on from their checkpoint
        starts = sorted(int(p.name[4:].split(".")[0]) for p in (folder / "monitor").iterdir())
        assert starts[0] == 0 and len(starts) == 2 and starts[1] >= steps
        assert len((folder / "command.txt").read_text().splitlines()) == 2
    for folder in trials.glob("*/seed*"):
        assert _eval_steps(folder) == [60, 120]
    best = json.loads((out / "best" / "best.json").read_text())
    assert best["trial"] == summary["best"] and (out / "best" / "model.zip").is_file()
    assert (out / "sweep.md").read_text().count("| yes |") == 1


def _eval_steps(folder: Path) -> list[int]:
    return [int(line.split(",")[0]) for line in (folder / "evaluations.csv").read_text().splitlines()[1:]]


# ---- bad input: one line, exit 2, nothing written (no cluster needed) ----

def _one_line_exit_2(capsys, argv, out, message):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_unreachable_address_is_one_line(tmp_path, capsys):
    port = free_port()
    out = tmp_path / "e"
    _one_line_exit_2(capsys, ["evaluate", "--scenario", "intersection", "--policies", "random", "--out", str(out),
                              "--engine", "ray", "--address", f"127.0.0.1:{port}"], out,
                     f"--address 127.0.0.1:{port}: no Ray cluster answers there")
    _one_line_exit_2(capsys, ["sweep", "--scenario", "intersection", "--grid", "gamma=0.9,0.95", "--seeds", "0-1",
                              "--timesteps", "100", "--out", str(out), "--engine", "ray",
                              "--address", f"ray://127.0.0.1:{port}"], out, "no Ray cluster answers there")


@pytest.mark.parametrize(("grid", "seeds", "message"), [
    ("gamm=0.9,0.95", "0-1", "--grid: unknown key 'gamm'"),
    ("learning_rate=fast,1e-4", "0-1", "--grid.learning_rate: expected a number, got 'fast'"),
    ("batch_size=32,0.5", "0-1", "--grid.batch_size: expected an integer, got 0.5"),
    ("gamma=0.9,0.9", "0-1", "--grid gamma: value 0.9 given twice"),
    ("gamma=0.9", "3-1", "--seeds 3-1: the range 3-1 ends before it starts"),
    ("gamma=0.9", "x", "--seeds 'x': expected A-B, A or A,B,C"),
])
def test_bad_sweep_input_is_one_line(tmp_path, capsys, grid, seeds, message):
    out = tmp_path / "s"
    _one_line_exit_2(capsys, ["sweep", "--scenario", "intersection", "--grid", grid, "--seeds", seeds,
                              "--timesteps", "100", "--out", str(out)], out, message)


_WITHOUT_RAY = ("import sys; sys.modules['ray'] = None\n"  # as if Ray were not installed: `import ray` fails
                "from hctrl_sumo.cli import main; sys.exit(main(sys.argv[1:]))")


@pytest.mark.parametrize("command", [
    ["evaluate", "--scenario", "intersection", "--policies", "random"],
    ["sweep", "--scenario", "intersection", "--grid", "gamma=0.9,0.95", "--seeds", "0-1", "--timesteps", "100"],
])
def test_engine_ray_without_ray_says_how_to_install_it(tmp_path, command):
    out = tmp_path / "o"
    done = subprocess.run([sys.executable, "-c", _WITHOUT_RAY, *command, "--out", str(out), "--engine", "ray"],
                          env=child_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == ('hctrl: error: --engine ray needs Ray, which is not installed: '
                           'pip install "hctrl-sumo[ray]"\n')
    assert not out.exists()

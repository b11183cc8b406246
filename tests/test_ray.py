"""Evaluations and sweeps on a real Ray: a two-node cluster on loopback (tests/ray_cluster.py), started once.

The bundled roundabout evaluated across both nodes writes the local engine's bytes after Ctrl-C, a rerun and a
worker killed mid-episode; a sweep killed and resumed; bad input. The cluster is joined with ``--address auto``
(RAY_ADDRESS), ``ray://HOST:PORT`` (the Ray client) and ``HOST:PORT``.
"""

from __future__ import annotations

import contextlib
import functools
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
def starting_cluster():
    c = LoopbackCluster().start_in_background()
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def cluster(starting_cluster):
    return starting_cluster.started()


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _journal_episodes(out: Path) -> dict[str, list[int]]:
    found = {}
    for path in sorted((out / "episodes").glob("*.jsonl")):
        lines = path.read_text().split("\n")[:-1]  # whole lines only: the evaluation may be writing one
        if lines:
            found[json.loads(lines[0])["policy"]] = [json.loads(ln)["episode"] for ln in lines[1:]]
    return found


def _journaled(out: Path) -> int:
    return sum(map(len, _journal_episodes(out).values())) if (out / "episodes").is_dir() else 0


def _python(code: str, *args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], env=kwargs.pop("env", child_env()), cwd=REPO,
                            start_new_session=True, **kwargs)


# `hctrl` as a user runs it, in a session of its own; SIGINT as in a terminal, even where this test runs with it
# ignored (a background job inherits that, and Python would keep ignoring it)
HCTRL = "import sys; from hctrl_sumo.cli import main; sys.exit(main(sys.argv[1:]))"
SIGINT_AS_IN_A_TERMINAL = functools.partial(signal.signal, signal.SIGINT, signal.SIG_DFL)


def _hctrl(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    return _python(HCTRL, *args, env=env or child_env(), preexec_fn=SIGINT_AS_IN_A_TERMINAL,
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


POLICIES = ("cilqr:3", "random")
EPISODES = 4


def _evaluation(out: Path, config: Path) -> list[str]:
    """The bundled roundabout with SUMO and the real planners: 2 policies x 4 episodes of 10 simulated seconds."""
    return ["evaluate", "--scenario", "roundabout", "--policies", ",".join(POLICIES), "--episodes", str(EPISODES),
            "--env-config", str(config), "--no-progress", "--out", str(out)]


@pytest.fixture(scope="module")
def short_episodes(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "short.toml"
    path.write_text("duration = 10.0\n")
    return path


@pytest.fixture(scope="module")
def local_run(starting_cluster, short_episodes, tmp_path_factory) -> dict[str, bytes]:
    """The evaluation with the local engine (2 threads): the files every Ray run must write byte for byte. It runs
    while the cluster's nodes start."""
    out = tmp_path_factory.mktemp("local") / "out"
    assert main([*_evaluation(out, short_episodes), "--jobs", "2"]) == 0
    tree = _tree(out)
    assert set(tree) == {*RESULTS, *(f"episodes/{p.name}" for p in (out / "episodes").iterdir())}
    return tree


def _follow(proc: subprocess.Popen, cluster: LoopbackCluster, act=None, timeout: float = 300) -> set[int]:
    """Wait for ``proc``, calling ``act()`` every 50 ms until it returns True; the nodes seen running episodes."""
    nodes: set[int] = set()
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        nodes |= cluster.nodes_of(actor_pids("ray::EpisodeRunner"))
        if act is not None and act():
            act = None
        time.sleep(0.05)
    return nodes


def _finish(proc: subprocess.Popen, timeout: float = 60) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_ctrl_c_keeps_the_finished_episodes_and_the_same_command_resumes_across_two_nodes(
        local_run, cluster, short_episodes, tmp_path):  # local_run first: it runs while the nodes start
    """``--address auto`` joins the cluster RAY_ADDRESS names. Ctrl-C ends the run as it ends a local one; the same
    command, through the Ray client (``ray://``) this time, goes on, on both nodes, through an actor SIGKILLed by its
    pid mid-episode, to the local engine's bytes."""
    out = tmp_path / "ray"
    command = [*_evaluation(out, short_episodes), "--engine", "ray", "--address", "auto"]
    env = {**child_env(), "RAY_ADDRESS": cluster.address}
    proc = _hctrl(*command, env=env)
    interrupted_at: list[float] = []

    frozen: list[int] = []

    def interrupt() -> bool:
        if _journaled(out) < 1:
            return False
        # the episodes are short: frozen, none can finish between this look and the Ctrl-C landing
        for pid in actor_pids("ray::EpisodeRunner"):
            os.kill(pid, signal.SIGSTOP)
            frozen.append(pid)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        interrupted_at.append(time.monotonic())
        return True

    try:
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline and not interrupt():
            time.sleep(0.005)
        stdout, stderr = _finish(proc)
    finally:
        for pid in frozen:  # to end as Ray stops them
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
    assert interrupted_at, f"no episode was journaled: {stderr}"
    assert time.monotonic() - interrupted_at[0] < 20
    assert (proc.returncode, stdout, stderr) == (130, "", "hctrl: interrupted\n")
    assert not any((out / f).exists() for f in RESULTS)
    kept = []
    for path in (out / "episodes").iterdir():  # whole lines only, and only episodes that ran to their end
        assert path.read_text().endswith("\n")
        kept += [json.loads(ln) for ln in path.read_text().splitlines()[1:]]
    assert 1 <= len(kept) < EPISODES * len(POLICIES) and not any(r["failed"] for r in kept)

    again = _hctrl(*command[:-1], cluster.client_address, "--json", env=env)
    killed: list[int] = []

    def kill() -> bool:
        running = actor_pids("ray::EpisodeRunner.run")
        if not running:
            return False
        os.kill(running[0], signal.SIGKILL)
        killed.append(running[0])
        return True

    nodes = _follow(again, cluster, kill)
    stdout, stderr = _finish(again)
    assert again.returncode == 0, f"{stderr} {cluster.client_logs()}"
    assert killed, "no episode was running to kill"
    assert not Path(f"/proc/{killed[0]}").exists() or _state(killed[0]) == "Z"
    assert nodes == {0, 1}  # the simulators ran on both nodes
    assert json.loads(stdout)["episodes"] == EPISODES  # stdout is the results object alone (no word of Ray's retry)
    assert _journal_episodes(out) == {name: list(range(EPISODES)) for name in POLICIES}  # every episode once
    assert _tree(out) == local_run


# Two evaluations of the bundled roundabout in one Ray session, with kept actors, then the same one locally; each
# time it stops for the test to look at the actors, until a line comes on stdin (it says so on the process's own
# stdout: inside ray_session, sys.stdout is stderr)
_KEPT = """
import json, sys
from hctrl_sumo.cluster import ray_session
from hctrl_sumo.eval.evaluate import evaluate_scenario
from hctrl_sumo.eval.ray_engine import kept_actors

address, out, policies = sys.argv[1:4]
def evaluation(name, engine):
    evaluate_scenario("roundabout", None, policies, 1, 0, f"{out}/{name}", progress=False, show=False,
                      env_config={"duration": 3.0}, jobs=2, engine=engine)
    print(name, file=sys.__stdout__, flush=True)
    sys.stdin.readline()
with ray_session(address), kept_actors():
    evaluation("first", "ray")
    evaluation("second", "ray")
evaluation("local", "local")
"""


def _torch_loaded(pid: int) -> bool:
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def test_kept_actors_serve_the_next_evaluation_and_load_the_model_only_where_it_runs(cluster, tmp_path):
    """Inside ``kept_actors()`` the second evaluation runs on the first one's actors, and both write the local
    engine's bytes. Of the two actors, only the one handed the model's episode imports torch, and the driver does
    not; after the block, the actors are gone."""
    out = tmp_path / "out"
    policies = f"hctrl:{REPO / 'models' / 'roundabout' / 'model.zip'},cilqr:3,random"
    proc = _python(_KEPT, cluster.address, str(out), policies, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                   stderr=subprocess.PIPE, text=True)
    seen, driver_torch = {}, {}
    try:
        for name in ("first", "second", "local"):
            line = proc.stdout.readline().strip()
            assert line == name, proc.stderr.read() if proc.poll() is not None else line
            actors = actor_pids("ray::EpisodeRunner")
            seen[name] = (sorted(actors), sorted(pid for pid in actors if _torch_loaded(pid)))
            driver_torch[name] = _torch_loaded(proc.pid)
            proc.stdin.write("\n")
            proc.stdin.flush()
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    (first, torch_first), (second, torch_second), (after, _) = seen["first"], seen["second"], seen["local"]
    assert len(first) == 2 and second == first  # the same two actor processes served both evaluations
    assert len(torch_first) == 1 and torch_second == torch_first  # torch in the one that ran the model
    assert after == []
    # the driver only checks the model (no torch there) until it evaluates it itself, with the local engine
    assert driver_torch == {"first": False, "second": False, "local": True}
    assert _tree(out / "first") == _tree(out / "local") == _tree(out / "second")


# The head's proxy failing to start a client's own server (a head started with gRPC's fork support on; the test
# cluster's is off), the first FAILS times: Ray's own error, raised where Ray raises it
_CLIENT_START_FAILS = """
import sys
from ray.util.client.worker import Worker
from hctrl_sumo.cluster import cluster_cpus, ray_session

real, calls = Worker._server_init, []
def server_init(self, *args, **kwargs):
    calls.append(1)
    if len(calls) <= int(sys.argv[2]):
        raise ConnectionAbortedError("Initialization failure from server:\\nTraceback (most recent call last): "
                                     "RuntimeError: Starting Ray client server failed.")
    return real(self, *args, **kwargs)
Worker._server_init = server_init
with ray_session(sys.argv[1]):  # its stdout is stderr
    cpus = cluster_cpus()
print(cpus, len(calls))
"""


@pytest.mark.parametrize(("fails", "rc", "stdout", "stderr"), [
    (2, 0, "2 3\n", ""),  # joined on the third try: both nodes' CPUs
    (3, 1, "", "Starting Ray client server failed."),  # three failures: Ray's error, once
])
def test_a_client_server_that_fails_to_start_is_tried_again(cluster, fails, rc, stdout, stderr):
    proc = _python(_CLIENT_START_FAILS, cluster.client_address, str(fails), stdout=subprocess.PIPE,
                   stderr=subprocess.PIPE, text=True)
    out, err = _finish(proc, timeout=120)
    assert (proc.returncode, out) == (rc, stdout), err
    assert stderr in err and err.count("Initialization failure from server") == (1 if rc else 0), err
    assert err.count("did not start this session") == 2, err  # the user is told of each retry


def test_the_retry_knows_rays_own_words_for_a_failed_client_start():
    """The wording the retry keys on is the one the installed Ray raises (a rewording would turn it off)."""
    import inspect

    from ray.util.client.worker import Worker

    from hctrl_sumo import cluster

    assert cluster._CLIENT_INIT_FAILED in inspect.getsource(Worker._server_init)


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

    def progress() -> tuple[dict[Path, int], dict[Path, int]]:
        # checkpoints read before models: a trial that finishes in between counts as finished, not half way
        ckpts = {p.parent.parent: json.loads(p.read_text())["num_timesteps"]
                 for p in trials.glob("*/seed*/checkpoints/latest.json")}
        models = {p.parent: p.stat().st_mtime_ns for p in trials.glob("*/seed*/model.zip")}
        return models, {k: v for k, v in ckpts.items() if k not in models and 0 < v < 120}

    finished, partial = {}, {}
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            models, started = progress()
            # a trial at its first checkpoint has three quarters to go: it cannot finish before Ray, seeing its
            # driver gone, stops it (one near its end, taken for half way, did on a fast machine)
            if models and min(started.values(), default=120) <= 30:
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.02)
        proc.wait(timeout=30)
        gone = time.monotonic() + 60
        while actor_pids("ray::ImplicitFunc") and time.monotonic() < gone:  # the trials' actors
            time.sleep(0.1)
        finished, partial = progress()  # where the kill left them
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


def test_unreachable_address_is_one_line(tmp_path, capsys, monkeypatch):
    port = free_port()
    out = tmp_path / "e"
    evaluation = ["evaluate", "--scenario", "intersection", "--policies", "random", "--out", str(out),
                  "--engine", "ray", "--address"]
    _one_line_exit_2(capsys, [*evaluation, f"127.0.0.1:{port}"], out,
                     f"--address 127.0.0.1:{port}: no Ray cluster answers there")
    _one_line_exit_2(capsys, ["sweep", "--scenario", "intersection", "--grid", "gamma=0.9,0.95", "--seeds", "0-1",
                              "--timesteps", "100", "--out", str(out), "--engine", "ray",
                              "--address", f"ray://127.0.0.1:{port}"], out, "no Ray cluster answers there")
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    _one_line_exit_2(capsys, [*evaluation, "auto"], out,
                     f"--address auto (RAY_ADDRESS=127.0.0.1:{port}): no Ray cluster answers there")


def test_an_env_the_actors_cannot_build_is_one_line(cluster, tmp_path, capsys):
    """The Ray driver checks the policies against the first actor's env (it starts no simulator of its own): an env
    config that env refuses is the local engine's one line, before anything is written."""
    config = tmp_path / "bad.toml"
    config.write_text('[observation]\ntime = "yes"\n')
    out = tmp_path / "e"
    evaluation = ["evaluate", "--scenario", "roundabout", "--policies", "cilqr:3", "--episodes", "1", "--env-config",
                  str(config), "--out", str(out), "--no-progress"]
    message = "config.observation.time: expected true or false, got 'yes'"
    _one_line_exit_2(capsys, evaluation, out, message)
    _one_line_exit_2(capsys, [*evaluation, "--engine", "ray", "--address", cluster.address, "--jobs", "2"], out,
                     message)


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


_WITHOUT_RAY = """
import contextlib, io, json, sys
sys.modules["ray"] = None  # as if Ray were not installed: `import ray` fails
from hctrl_sumo.cli import main
said = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        said.append([main(argv), err.getvalue()])
print(json.dumps(said))
"""


def test_engine_ray_without_ray_says_how_to_install_it(tmp_path):
    out = tmp_path / "o"
    commands = [["evaluate", "--scenario", "intersection", "--policies", "random"],
                ["sweep", "--scenario", "intersection", "--grid", "gamma=0.9,0.95", "--seeds", "0-1", "--timesteps",
                 "100"]]
    done = subprocess.run([sys.executable, "-c", _WITHOUT_RAY,
                           json.dumps([[*c, "--out", str(out), "--engine", "ray"] for c in commands])],
                          env=child_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = 'hctrl: error: --engine ray needs Ray, which is not installed: pip install "hctrl-sumo[ray]"\n'
    assert json.loads(done.stdout) == [[2, line], [2, line]]
    assert not out.exists()

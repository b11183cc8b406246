"""Output places that cannot be written and inputs that cannot be read, made for real (no mock of open or os).

* Every command that writes, given an ``--out`` on a read-only tmpfs, under ``/proc`` or through a regular file,
  answers with one line on stderr and exit status 2 at once, before any work, and writes nothing
  (:func:`hctrl_sumo.fileio.check_folder`, :func:`~hctrl_sumo.fileio.check_file`).
* A disk that fills up mid-run (a small tmpfs as ``--out``): ``evaluate``, ``train`` and ``sweep`` stop with one
  line naming ``no space left on device``, exit 2; what they wrote before stays whole (journal lines, monitor
  lines, checkpoints: :func:`~hctrl_sumo.fileio.append_whole`, :func:`~hctrl_sumo.fileio.atomic_open`); once the
  disk is grown (``mount -o remount,size=...``) the same command goes on and ends with the files of a run that was
  never interrupted.
* Inputs that exist but cannot be read as what they are meant to be (a folder where a file is expected), and a
  model file whose zip and saved spaces are sound but whose weights do not load: one line, exit 2.

The tmpfs mounts need root and ``mount``; where there are none the tests that need them are skipped, saying why.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import re
import shutil
import subprocess
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from hctrl_sumo.cli import main

REPO = Path(__file__).resolve().parents[1]
PAGE = os.sysconf("SC_PAGE_SIZE")
"""tmpfs counts its size in pages: a file of one byte takes one."""
QUICK_S = 10.0
"""An unwritable --out is said before any work: well within this, even on two busy cores."""


# --- tmpfs mounts ----------------------------------------------------------------------------------------------


def require_tmpfs() -> None:
    """Skip, saying why, where no tmpfs can be mounted (before a test spends time on its reference run)."""
    if os.geteuid() != 0:
        pytest.skip("cannot mount a tmpfs: not running as root")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("cannot mount a tmpfs: no mount/umount command")


def _mount(where: Path, options: str) -> None:
    require_tmpfs()
    where.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {(proc.stderr or proc.stdout).strip() or f'status {proc.returncode}'}")


def _unmount(where: Path) -> None:
    if subprocess.run(["umount", str(where)], capture_output=True, check=False).returncode != 0:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)  # busy: detach it


@contextlib.contextmanager
def tmpfs(where: Path, size: int | str, read_only: bool = False) -> Iterator[Path]:
    """A tmpfs of ``size`` (bytes, or a size such as ``1m``) mounted at ``where``, unmounted afterwards."""
    _mount(where, ("ro," if read_only else "") + f"size={size}")
    try:
        yield where
    finally:
        _unmount(where)


def remount(where: Path, size: int | str) -> None:
    """Grow (or shrink) the tmpfs at ``where``: its files stay."""
    proc = subprocess.run(["mount", "-o", f"remount,size={size}", str(where)], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 0, proc.stderr


def pages(n_bytes: float) -> int:
    """``n_bytes`` rounded up to whole pages, in bytes (a tmpfs size)."""
    return max(1, -(-int(n_bytes) // PAGE)) * PAGE


# --- helpers ---------------------------------------------------------------------------------------------------


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str, float]:
    """``hctrl ARGV`` in this process: exit status, stdout, stderr, seconds."""
    capsys.readouterr()
    start = time.monotonic()
    code = main(argv)
    seconds = time.monotonic() - start
    captured = capsys.readouterr()
    return code, captured.out, captured.err, seconds


def one_error_line(err: str) -> str:
    """The one line of ``err``, an ``hctrl: error:`` line, without its prefix."""
    assert err.endswith("\n") and err.count("\n") == 1 and "\r" not in err, repr(err)
    assert err.startswith("hctrl: error: ") and "Traceback" not in err, repr(err)
    return err[len("hctrl: error: "):-1]


def listing(folder: Path) -> dict[str, bytes | None]:
    """Every file (its bytes) and folder (``None``) under ``folder``: a failed command must leave it as it was."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in sorted(folder.rglob("*"))}


def files(folder: Path) -> dict[str, bytes]:
    return {k: v for k, v in listing(folder).items() if v is not None}


def no_leftovers(folder: Path) -> None:
    """No temporary file (``.name.*.tmp``), staging folder or probe file is left under ``folder``."""
    hidden = [str(p.relative_to(folder)) for p in folder.rglob(".*")]
    assert hidden == [], hidden


def assert_journals_whole(folder: Path) -> int:
    """Every ``.jsonl`` line under ``folder`` is a whole JSON line; returns how many lines there are."""
    count = 0
    for path in sorted(folder.rglob("*.jsonl")):
        text = path.read_text(encoding="utf-8")
        assert text == "" or text.endswith("\n"), f"{path}: last line cut short: {text[-80:]!r}"
        for line in text.splitlines():
            json.loads(line)
            count += 1
    return count


def monitor_rows(path: Path) -> list[tuple[str, str]]:
    """The (return, length) of each episode line of a stable-baselines3 monitor file; its first line (wall-clock
    start) and its ``t`` column (wall-clock seconds) are not compared."""
    lines = path.read_text(encoding="utf-8").splitlines()
    assert json.loads(lines[0].lstrip("#"))  # the header line is whole
    assert lines[1] == "r,l,t"
    rows = []
    for line in lines[2:]:
        r, length, t = line.split(",")  # every line whole: three fields
        float(r), int(length), float(t)
        rows.append((r, length))
    return rows


@pytest.fixture(scope="module")
def short_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("config") / "short.toml"
    path.write_text("duration = 3.0\n")
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset folder in the INTERACTION layout: the bundled roundabout map and its first recording."""
    root = tmp_path_factory.mktemp("dataset")
    (root / "maps").mkdir()
    shutil.copy(REPO / "maps" / "hctrl_roundabout.osm", root / "maps" / "hctrl_roundabout.osm")
    tracks = root / "recorded_trackfiles" / "hctrl_roundabout"
    tracks.mkdir(parents=True)
    shutil.copy(REPO / "scenarios" / "roundabout" / "vehicle_tracks_000.csv", tracks / "vehicle_tracks_000.csv")
    return root


# --- 1. an --out that cannot be written ------------------------------------------------------------------------

FOLDER_COMMANDS: dict[str, list[str]] = {
    "convert": ["convert", str(REPO / "maps" / "hctrl_roundabout.osm"), "--out", "{X}"],
    "train": ["train", "--scenario", "roundabout", "--timesteps", "100", "--out", "{X}", "--no-progress"],
    "evaluate": ["evaluate", "--scenario", "roundabout", "--policies", "cilqr:3", "--episodes", "1", "--out", "{X}",
                 "--no-progress"],
    "sweep": ["sweep", "--scenario", "roundabout", "--grid", "learning_rate=0.001", "--seeds", "0", "--timesteps",
              "10", "--out", "{X}", "--no-progress"],
    "benchmark": ["benchmark", "--dataset-dir", "{D}", "--out", "{X}", "--no-progress"],
    "demo": ["demo", "--out", "{X}", "--no-progress"],
    "scenarios generate": ["scenarios", "generate", "--scenario", "roundabout", "--out", "{X}"],
    "scenarios record": ["scenarios", "record", "--scenario", "roundabout", "--count", "1", "--duration", "1",
                         "--out", "{X}"],
}
FILE_COMMANDS: dict[str, list[str]] = {  # --out names a file in X
    "plot episode": ["plot", "episode", "--scenario", "roundabout", "--policy", "cilqr:3", "--out", "{X}/a.png"],
    "plot speed": ["plot", "speed", "--scenario", "roundabout", "--policies", "cilqr:3", "--out", "{X}/a.png"],
    "plot training": ["plot", "training", str(REPO / "models" / "roundabout"), "--out", "{X}/a.png"],
    "render": ["render", "--scenario", "roundabout", "--policy", "cilqr:3", "--out", "{X}/a.mp4"],
}
COMMANDS = {**FOLDER_COMMANDS, **FILE_COMMANDS}


@pytest.fixture(scope="module")
def read_only(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    with tmpfs(tmp_path_factory.mktemp("mounts") / "ro", "1m", read_only=True) as mount:
        yield mount


def _argv(name: str, x: Path, dataset: Path) -> list[str]:
    return [a.replace("{X}", str(x)).replace("{D}", str(dataset)) for a in COMMANDS[name]]


def _unwritable_case(name: str, x: Path, reason: str, dataset: Path, watched: Path, tmp_path: Path,
                     monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    before = listing(watched)
    argv = _argv(name, x, dataset)
    code, out, err, seconds = run(argv, capsys)
    named = argv[argv.index("--out") + 1]  # the folder, or for a figure or a video the file
    assert code == 2 and out == ""
    assert one_error_line(err) == f"{named}: cannot be written ({reason})"
    assert seconds < QUICK_S, f"{name}: said after {seconds:.1f} s, not before the work"
    assert listing(watched) == before and listing(cwd) == {}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_out_on_a_read_only_file_system(name: str, read_only: Path, dataset: Path, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    _unwritable_case(name, read_only / "out", "read-only file system", dataset, read_only, tmp_path, monkeypatch,
                     capsys)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_out_under_proc(name: str, dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                        capsys: pytest.CaptureFixture[str]) -> None:
    """/proc takes no new file: the probe write's ENOENT is the reason."""
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc here")
    _unwritable_case(name, Path("/proc/hctrl-out"), "no such file or directory", dataset, tmp_path, tmp_path,
                     monkeypatch, capsys)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_out_through_a_regular_file(name: str, dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """A path through a regular file is named with the file in the way (not the system's ENOTDIR)."""
    (tmp_path / "afile").write_text("keep\n")
    x = tmp_path / "afile" / "out"
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    before = listing(tmp_path)
    code, out, err, seconds = run(_argv(name, x, dataset), capsys)
    assert code == 2 and out == ""
    assert one_error_line(err) == f"{x}: {tmp_path / 'afile'} is a file, not a folder"
    assert seconds < QUICK_S, f"{name}: said after {seconds:.1f} s, not before the work"
    assert listing(tmp_path) == before


def test_every_command_with_an_out_is_covered() -> None:
    """A command added with an --out gets a case here (replay writes nothing)."""
    import argparse

    from hctrl_sumo.cli import build_parser

    def leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            if any("--out" in a.option_strings for a in parser._actions):
                yield path
            return
        for name, sub in subs[0].choices.items():
            yield from leaves(sub, (*path, name))

    with_out = {" ".join(path) for path in leaves(build_parser())}
    assert with_out == set(COMMANDS), with_out ^ set(COMMANDS)


# --- 2. a disk that fills up mid-run ---------------------------------------------------------------------------


def _evaluate_argv(out: Path, short_config: Path) -> list[str]:
    return ["evaluate", "--scenario", "roundabout", "--policies", "cilqr:3,cilqr:9", "--episodes", "3",
            "--env-config", str(short_config), "--out", str(out), "--no-progress"]


@pytest.fixture(scope="module")
def evaluate_reference(tmp_path_factory: pytest.TempPathFactory, short_config: Path) -> dict[str, bytes]:
    out = tmp_path_factory.mktemp("evaluate") / "out"
    assert main(_evaluate_argv(out, short_config)) == 0
    return files(out)


def _stopped_by_a_full_disk(code: int, out: str, err: str) -> str:
    assert code == 2 and out == "", (code, err)
    line = one_error_line(err)
    assert re.fullmatch(r".+: cannot be written \(no space left on device\)", line), line
    return line


@pytest.mark.slow
@pytest.mark.parametrize("n_pages", [1, 2, 3], ids=lambda n: f"{n}-pages")
def test_evaluate_on_a_full_disk_then_resumed(n_pages: int, evaluate_reference: dict[str, bytes],
                                              short_config: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """The two journals and three results files of the evaluation take five pages; a disk of one page fills at the
    second journal's header, of two while the journals are completed, of three at the results. The journals keep
    whole lines; on a grown disk the same command resumes from them and writes the reference's bytes, journals
    included (episodes are seeded: the evaluation is deterministic by design)."""
    assert len(evaluate_reference) == 5 and n_pages * PAGE < sum(pages(len(b)) for b in evaluate_reference.values())
    with tmpfs(tmp_path / "disk", n_pages * PAGE) as disk:
        out = disk / "out"
        argv = _evaluate_argv(out, short_config)
        _stopped_by_a_full_disk(*run(argv, capsys)[:3])
        assert assert_journals_whole(out) >= 1  # it had written something
        no_leftovers(disk)
        for name in ("results.json",):
            if (out / name).exists():
                json.loads((out / name).read_text())
        assert files(out) != evaluate_reference
        remount(disk, "1m")
        code, _, err, _ = run(argv, capsys)
        assert code == 0, err
        assert files(out) == evaluate_reference
        no_leftovers(disk)


TRAIN_SETS = ["checkpoint_every=100", "eval_every=100", "eval_episodes=1", "buffer_size=1000", "learning_starts=50",
              "hidden_layers=[16, 16]"]


def _train_argv(out: Path, short_config: Path) -> list[str]:
    sets = [a for s in TRAIN_SETS for a in ("--set", s)]
    return ["train", "--scenario", "roundabout", "--timesteps", "300", *sets, "--env-config", str(short_config),
            "--out", str(out), "--no-progress"]


def _kept(folder: Path) -> set[str]:
    """The files of a run folder, TensorBoard's event files (named by time and process) as their folder."""
    return {str(p.parent) if p.parts[0] == "tb" else str(p) for p in map(Path, files(folder))}


@pytest.mark.slow
def test_train_on_a_full_disk_then_resumed(short_config: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A 300-step run with a checkpoint every 100 steps, on a disk sized (from an uninterrupted run's files) to
    hold the first checkpoint but not the second: it stops at the second with one line; ``latest.json`` still
    names the first, whole; ``hctrl train --resume`` on the grown disk reaches 300 steps.

    Not byte-identical to the uninterrupted run by design: a resumed run reseeds at its checkpoint
    (``seed + step``) and starts a fresh episode there. Compared are what is deterministic: the files it keeps
    (one monitor file more, ``from<step>``), run.json and run.toml, the evaluation steps, the evaluation rows and
    the monitor lines (return, length) written before the checkpoint, which equal the uninterrupted run's."""
    require_tmpfs()
    from hctrl_sumo.agents.ddqn import DoubleDQN

    reference = tmp_path / "reference"
    code, _, err, _ = run(_train_argv(reference, short_config), capsys)
    assert code == 0, err
    ref_files = files(reference)
    pkl = len(ref_files["checkpoints/rl_model_replay_buffer_300_steps.pkl"])
    size = pages(sum(len(b) for b in ref_files.values()) + pkl // 2)  # a checkpoint pair fits, a second pair not

    with tmpfs(tmp_path / "disk", size) as disk:
        out = disk / "run"
        line = _stopped_by_a_full_disk(*run(_train_argv(out, short_config), capsys)[:3])
        assert str(out / "checkpoints") in line, line
        assert not (out / "model.zip").exists()
        latest = json.loads((out / "checkpoints" / "latest.json").read_text())
        step = latest["num_timesteps"]
        assert 0 < step < 300, f"the disk filled before the first checkpoint or never: {latest}"
        for name in ("model", "replay_buffer"):
            assert (out / "checkpoints" / latest[name]).is_file()
        with zipfile.ZipFile(out / "checkpoints" / latest["model"]) as z:
            assert z.testzip() is None
        rows = list(csv.reader((out / "evaluations.csv").read_text().splitlines()))
        assert all(len(r) == len(rows[0]) for r in rows) and len(rows) >= 2  # whole rows, one at step 100 or more
        before = monitor_rows(out / "monitor" / "from0.env0.monitor.csv")
        no_leftovers(disk)

        remount(disk, "64m")
        code, _, err, _ = run(["train", "--resume", str(out), "--no-progress"], capsys)
        assert code == 0, err
        got = files(out)
        assert _kept(out) == _kept(reference) | {f"monitor/from{step}.env0.monitor.csv"}
        assert got["run.json"] == ref_files["run.json"] and got["run.toml"] == ref_files["run.toml"]
        assert json.loads(got["checkpoints/latest.json"])["num_timesteps"] == 300
        assert len(got["command.txt"].decode().splitlines()) == 2
        ref_rows = ref_files["evaluations.csv"].decode().splitlines()
        got_rows = got["evaluations.csv"].decode().splitlines()
        assert [r.split(",")[0] for r in got_rows] == [r.split(",")[0] for r in ref_rows] == \
            ["timesteps", "100", "200", "300"]
        upto = [k for k, r in enumerate(ref_rows) if k == 0 or int(r.split(",")[0]) <= step]
        assert [got_rows[k] for k in upto] == [ref_rows[k] for k in upto]
        ref_monitor = monitor_rows(reference / "monitor" / "from0.env0.monitor.csv")
        assert monitor_rows(out / "monitor" / "from0.env0.monitor.csv") == before == ref_monitor[:len(before)]
        assert len(before) >= 2
        model = DoubleDQN.load(out / "model.zip", device="cpu")
        assert model.num_timesteps == 300
        no_leftovers(disk)


SWEEP_SPEC = """[run]
hidden_layers = [16, 16]
buffer_size = 1000
learning_starts = 20
checkpoint_every = 100
eval_every = 50
eval_episodes = 1
"""
SWEEP_RESULTS = ("sweep.md", "sweep.csv", "sweep.json", "selection/results.md", "selection/results.csv",
                 "selection/results.json", "best/best.json", "best/evaluations.csv", "best/run.json", "best/run.toml",
                 "best/command.txt")
TRIALS = ("trials/learning_rate=0.001/seed0", "trials/learning_rate=0.002/seed0")


def _sweep_argv(out: Path, spec: Path, short_config: Path) -> list[str]:
    return ["sweep", "--scenario", "roundabout", "--spec", str(spec), "--env-config", str(short_config),
            "--grid", "learning_rate=0.001,0.002", "--seeds", "0", "--timesteps", "100", "--episodes", "2",
            "--out", str(out), "--no-progress"]


def _sweep_results(out: Path) -> dict[str, object]:
    """What a sweep must write byte for byte (its own folder's name, which the tables and command lines hold,
    written as ``<out>``); monitor files as their (return, length) lines; the selection journals without the
    header's ``identity``, the SHA-256 of the trial's model.zip, whose zip entries carry the time of writing."""
    got: dict[str, object] = {}
    for journal in sorted((out / "selection" / "episodes").iterdir()):
        header, *episodes = journal.read_text().splitlines()
        assert json.loads(header).pop("identity").startswith("sha256:")
        got[str(journal.relative_to(out))] = ({k: v for k, v in json.loads(header).items() if k != "identity"},
                                              episodes)
    names = list(SWEEP_RESULTS)
    for trial in TRIALS:
        names += [f"{trial}/{n}" for n in ("evaluations.csv", "evaluations.npz", "run.json", "run.toml")]
        got[f"{trial}/monitor"] = monitor_rows(out / trial / "monitor" / "from0.env0.monitor.csv")
        got[f"{trial}/command.txt"] = sorted(set((out / trial / "command.txt").read_text()
                                                 .replace(str(out), "<out>").splitlines()))
    for name in names:
        data = (out / name).read_bytes()
        got[name] = data if name.endswith(".npz") else data.decode().replace(str(out), "<out>")
    return got


@pytest.mark.slow
def test_sweep_on_a_full_disk_then_resumed(short_config: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Two trials of 100 steps (one checkpoint each, at the end), on a disk of one and a half trials: the first
    trial is finished, the second stops at its checkpoint. The same command on the grown disk keeps the finished
    trial as it is (byte for byte) and runs the second again from step 0 (it had no checkpoint): the sweep's
    tables, selection, best model record and each trial's evaluations equal an uninterrupted sweep's byte for
    byte. Not compared byte for byte by design: model.zip (its zip entries carry the time of writing, and so
    does the model hash in each selection journal's header), TensorBoard's event files, the monitor files' wall
    times, and command.txt (one line per invocation: the resumed trial has two)."""
    require_tmpfs()
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC)
    reference = tmp_path / "reference"
    code, _, err, _ = run(_sweep_argv(reference, spec, short_config), capsys)
    assert code == 0, err
    trial_bytes = sum(len(b) for b in files(reference / TRIALS[0]).values())

    with tmpfs(tmp_path / "disk", pages(trial_bytes * 1.5)) as disk:
        out = disk / "out"
        argv = _sweep_argv(out, spec, short_config)
        line = _stopped_by_a_full_disk(*run(argv, capsys)[:3])
        assert TRIALS[1] in line, line
        json.loads((out / "sweep_run.json").read_text())
        assert (out / TRIALS[0] / "model.zip").is_file()
        assert not (out / TRIALS[1] / "checkpoints" / "latest.json").exists(), \
            "the second trial reached a checkpoint: its resumed training would differ by design"
        monitor_rows(out / TRIALS[1] / "monitor" / "from0.env0.monitor.csv")  # whole lines
        finished = files(out / TRIALS[0])
        no_leftovers(disk)

        remount(disk, "64m")
        code, _, err, _ = run(argv, capsys)
        assert code == 0, err
        assert files(out / TRIALS[0]) == finished
        assert _sweep_results(out) == _sweep_results(reference)
        assert len((out / TRIALS[1] / "command.txt").read_text().splitlines()) == 2  # one line per invocation
        no_leftovers(disk)


# --- 3. inputs that exist but cannot be read -------------------------------------------------------------------


@pytest.fixture(scope="module")
def unreadable(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Folders where files are expected: a plain folder, a dataset whose track file is one, a dataset whose map is
    one, a run folder whose evaluations.csv is one."""
    root = tmp_path_factory.mktemp("unreadable")
    (root / "adir").mkdir()
    tracks = root / "tracks_dataset"
    (tracks / "maps").mkdir(parents=True)
    shutil.copy(REPO / "maps" / "hctrl_roundabout.osm", tracks / "maps" / "hctrl_roundabout.osm")
    (tracks / "recorded_trackfiles" / "hctrl_roundabout" / "vehicle_tracks_000.csv").mkdir(parents=True)
    maps = root / "map_dataset"
    (maps / "maps" / "hctrl_roundabout.osm").mkdir(parents=True)
    (maps / "recorded_trackfiles" / "hctrl_roundabout").mkdir(parents=True)
    shutil.copy(REPO / "scenarios" / "roundabout" / "vehicle_tracks_000.csv",
                maps / "recorded_trackfiles" / "hctrl_roundabout" / "vehicle_tracks_000.csv")
    (root / "run" / "evaluations.csv").mkdir(parents=True)
    return {"dir": root / "adir", "tracks": tracks, "maps": maps, "run": root / "run",
            "track": tracks / "recorded_trackfiles" / "hctrl_roundabout" / "vehicle_tracks_000.csv",
            "map": maps / "maps" / "hctrl_roundabout.osm"}


_EVAL = ["evaluate", "--scenario", "roundabout", "--policies", "cilqr:3", "--episodes", "1", "--no-progress"]
_TRAIN = ["train", "--scenario", "roundabout", "--timesteps", "10", "--no-progress"]
_ON_TRACKS = ["--scenario", "hctrl_roundabout", "--dataset-dir", "{tracks}"]
INPUTS: dict[str, tuple[list[str], str]] = {
    "convert folder": (["convert", "{dir}", "--out", "{out}"], "{dir}: no .osm map in this folder"),
    "evaluate --env-config": ([*_EVAL, "--env-config", "{dir}", "--out", "{out}"], "{dir}: is a folder, not a file"),
    "evaluate --bank": ([*_EVAL, "--bank", "{dir}", "--out", "{out}"], "{dir}: is a folder, not a file"),
    "evaluate hctrl:FOLDER": (["evaluate", "--scenario", "roundabout", "--policies", "hctrl:{dir}", "--episodes", "1",
                               "--out", "{out}", "--no-progress"], "{dir}: is a folder, not a model file"),
    "train --env-config": ([*_TRAIN, "--env-config", "{dir}", "--out", "{out}"], "{dir}: is a folder, not a file"),
    "train --spec": ([*_TRAIN, "--spec", "{dir}", "--out", "{out}"], "{dir}: is a folder, not a file"),
    "train --init": ([*_TRAIN, "--init", "{dir}", "--out", "{out}"], "{dir}: is a folder, not a model file"),
    "sweep --spec": (["sweep", "--scenario", "roundabout", "--spec", "{dir}", "--grid", "gamma=0.9", "--seeds", "0",
                      "--timesteps", "10", "--out", "{out}"], "{dir}: is a folder, not a file"),
    "evaluate track folder": (["evaluate", *_ON_TRACKS, "--policies", "cilqr:3", "--episodes", "1", "--out",
                               "{out}", "--no-progress"], "{track}: is a folder, not a track file"),
    "train track folder": (["train", *_ON_TRACKS, "--timesteps", "10", "--out", "{out}", "--no-progress"],
                           "{track}: is a folder, not a track file"),
    "replay track folder": (["replay", *_ON_TRACKS, "--track-file", "0", "--frames", "1:20"],
                            "{track}: is a folder, not a track file"),
    "generate track folder": (["scenarios", "generate", *_ON_TRACKS, "--track-file", "0", "--out", "{out}"],
                              "{track}: is a folder, not a track file"),
    "evaluate map folder": (["evaluate", "--scenario", "hctrl_roundabout", "--dataset-dir", "{maps}", "--policies",
                             "cilqr:3", "--episodes", "1", "--out", "{out}", "--no-progress"],
                            "{map}: is a folder, not a map file"),
    "plot training evaluations folder": (["plot", "training", "{run}", "--out", "{out}/t.png"],
                                         "{run}/evaluations.csv: is a folder, not a file"),
}


@pytest.mark.parametrize("case", sorted(INPUTS))
def test_an_input_that_is_a_folder(case: str, unreadable: dict[str, Path], tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Said as a folder (a track file or a dataset map that is a folder used to be 'not found', listing itself as
    present; an evaluations.csv that is a folder, 'the run has not evaluated yet')."""
    names = {k: str(v) for k, v in unreadable.items()} | {"out": str(tmp_path / "out")}
    argv, says = INPUTS[case]
    monkeypatch.chdir(tmp_path)
    before = listing(unreadable["dir"].parent)
    code, out, err, seconds = run([a.format(**names) for a in argv], capsys)
    assert code == 2 and out == ""
    assert one_error_line(err) == says.format(**names)
    assert seconds < QUICK_S
    assert sorted(p.name for p in tmp_path.iterdir()) == [] and listing(unreadable["dir"].parent) == before


# --- 4. a model whose weights do not load ----------------------------------------------------------------------


def test_a_model_whose_weights_do_not_load(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          short_config: Path) -> None:
    """models/roundabout/model.zip with policy.pth rewritten (torch.save) to a state dict of other shapes: a valid
    zip whose saved spaces fit the env, so it passes the checks that read no weights; the weights fail when the
    model is loaded, before the first episode, named with the file and torch's cause. The journal's header line
    is written by then, whole; the same command with the model put right runs in the same --out (a journal without
    an episode is started afresh)."""
    import torch

    source = REPO / "models" / "roundabout" / "model.zip"
    bad = tmp_path / "other_shapes.zip"
    with zipfile.ZipFile(source) as z:
        state = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu", weights_only=True)
        wider = {k: torch.zeros(*(n + 1 for n in v.shape)) for k, v in state.items()}
        buffer = io.BytesIO()
        torch.save(wider, buffer)
        with zipfile.ZipFile(bad, "w") as out:
            for info in z.infolist():
                out.writestr(info, buffer.getvalue() if info.filename == "policy.pth" else z.read(info.filename))
    with zipfile.ZipFile(bad) as z:
        assert z.testzip() is None and z.read("data") == zipfile.ZipFile(source).read("data")
    results = tmp_path / "results"
    code, out, err, seconds = run(["evaluate", "--scenario", "roundabout", "--policies", f"hctrl:{bad}",
                                   "--episodes", "1", "--env-config", str(short_config), "--out", str(results),
                                   "--no-progress"], capsys)
    assert code == 2 and out == ""
    line = one_error_line(err)
    assert line.startswith(f"{bad}: its network's weights do not load (size mismatch for "), line
    assert "torch.Size([257, 54])" in line and "torch.Size([256, 53])" in line, line
    assert seconds < 60
    assert assert_journals_whole(results) <= 1 and not (results / "results.json").exists()
    shutil.copy(source, bad)
    code, out, err, _ = run(["evaluate", "--scenario", "roundabout", "--policies", f"hctrl:{bad}",
                             "--episodes", "1", "--env-config", str(short_config), "--out", str(results),
                             "--no-progress"], capsys)
    assert code == 0, err
    assert json.loads((results / "results.json").read_text())["policies"][f"hctrl:{bad}"]["episodes"] == 1

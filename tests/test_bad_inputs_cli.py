"""Bad command lines, generated from the parser itself: unknown sub-commands and options, values of the wrong
type or outside the choices, missing arguments. Each exits with status 2 and one line on stderr, no traceback,
nothing on stdout; output folders that cannot be written are refused the same way and nothing is left."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hctrl_sumo import cli
from strategies import chain_map, deadline, tally, tree_snapshot  # noqa: F401

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SUBPROCESS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Command:
    """A leaf sub-command (``("scenarios", "record")``) and its parser."""

    path: tuple[str, ...]
    parser: argparse.ArgumentParser

    @property
    def actions(self) -> list[argparse.Action]:
        return [a for a in self.parser._actions if not isinstance(a, argparse._HelpAction)]

    @property
    def long_options(self) -> list[str]:
        return [o for a in self.parser._actions for o in a.option_strings]


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> list[Command]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [Command(path, parser)]
    return [c for name, p in subs[0].choices.items() for c in _commands(p, (*path, name))]


def _groups(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], list[str]]]:
    """Every level that takes a sub-command: its path and the names it knows."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return []
    names = list(subs[0].choices)
    return [(path, names), *[g for n, p in subs[0].choices.items() for g in _groups(p, (*path, n))]]


COMMANDS = _commands(cli.build_parser())
GROUPS = _groups(cli.build_parser())


def _good_value(action: argparse.Action) -> str:
    if action.choices:
        return str(list(action.choices)[0])
    if action.type is int:
        return "1"
    if action.type is float:
        return "1.0"
    if action.type is not None:  # a custom parser such as the frame window A:B
        return "1:2"
    return "x"


def _required(cmd: Command, leave_out: argparse.Action | None = None) -> list[str]:
    argv: list[str] = []
    for a in cmd.actions:
        if a is leave_out or not a.required:
            continue
        argv += [_good_value(a)] if not a.option_strings else [a.option_strings[0], _good_value(a)]
    return argv


def _rejected_by(action: argparse.Action, value: str) -> bool:
    if action.choices:
        return value not in action.choices
    try:
        action.type(value)  # type: ignore[misc]
    except (ValueError, TypeError, argparse.ArgumentTypeError):
        return True
    return False


_word = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)


@st.composite
def bad_command_lines(draw: st.DrawFn) -> list[str]:
    """A command line that argparse must refuse."""
    how = draw(st.sampled_from(["unknown command", "unknown option", "bad value", "missing required",
                                "missing value", "extra argument"]))
    if how == "unknown command":
        path, names = draw(st.sampled_from(GROUPS))
        name = draw(_word.filter(lambda w: w not in names and not w.startswith("-")))
        return [*path, name]
    cmd = draw(st.sampled_from(COMMANDS))
    if how == "unknown option":
        known = cmd.long_options
        opt = draw(st.from_regex(r"--[a-z][a-z-]{0,11}", fullmatch=True).filter(
            lambda o: not any(k.startswith(o) for k in known)))
        return [*cmd.path, *_required(cmd), opt]
    if how == "bad value":
        typed = [a for a in cmd.actions if a.option_strings and (a.choices or a.type is not None)]
        if not typed:
            return [*cmd.path, *_required(cmd), "--no-such-option"]
        action = draw(st.sampled_from(typed))
        value = draw(st.one_of(_word, st.sampled_from(["1.5", "1e3", "abc", "", "0x10", "nan", "1:", ":", "a:b"]))
                     .filter(lambda v: _rejected_by(action, v)))
        return [*cmd.path, *_required(cmd), f"{action.option_strings[0]}={value}"]
    if how == "missing required":
        required = [a for a in cmd.actions if a.required]
        if not required:
            return [*cmd.path, *_required(cmd), "--no-such-option"]
        return [*cmd.path, *_required(cmd, leave_out=draw(st.sampled_from(required)))]
    if how == "missing value":
        takes = [a for a in cmd.actions if a.option_strings and a.nargs is None]
        action = draw(st.sampled_from(takes))
        return [*cmd.path, *_required(cmd), action.option_strings[0]]
    return [*cmd.path, *_required(cmd), "surplus-argument"]


def _check(stderr: str, stdout: str, code: int | None) -> None:
    assert code == 2, (code, stderr)
    assert stdout == ""
    lines = stderr.split("\n")  # what a terminal shows as lines (not str.splitlines' \x1c-\x1e, \x85, ...)
    assert len(lines) == 2 and lines[1] == "" and "\r" not in stderr, stderr
    assert lines[0].startswith("hctrl") and ": error: " in lines[0], stderr
    assert "Traceback" not in stderr


@SETTINGS
@given(argv=bad_command_lines())
def test_bad_command_lines_exit_2_with_one_line(argv: list[str]) -> None:
    with tally("cli", "argparse, in process"):
        err, out = io.StringIO(), io.StringIO()
        with deadline(2.0), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), \
                pytest.raises(SystemExit) as info:
            cli.build_parser().parse_args(argv)
        _check(err.getvalue(), out.getvalue(), info.value.code)


def _hctrl(argv: list[str | bytes], cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "hctrl_sumo.cli", *argv], cwd=cwd, capture_output=True,
                          timeout=timeout, env=env, check=False)


@SUBPROCESS
@given(argv=bad_command_lines())
def test_bad_command_lines_in_a_real_process(argv: list[str]) -> None:
    """The installed entry point: real exit status and the whole of stderr, in an empty folder left empty."""
    with tempfile.TemporaryDirectory() as d, tally("cli", "argparse, real process"):
        proc = _hctrl(list(argv), Path(d))
        _check(proc.stderr.decode("utf-8", "backslashreplace"), proc.stdout.decode(), proc.returncode)
        assert list(Path(d).iterdir()) == []


def test_arguments_that_are_not_utf8(tmp_path: Path) -> None:
    """Bytes that are not UTF-8 in an option or a path still give one line (escaped), status 2."""
    with tally("cli", "argparse, real process"):
        proc = _hctrl([b"convert", b"--out", b"x", b"--\xff\xfe"], tmp_path)
        _check(proc.stderr.decode("utf-8", "backslashreplace"), proc.stdout.decode(), proc.returncode)
    with tally("cli", "convert, real process"):
        proc = _hctrl([b"convert", b"m\xff.osm", b"--out", b"out"], tmp_path)
        _check(proc.stderr.decode("utf-8", "backslashreplace"), proc.stdout.decode(), proc.returncode)
        assert "not found" in proc.stderr.decode("utf-8", "backslashreplace")
    assert list(tmp_path.iterdir()) == []


# --- output folders that cannot be written ---------------------------------------------------------------------


@pytest.mark.parametrize("out", ["afile", "afile/sub", "afile/sub/deeper"])
def test_convert_out_in_the_way_of_a_file(tmp_path: Path, out: str) -> None:
    """--out naming a file, or a folder below a file, used to end in a FileExistsError traceback after the
    whole conversion; now it is one line and nothing is written."""
    osm = chain_map([(0.0, 0.0), (15.0, 0.0), (30.0, 2.0)], [3.0, 3.2, 3.0], [1])
    (tmp_path / "m.osm").write_text(osm.text())
    (tmp_path / "afile").write_text("keep\n")
    before = tree_snapshot(tmp_path)
    with tally("cli", "convert, real process"):
        proc = _hctrl(["convert", "m.osm", "--out", out], tmp_path)
        _check(proc.stderr.decode(), proc.stdout.decode(), proc.returncode)
        assert "afile" in proc.stderr.decode()
        assert tree_snapshot(tmp_path) == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "m.osm"]


def test_convert_into_a_good_folder_still_works(tmp_path: Path) -> None:
    osm = chain_map([(0.0, 0.0), (15.0, 0.0), (30.0, 2.0)], [3.0, 3.2, 3.0], [1])
    (tmp_path / "m.osm").write_text(osm.text())
    proc = _hctrl(["convert", "m.osm", "--out", "new/deeper"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "new" / "deeper" / "m.net.xml").is_file()


# --- values the parser lets through, refused by the stages before any work -----------------------------------

_name = st.one_of(
    st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True).filter(lambda s: s not in ("intersection", "roundabout")),
    st.sampled_from(["two\nlines", "cr\rlf", "tab\there"]),
)
_count = st.integers(-(10**6), 0).map(str)
_duration = st.one_of(st.sampled_from(["nan", "inf", "-inf", "0", "-0.0"]), st.floats(-1e6, 0.0).map(repr))
_policy = st.one_of(_name.filter(lambda s: s not in ("random", "sumo")),
                    st.sampled_from(["cilqr:99", "cilqr:x", "cilqr:", "hctrl:missing.zip", ",", ""]))
_track = st.sampled_from(["abc", "999", "-1", "1.5", "vehicle_tracks_x.csv", "../x", "0\n1"])
_out_in_the_way = st.sampled_from(["afile", "afile/sub"])

# Each command with arguments that would run it, and for some of its options values it must refuse.
STAGES: dict[str, tuple[list[str], dict[str, st.SearchStrategy[str]]]] = {
    "train": (["train", "--scenario", "intersection", "--timesteps", "10", "--out", "run", "--no-progress"],
              {"--timesteps": _count, "--n-envs": _count, "--scenario": _name, "--out": _out_in_the_way,
               "--spec": st.sampled_from(["missing.toml", "afile"]),
               "--env-config": st.sampled_from(["missing.toml", "afile"])}),
    "evaluate": (["evaluate", "--scenario", "intersection", "--policies", "random", "--episodes", "1",
                  "--out", "results", "--no-progress"],
                 {"--episodes": _count, "--policies": _policy, "--scenario": _name, "--out": _out_in_the_way,
                  "--env-config": st.sampled_from(["missing.toml", "afile"])}),
    "replay": (["replay", "--scenario", "intersection", "--track-file", "0", "--frames", "1:2"],
               {"--track-file": _track, "--scenario": _name, "--dataset-dir": st.just("no/such/folder")}),
    "scenarios generate": (["scenarios", "generate", "--scenario", "intersection", "--out", "gen"],
                           {"--scenario": _name, "--out": _out_in_the_way, "--track-file": _track}),
    "scenarios record": (["scenarios", "record", "--scenario", "intersection", "--count", "1", "--duration", "1",
                          "--out", "rec", "--json"],
                         {"--count": _count, "--duration": _duration, "--scenario": _name}),
    "plot episode": (["plot", "episode", "--scenario", "intersection", "--policy", "random", "--out", "e.png"],
                     {"--duration": _duration, "--policy": _policy.filter(lambda p: "," not in p and p)}),
    "render": (["render", "--scenario", "intersection", "--policy", "random", "--out", "r.gif"],
               {"--fps": _duration, "--duration": _duration}),
    "plot speed": (["plot", "speed", "--scenario", "intersection", "--policies", "random", "--out", "s.png"],
                   {"--duration": _duration, "--policies": _policy, "--scenario": _name}),
    "plot training": (["plot", "training", "no-such-run", "--out", "t.png"], {"--out": st.just("t.png")}),
}


@st.composite
def refused_by_the_stage(draw: st.DrawFn) -> list[str]:
    name = draw(st.sampled_from(sorted(STAGES)))
    base, bad = STAGES[name]
    option = draw(st.sampled_from(sorted(bad)))
    return [*base, f"{option}={draw(bad[option])}"]  # the last occurrence of an option wins


@SUBPROCESS
@given(argv=refused_by_the_stage())
def test_values_refused_by_the_stage_leave_nothing(argv: list[str]) -> None:
    with tempfile.TemporaryDirectory() as d, tally("cli", "stage values, real process"):
        folder = Path(d)
        (folder / "afile").write_text("keep\n")
        before = tree_snapshot(folder)
        proc = _hctrl(list(argv), folder, timeout=120.0)
        _check(proc.stderr.decode("utf-8", "backslashreplace"), proc.stdout.decode(), proc.returncode)
        assert tree_snapshot(folder) == before and sorted(p.name for p in folder.iterdir()) == ["afile"]


@pytest.mark.parametrize("argv", [
    ["train", "--scenario", "intersection", "--timesteps", "10", "--out", "afile/run", "--no-progress"],
    ["evaluate", "--scenario", "intersection", "--policies", "random", "--episodes", "1", "--out", "afile"],
    ["scenarios", "record", "--scenario", "intersection", "--duration", "inf", "--out", "rec"],
    ["scenarios", "record", "--scenario", "intersection", "--duration", "nan", "--out", "rec"],
    ["train", "--scenario", "intersection", "--timesteps", "10", "--out", "run", "--seed", "-1"],
    ["replay", "--scenario", "intersection", "--track-file", "0", "--frames", "1:2", "--seed", "2147483648"],
    ["replay", "--scenario", "intersection", "--track-file", "0", "--frames", "1\n2"],
    ["evaluate", "--scenario", "inter\nsection", "--policies", "random", "--out", "results"],
], ids=["train-out-below-file", "evaluate-out-file", "record-inf", "record-nan", "train-seed-1", "replay-seed-2**31",
        "frames-line-break", "scenario-line-break"])
def test_stage_regressions(tmp_path: Path, argv: list[str]) -> None:
    """Each of these used to end in a traceback (NotADirectoryError, ValueError, gymnasium's seed error), SUMO's
    own three-line complaint, a message split by the line break typed into a value, or, for an infinite
    duration, a recording that never ended."""
    (tmp_path / "afile").write_text("keep\n")
    with tally("cli", "stage values, real process"):
        proc = _hctrl(argv, tmp_path, timeout=120.0)
        _check(proc.stderr.decode(), proc.stdout.decode(), proc.returncode)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


@pytest.mark.parametrize(("content", "says"), [
    ('split = "train"\n', "'split' is set by the command's options"),
    ('scenario = "intersection"\n', "'scenario' is set by the command's options"),
    ("durration = 5.0\n", "unknown key 'durration'"),
    ("duration = -5.0\n", "config.duration: expected a positive value"),
    ("[reward]\nbonus = 1.0\n", "config.reward: unknown key 'bonus'"),
    ("[reward]\ntime = 0.1\n", "config.reward.time: expected a value <= 0.0, got 0.1"),
    ('[reward]\ntime = "fast"\n', "config.reward.time: expected a number, got 'fast'"),
    ('[observation]\ntime = "yes"\n', "config.observation.time: expected true or false"),
    ("observation = 3\n", "config.observation: expected a table"),
    ("duration = \n", "not valid TOML"),
])
@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_bad_env_config_files_are_named_and_leave_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          content: str, says: str, command: str) -> None:
    env_config = tmp_path / "env.toml"
    env_config.write_text(content)
    out = tmp_path / "out"
    argv = (["train", "--scenario", "roundabout", "--timesteps", "10"] if command == "train" else
            ["evaluate", "--scenario", "roundabout", "--policies", "random", "--episodes", "1"])
    assert cli.main([*argv, "--env-config", str(env_config), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(env_config) in err and says in err, err
    assert not out.exists()


def test_resume_keeps_the_runs_env_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    env_config = tmp_path / "env.toml"
    env_config.write_text("duration = 8.0\n")
    assert cli.main(["train", "--resume", str(tmp_path / "run"), "--env-config", str(env_config)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "keeps the run's spec and env config; drop --env-config" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["env.toml"]


# --- help and version ------------------------------------------------------------------------------------------


def _help_of(path: tuple[str, ...]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as info:
        cli.build_parser().parse_args([*path, "--help"])
    assert info.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("path", sorted({(), *(c.path for c in COMMANDS), *(g for g, _ in GROUPS)}),
                         ids=lambda p: " ".join(p) or "hctrl")
def test_help_starts_with_what_it_does_and_an_example_that_parses(path: tuple[str, ...]) -> None:
    lines = _help_of(path).split("\n")
    assert not lines[0].startswith("usage:") and lines[0].endswith(".") and lines[0][0].isupper(), lines[0]
    example = lines[lines.index("example:") + 1]
    assert example.startswith("  " + " ".join(("hctrl", *path))), example
    argv = example.split("&&")[0].split()[1:]
    assert isinstance(cli.build_parser().parse_args(argv), argparse.Namespace)  # the example is a valid command
    assert lines.index("example:") < next(i for i, line in enumerate(lines) if line.startswith("usage:"))


def test_version_is_printed_not_an_error() -> None:
    proc = _hctrl(["--version"], ROOT)
    assert proc.returncode == 0 and proc.stderr == b""
    from hctrl_sumo import __version__

    assert proc.stdout.decode() == f"hctrl {__version__}\n"


@pytest.mark.parametrize("path", [c.path for c in COMMANDS], ids=lambda p: " ".join(p))
def test_every_command_takes_json(path: tuple[str, ...]) -> None:
    assert "--json" in next(c for c in COMMANDS if c.path == path).long_options


def test_plot_training_json_names_the_figure_on_stdout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t.png"
    assert cli.main(["plot", "training", str(ROOT / "models" / "roundabout"), "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"path": str(out)} and out.stat().st_size > 0

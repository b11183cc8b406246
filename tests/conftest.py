"""Shared fixtures: the real INTERACTION folders (skip without HCTRL_INTERACTION_DIR, HCTRL_INTERACTION_SR_DIR);
every command's JSON output checked with a strict parser (no NaN or Infinity); the tally of generated bad inputs
printed at the end of every run that generated some. numpy is held at x86-64-v3 first (``numpy_level``), so the
reference tests compare exactly on any x86-64 CPU."""

from __future__ import annotations

import numpy_level

numpy_level.pin()

import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402
from _pytest.capture import CaptureFixture  # noqa: E402

from strategies import TallyReport  # noqa: E402


def pytest_configure(config: pytest.Config) -> None:
    config.pluginmanager.register(TallyReport(), "bad-input-tally")


def _folder_of(variable: str, what: str) -> Path:
    value = os.environ.get(variable)
    if not value:
        pytest.skip(f"{variable} is not set ({what} not available)")
    path = Path(value)
    if not path.is_dir():
        pytest.skip(f"{variable}={value} is not a folder")
    return path


@pytest.fixture(scope="session")
def interaction_dir() -> Path:
    return _folder_of("HCTRL_INTERACTION_DIR", "real INTERACTION files")


@pytest.fixture(scope="session")
def interaction_sr_dir() -> Path:
    """A dataset folder with two or more SR recordings (000 and 002), for train on one, test on the other."""
    return _folder_of("HCTRL_INTERACTION_SR_DIR", "real SR recordings 000 and 002")


# CI runs the generated-input tests on the same examples every time (a failure there is reproducible);
# elsewhere hypothesis draws new examples on every run.
if os.environ.get("CI"):
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, print_blob=True)
    settings.load_profile("ci")


# --- strict JSON: every .json/.jsonl file written in this process, every stdout line a command printed ---------

_WRITTEN: set[str] = set()
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_APPEND | os.O_CREAT


class _NonStandard(ValueError):
    pass


def _refuse(token: str) -> Any:
    raise _NonStandard(token)


def strict_json_problem(text: str, lines: bool) -> str | None:
    """What makes ``text`` JSON that only a lenient parser reads (``NaN``, ``Infinity``), or ``None``; text that
    is no JSON at all is no concern here (tests write broken files on purpose, commands print tables).

    :param lines: each line of ``text`` may be a document too (a journal, a command's stdout).
    """
    for doc in [text, *(text.splitlines() if lines else [])]:
        try:
            json.loads(doc, parse_constant=_refuse)
        except _NonStandard as exc:
            return f"{exc} in {doc.strip()[:200]!r}"
        except ValueError:
            continue
    return None


def _audit(event: str, args: tuple[Any, ...]) -> None:
    """Records JSON files opened for writing or renamed into place (atomic writes) by this process."""
    if event == "open" and len(args) == 3:
        path, mode, flags = args
        if not (isinstance(mode, str) and any(c in mode for c in "wax+")) and not (mode is None and flags & _WRITE_FLAGS):
            return
    elif event == "os.rename":
        path = args[1]
    else:
        return
    if isinstance(path, (str, os.PathLike)):
        name = os.fspath(path)
        if isinstance(name, str) and name.endswith((".json", ".jsonl")):
            _WRITTEN.add(os.path.abspath(name))


sys.addaudithook(_audit)


def _written_problems() -> list[str]:
    paths = sorted(_WRITTEN)
    _WRITTEN.clear()
    problems = []
    for path in paths:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        problem = strict_json_problem(text, lines=path.endswith(".jsonl"))
        if problem:
            problems.append(f"{path}: not strict JSON: {problem}")
    return problems


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    try:
        result = yield
    except BaseException:
        _WRITTEN.clear()
        raise
    problems = _written_problems()
    if problems:
        raise AssertionError("; ".join(problems))
    return result


def _check_stdout(out: str | bytes, where: str) -> None:
    text = out.decode("utf-8", "replace") if isinstance(out, bytes) else out
    problem = strict_json_problem(text, lines=True)
    assert problem is None, f"{where} printed JSON that is not strict: {problem}"


@pytest.fixture(autouse=True, scope="session")
def _strict_json_stdout() -> Iterator[None]:
    """Checks each stdout a test reads (capsys, a child process's captured output) as it is read."""
    readouterr, communicate = CaptureFixture.readouterr, subprocess.Popen.communicate

    def read(self: CaptureFixture[Any]) -> Any:
        captured = readouterr(self)
        _check_stdout(captured.out, "a command (captured stdout)")
        return captured

    def talk(self: subprocess.Popen[Any], *args: Any, **kwargs: Any) -> tuple[Any, Any]:
        out, err = communicate(self, *args, **kwargs)
        if out:
            _check_stdout(out, f"{self.args!r}")
        return out, err

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(CaptureFixture, "readouterr", read)
        mp.setattr(subprocess.Popen, "communicate", talk)
        yield


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[pytest.TestReport]:
    """A passing test's stdout that it did not read is checked too."""
    report = yield
    if report.when == "call" and report.passed:
        problem = strict_json_problem(report.capstdout, lines=True)
        if problem:
            report.outcome = "failed"
            report.longrepr = f"stdout holds JSON that is not strict: {problem}"
    return report

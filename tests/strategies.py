"""Shared pieces of the bad-input tests: per-example deadline, one-line error checks, a TOML writer, and the
tally of generated inputs tried and passed (printed at the end of the pytest run)."""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import threading
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hctrl_sumo.errors import HctrlError


class Hang(BaseException):
    """An example ran past its deadline (a BaseException, so no ``except Exception`` in the code swallows it)."""


@contextlib.contextmanager
def deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` if the block runs longer than ``seconds`` (SIGALRM; main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _fire(signum: int, frame: Any) -> None:
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, _fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def assert_one_line(exc: BaseException, *names: str | Path, kind: type[HctrlError] = HctrlError) -> str:
    """``exc`` is a ``kind`` whose message is one non-empty line containing every one of ``names``."""
    assert isinstance(exc, kind), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert msg.strip() and "\n" not in msg and "\r" not in msg, repr(msg)
    for name in names:
        assert str(name) in msg, f"{name!r} not in {msg!r}"
    return msg


def tree_snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes), to check that a failed command changed nothing."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- TOML ------------------------------------------------------------------------------------------------------

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else toml_value(key)


def toml_value(value: Any) -> str:
    """One TOML value (inline tables for dicts inside arrays); floats may be nan or inf."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value)  # 'inf', '-inf' and every finite repr are valid TOML floats
    if isinstance(value, str):
        # JSON escapes are TOML escapes, except that TOML also wants DEL escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def toml_dumps(data: dict[str, Any], prefix: tuple[str, ...] = ()) -> str:
    """``data`` as a TOML document: scalars and arrays first, then one ``[table]`` per nested dict."""
    lines = [f"[{'.'.join(toml_key(k) for k in prefix)}]"] if prefix else []
    tables = []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{toml_key(key)} = {toml_value(value)}")
    text = "\n".join(lines) + "\n" if lines else ""
    for key, value in tables:
        text += "\n" + toml_dumps(value, (*prefix, key))
    return text


# --- tally of generated inputs ---------------------------------------------------------------------------------

_TALLY: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])


@contextlib.contextmanager
def tally(component: str, test: str) -> Iterator[None]:
    """Count one generated input of ``component`` as tried, and as passed when the block ends without error."""
    counts = _TALLY[(component, test)]
    counts[0] += 1
    yield
    counts[1] += 1


class _TallyReport:
    """Prints the tally in pytest's terminal summary (registered once by :func:`report_tally`)."""

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        if not _TALLY:
            return
        terminalreporter.section("generated bad inputs: tried / passed")
        per_component: dict[str, list[int]] = defaultdict(lambda: [0, 0])
        for (component, test), (tried, passed) in sorted(_TALLY.items()):
            terminalreporter.write_line(f"{component:8s} {test:55s} {tried:6d} tried {passed:6d} passed")
            per_component[component][0] += tried
            per_component[component][1] += passed
        for component, (tried, passed) in sorted(per_component.items()):
            terminalreporter.write_line(f"{component:8s} {'(all)':55s} {tried:6d} tried {passed:6d} passed")


@pytest.fixture(scope="session", autouse=False)
def report_tally(pytestconfig: pytest.Config) -> None:
    """Use (autouse in a module) to have the tally printed at the end of the run."""
    if not pytestconfig.pluginmanager.has_plugin("bad-input-tally"):
        pytestconfig.pluginmanager.register(_TallyReport(), "bad-input-tally")

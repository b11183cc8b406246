"""The documentation site: it builds with warnings as errors (a broken link, a missing reference, a config key
without a doc all fail), its references hold every option and key the code defines, and every command of the
tutorials runs as written.

A tutorial's commands are the ``$ `` lines of its ``console`` blocks (a line ending in ``\\`` goes on), run in
order by bash in one fresh folder with the repository's ``models``, ``maps`` and ``examples`` linked into it; the lines after
a command, up to the next, are what it printed. Commands shown in ``bash`` blocks (``sumo-gui``, ``ray start``
on a cluster's nodes) are shown, not run. A tutorial that names ``$HCTRL_INTERACTION_DIR`` or
``$HCTRL_INTERACTION_SR_DIR`` is skipped without that folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shlex
import subprocess
import sys
import textwrap
import typing
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.md"))
DATASET_VARIABLES = ("HCTRL_INTERACTION_DIR", "HCTRL_INTERACTION_SR_DIR")


def _sphinx(source: Path, out: Path, *extra: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sphinx", "-W", "-n", "--keep-going", "-q", "-b", "html", *extra,
                           str(source), str(out)], capture_output=True, text=True, timeout=timeout)


class _Text(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.parts: list[str] = []

    def handle_data(self, data: str) -> None:
        self.parts.append(data)


def _page_text(path: Path) -> str:
    parser = _Text()
    parser.feed(path.read_text())
    text = " ".join(" ".join(parser.parts).split())
    return text.translate(str.maketrans("‘’“”", "''\"\""))  # Sphinx's smart quotes, undone


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    proc = _sphinx(DOCS, out)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr[-4000:]
    return out


def _keys(cls: type, prefix: str = "") -> list[str]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out += _keys(hints[f.name], f"{prefix}{f.name}.")
        elif f.init:
            out.append(prefix + f.name)
    return out


@pytest.mark.slow
def test_site_builds_with_every_option_and_key_of_the_code(site):
    from hctrl_sumo.agents.runspec import RunSpec
    from hctrl_sumo.cli import build_parser
    from hctrl_sumo.envs.config import EnvConfig
    from hctrl_sumo.planning.bank import BankSpec

    for page in ("index", "getting-started", "concepts/index", "tutorials/index", "results/index"):
        assert (site / f"{page}.html").is_file(), page
    for cls, page in ((EnvConfig, "env-config"), (RunSpec, "run-spec"), (BankSpec, "bank")):
        text = _page_text(site / "reference" / f"{page}.html")
        missing = [key for key in _keys(cls) if key not in text]
        assert not missing, f"{page}: {missing}"
    text = _page_text(site / "reference" / "cli.html")
    for path, parser in _commands_of(build_parser(), "hctrl"):
        assert path in text, path
        options = [o for a in parser._actions for o in a.option_strings if o not in ("-h", "--help")]
        assert all(option in text for option in options), (path, [o for o in options if o not in text])
    sections, fenced = [], False
    for line in (DOCS / "results.md").read_text().splitlines():
        fenced ^= line.startswith("```")
        if not fenced and line.startswith("## "):
            sections.append(line[3:].replace("`", "").replace(" ", ""))
    pages = [_page_text(p).replace(" ", "") for p in sorted((site / "results").glob("*.html")) if p.stem != "index"]
    assert len(pages) == len(sections) > 10  # one page per experiment, every one of them
    for title in sections:
        assert sum(title in page for page in pages) >= 1, title


def _commands_of(parser: argparse.ArgumentParser, path: str):
    """Every sub-command below ``parser``: its ``hctrl ...`` path and its parser."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield f"{path} {name}", sub
                yield from _commands_of(sub, f"{path} {name}")


def test_a_config_key_without_a_doc_stops_the_build(tmp_path):
    (tmp_path / "specmod.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass, field

        @dataclass(frozen=True)
        class Spec:
            """A spec."""

            speed: float = field(default=1.0, metadata={"positive": True, "doc": "how fast [m/s]"})
            colour: str = "red"
    '''))
    (tmp_path / "conf.py").write_text(f"import sys\nsys.path[:0] = [{str(tmp_path)!r}, {str(DOCS / '_ext')!r}]\n"
                                      "extensions = ['hctrl_reference']\nexclude_patterns = ['_build']\n")
    (tmp_path / "index.rst").write_text("Spec\n====\n\n.. hctrl-config:: specmod.Spec\n")
    (tmp_path / "results.md").write_text("# Results\n")
    proc = _sphinx(tmp_path, tmp_path / "_build", timeout=300)
    assert proc.returncode != 0
    assert "Spec.colour" in proc.stderr and "has no 'doc'" in proc.stderr


def _commands(page: Path) -> list[tuple[str, list[str]]]:
    """The ``$`` commands of ``page``'s console blocks, each with the lines it is shown printing."""
    out: list[tuple[str, list[str]]] = []
    block = None
    for line in page.read_text().splitlines():
        if block is None:
            block = [] if line.strip() == "```console" else None
            continue
        if line.startswith("```"):
            block = None
        elif line.startswith("$ "):
            out.append((line[2:], []))
        elif out and out[-1][0].endswith("\\"):
            out[-1] = (out[-1][0] + "\n" + line, [])
        elif out:
            out[-1][1].append(line)
    return out


def _label(line: str) -> str:
    """What of a printed line does not change from run to run: the text before its first figure."""
    return re.split(r"\d", line, maxsplit=1)[0].strip()


@pytest.mark.slow
@pytest.mark.parametrize("page", TUTORIALS, ids=[p.stem for p in TUTORIALS])
def test_tutorial_commands_run_as_written(page, tmp_path):
    commands = _commands(page)
    if not commands:
        pytest.skip(f"{page.name}: no commands")
    text = page.read_text()
    for variable in DATASET_VARIABLES:
        if f"${variable}" in text and not os.environ.get(variable):
            pytest.skip(f"{variable} is not set ({page.name} runs on the dataset)")
    for name in ("models", "maps", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    for command, shown in commands:
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", command], cwd=tmp_path, env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)
        assert proc.returncode == 0, f"{page.name}: $ {command}\n{proc.stdout[-3000:]}"
        for line in shown:
            if _label(line):
                assert _label(line) in proc.stdout, f"{page.name}: $ {command}: no {_label(line)!r} in\n{proc.stdout}"


def _readme_commands() -> list[list[str]]:
    """The ``hctrl`` commands of the README's bash blocks, each split as the shell would (continuations joined)."""
    commands, block, line_so_far = [], False, ""
    for line in (ROOT / "README.md").read_text().splitlines():
        if line.startswith("```"):
            block = line.strip() == "```bash"
            continue
        if not block or line.lstrip().startswith("#"):
            continue
        line_so_far += line.rstrip("\\").strip() + " "
        if line.endswith("\\"):
            continue
        for part in line_so_far.split("&&"):
            words = shlex.split(part)
            if words and words[0] == "hctrl":
                commands.append(words[1:])
        line_so_far = ""
    return commands


def test_the_readme_is_a_front_door_whose_commands_the_cli_holds():
    from hctrl_sumo.cli import build_parser

    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 120, len(lines)
    commands = _readme_commands()
    names = {words[0] for words in commands}
    assert len(commands) >= 6 and {"demo", "convert", "train", "evaluate", "benchmark"} <= names, names
    subcommands = dict(_commands_of(build_parser(), "hctrl"))
    for words in commands:
        path, rest = "hctrl", list(words)
        while rest and f"{path} {rest[0]}" in subcommands:
            path = f"{path} {rest.pop(0)}"
        parser = subcommands[path]
        options = {o for a in parser._actions for o in a.option_strings}
        given = {w.split("=")[0] for w in rest if w.startswith("--")}
        assert given <= options, (path, sorted(given - options))
    every = {o for _, parser in subcommands.items() for a in parser._actions for o in a.option_strings}
    named = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", "\n".join(lines)))
    assert named <= every, sorted(named - every)  # an option the prose names is one the reference holds

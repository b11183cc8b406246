"""What the ``hctrl`` sub-commands share: the parser class, sub-command help, the option value types and output.

A bad value becomes argparse's one-line error (exit status 2), as every other user error does.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def one_line(message: object) -> str:
    """``message`` with its line breaks escaped: a value the user typed may hold one."""
    return str(message).replace("\r", "\\r").replace("\n", "\\n")


class Parser(argparse.ArgumentParser):
    """argparse's parser with one-line errors and the description first in ``--help``."""

    def error(self, message: str) -> None:  # one line, status 2, as for every other user error
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")

    def format_help(self) -> str:
        """argparse's help with the description (what the command does, an example) before the usage line."""
        formatter = self._get_formatter()
        formatter.add_text(self.description)
        formatter.add_usage(self.usage, self._actions, self._mutually_exclusive_groups)
        for group in self._action_groups:
            formatter.start_section(group.title)
            formatter.add_text(group.description)
            formatter.add_arguments(group._group_actions)
            formatter.end_section()
        formatter.add_text(self.epilog)
        return formatter.format_help()


def add_command(sub: Any, name: str, what: str, example: str) -> argparse.ArgumentParser:
    """A sub-command whose ``--help`` starts with ``what`` it does and an ``example`` command line."""
    return sub.add_parser(name, help=what[0].lower() + what.split("\n")[0][1:].rstrip("."),
                          description=f"{what}\n\nexample:\n  {example}",
                          formatter_class=argparse.RawDescriptionHelpFormatter)


ENV_CONFIG_HELP = ("TOML of env config keys, e.g. duration, [reward], [observation] controller = true "
                   "(a model is evaluated with the env config it was trained with)")

BANK_HELP = ("controller-bank spec TOML: [[bank.member]] tables of cilqr, ipopt, idm, sumo or a class of your own "
             "(default: the bundled cilqr9, the paper's nine CILQR planners)")


def bank_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bank", metavar="FILE.toml", help=BANK_HELP)


def with_bank(overrides: dict[str, Any] | None, bank: str | None) -> dict[str, Any] | None:
    """The env config ``overrides`` with ``--bank``'s spec, loaded here first: a malformed bank is one line (exit
    status 2) before any environment starts.

    :raises ConfigError: ``--bank`` and an ``--env-config`` that also names a bank.
    """
    if bank is None:
        return overrides
    from hctrl_sumo.errors import ConfigError
    from hctrl_sumo.planning.bank import load_bank, resolve_bank_path

    if overrides and "controllers" in overrides:
        raise ConfigError(f"--bank {bank} and the env config's controllers = {overrides['controllers']!r}: give one")
    load_bank(bank)
    # absolute: environments in other processes, or on other nodes, read it from where they run
    return {**(overrides or {}), "controllers": str(resolve_bank_path(bank).resolve())}


MAX_SEED = 2**31 - 1
"""Largest seed: SUMO reads --seed as a 32-bit int; numpy, gymnasium and torch take any seed from 0 up to it."""


def seed_arg(text: str) -> int:
    """A seed from 0 to :data:`MAX_SEED`."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid seed {text!r} (expected an integer)") from None
    if not 0 <= seed <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"seed {seed} out of range (0 to {MAX_SEED})")
    return seed


def int_at_least(text: str, low: int, name: str, what: str, expected: str) -> int:
    """``text`` as an integer of at least ``low``, else argparse's error (``what``: the invalid value's name)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid {what} {text!r} (expected {expected})") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"{name} must be at least {low}, got {value}")
    return value


def fold_arg(text: str) -> int:
    """A track-file number (``--fold``)."""
    return int_at_least(text, 0, "fold", "fold", "a track-file number")


FOLD_HELP = "leave-one-recording-out: track file K is the test split, the scenario's other recordings train"


def jobs_arg(text: str) -> int:
    """A positive number of jobs (``--jobs``)."""
    return int_at_least(text, 1, "jobs", "number of jobs", "a positive integer")


def positive_int(text: str) -> int:
    """A positive integer."""
    return int_at_least(text, 1, "the number", "number", "a positive integer")


def engine_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--engine`` and ``--address``: where ``what`` run."""
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help=f"where {what} run: here (default) or on Ray (pip install \"hctrl-sumo[ray]\")")
    p.add_argument("--address",
                   help="with --engine ray: the cluster (auto, HOST:PORT, ray://HOST:PORT; default a new local one)")


JOBS_HELP = "episodes run at once, one simulator process each (default: the CPUs); results do not change"


def frames_arg(text: str) -> tuple[int, int]:
    """An inclusive frame window ``A:B`` (``--frames``)."""
    from hctrl_sumo.sim.runner import parse_frames

    try:
        return parse_frames(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def json_arg(p: argparse.ArgumentParser, what: str) -> None:
    """The ``--json`` option: ``what`` the command prints as JSON on stdout."""
    p.add_argument("--json", action="store_true", help=f"print {what} on stdout")


def device_arg(text: str) -> str:
    """A torch device name (``--device``): checked here, so a typo is one line before any work."""
    if text in ("auto", "cpu"):  # SB3's auto: cuda when there is one; neither needs torch (seconds to import)
        return text
    import torch

    try:
        torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"invalid torch device {text!r} (e.g. cpu, cuda, cuda:1, auto)") from None
    return text


def print_json(obj: Any) -> None:
    from hctrl_sumo.fileio import json_text

    sys.stdout.write(json_text(obj) + "\n")


def print_path(path: object, as_json: bool) -> None:
    """The file a command wrote, on stdout: the path alone, or ``{"path": ...}`` with ``--json``."""
    if as_json:
        print_json({"path": str(path)})
    else:
        sys.stdout.write(f"{path}\n")


def episode_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--seed", type=seed_arg, default=0, help="the episode's reset seed, test split (default 0)")
    p.add_argument("--duration", type=float, help="episode time limit in s (default the environment's)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    json_arg(p, "the result (the file written) as one JSON object")

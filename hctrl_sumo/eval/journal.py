"""A policy's evaluation journal: one JSON line per finished episode, flushed to disk, so a killed evaluation
resumes where it stopped. A line is appended whole or not at all: a full disk leaves the journal as it was.

``out_dir/episodes/<policy>.jsonl`` starts with a header line naming the policy, the seed of episode 0, what
identifies the policy beyond its name (a model file's hash) and what identifies the episodes (scenario, split,
traffic, env config); a journal of anything else is refused on resume.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hctrl_sumo.errors import ConfigError
from hctrl_sumo.eval.metrics import EpisodeMetrics
from hctrl_sumo.fileio import append_whole, atomic_write_text, json_text, make_folder

JOURNAL_DIR = "episodes"


def journal_path(out_dir: str | Path, name: str) -> Path:
    """The journal file of policy ``name`` (a file-safe form of the name plus a short hash of it)."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")[:60]
    digest = hashlib.sha1(name.encode()).hexdigest()[:8]
    return Path(out_dir) / JOURNAL_DIR / f"{slug}-{digest}.jsonl"


def read_journal(path: Path, name: str, seed: int, identity: str | None = None,
                 episodes_of: Mapping[str, Any] | None = None) -> dict[int, EpisodeMetrics]:
    """The episodes recorded in ``path``, by index; a line cut short by a kill is dropped and the file repaired
    (removed when not even its header line is whole). A journal of another policy, model or set of episodes that
    holds no episode yet (a run that stopped before its first, e.g. at a model that did not load) is removed: nothing
    is lost, and the run starts it afresh.

    :param identity: what identifies the policy beyond its name (a model file's hash), or None.
    :param episodes_of: what identifies the episodes beyond their seeds (scenario, split, traffic), or None.
    :raises ConfigError: the journal belongs to another policy, model, seed or set of episodes.
    """
    if not path.is_file():
        return {}
    lines = path.read_text(encoding="utf-8").split("\n")
    complete, records, header = [], {}, None
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            data = json.loads(line)
        except json.JSONDecodeError:
            if k >= len(lines) - 2:  # the last line, written when the process was killed
                break
            raise ConfigError(f"{path}:{k + 1}: not a journal line") from None
        if k == 0:
            header = data
        else:
            m = EpisodeMetrics.from_json(data)
            records[m.episode] = m
        complete.append(line)
    if header is not None:
        try:
            _check_header(path, header, name, seed, identity, episodes_of)
        except ConfigError:
            if records:
                raise
            path.unlink()
            return {}
    repaired = "".join(ln + "\n" for ln in complete)
    if not complete:
        path.unlink()
    elif repaired != "\n".join(lines):
        atomic_write_text(path, repaired)
    return records


def _check_header(path: Path, data: Mapping[str, Any], name: str, seed: int, identity: str | None,
                  episodes_of: Mapping[str, Any] | None) -> None:
    if data.get("policy") != name or data.get("seed") != seed:
        raise ConfigError(
            f"{path}: holds policy {data.get('policy')!r} with seed {data.get('seed')!r}, not {name!r} "
            f"with seed {seed}; use the same --seed or another --out"
        )
    if data.get("identity") != identity:
        raise ConfigError(f"{path}: holds episodes of another {name!r} ({data.get('identity')}); use another --out")
    stored = data.get("episodes_of")
    if stored != (None if episodes_of is None else json.loads(json_text(dict(episodes_of)))):
        raise ConfigError(f"{path}: holds episodes of {stored}, not of {dict(episodes_of or {})}; use another --out")


class Journal:
    """The journal of one policy in ``out_dir``.

    :param out_dir: the evaluation's folder. :param name: the policy's name. :param seed: the seed of episode 0.
    :param identity: what identifies the policy beyond its name, or None.
    :param episodes_of: what identifies the episodes beyond their seeds, or None.
    """

    def __init__(self, out_dir: str | Path, name: str, seed: int, identity: str | None = None,
                 episodes_of: Mapping[str, Any] | None = None) -> None:
        self.path = journal_path(out_dir, name)
        self.name, self.seed, self.identity = name, seed, identity
        self.episodes_of = None if episodes_of is None else dict(episodes_of)

    def open(self, resume: bool = True) -> dict[int, EpisodeMetrics]:
        """The episodes already journaled (none unless ``resume``: the journal is started afresh), with the
        header written where the journal is new.

        :raises ConfigError: the journal belongs to another policy, model, seed or set of episodes.
        """
        make_folder(self.path.parent)
        if not resume and self.path.exists():
            self.path.unlink()
        done = read_journal(self.path, self.name, self.seed, self.identity, self.episodes_of)
        if not self.path.exists():
            self._append({"policy": self.name, "seed": self.seed, "identity": self.identity,
                          "episodes_of": self.episodes_of})
        return done

    def append(self, record: EpisodeMetrics) -> None:
        """Journal a finished episode (on disk when this returns).

        :raises OutputError: the line cannot be written (a full disk): the journal keeps the lines before it.
        """
        self._append(record.to_json())

    def _append(self, obj: Mapping[str, Any]) -> None:
        append_whole(self.path, (json_text(obj) + "\n").encode("utf-8"))

    def sort(self) -> None:
        """Rewrite the episode lines in episode order (atomically; untouched when already in order): episodes
        run side by side end in any order."""
        lines = self.path.read_text(encoding="utf-8").splitlines()
        records = lines[1:]
        ordered = sorted(records, key=lambda ln: json.loads(ln)["episode"])
        if ordered != records:
            atomic_write_text(self.path, "".join(ln + "\n" for ln in [lines[0], *ordered]))

"""The benchmark: every map of an INTERACTION dataset folder that has recordings, in one command.

Per map, its scenario found in the folder (:func:`~hctrl_sumo.dataset.scenario.from_dataset`):

- its conversion report (:func:`~hctrl_sumo.maps.convert.convert_map`, the network in ``maps/<map>/network``);
- each recording's fidelity in SUMO, replayed and SUMO-driven (:func:`~hctrl_sumo.sim.runner.run_recording`),
  kept in ``maps/<map>/fidelity/NNN-<agents>.json``;
- the policies in each agent mode (:func:`~hctrl_sumo.eval.evaluate.evaluate_scenario`): leave-one-recording-out
  where the map has two or more recordings (``maps/<map>/<agents>/fold-NNN``, each fold's test recording,
  ``episodes`` per fold), else the time split of its one recording (``maps/<map>/<agents>/time-split``);
- the figures of the report (:mod:`~hctrl_sumo.eval.benchmark_report`);

then the summary over maps (:mod:`~hctrl_sumo.eval.benchmark_summary`), written as ``benchmark.{md,csv,json}``,
and ``index.html``. Every step keeps its output, so a killed benchmark resumes: the evaluations from their
journals, fidelity and figures from their files. A map that fails (its conversion, a recording too short for an
episode) is a row with its one-line cause, and the others go on. No wall time goes into those files: the
steps' times go to ``timing.json``.
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from hctrl_sumo.agents.policies import split_policy_names
from hctrl_sumo.cluster import check_engine
from hctrl_sumo.dataset.scenario import Scenario, dataset_scenarios, from_dataset
from hctrl_sumo.errors import (
    ConfigError,
    EnvironmentCrash,
    HctrlError,
    ScenarioError,
    SimulatorFault,
)
from hctrl_sumo.eval.benchmark_report import map_figures, write_report
from hctrl_sumo.eval.benchmark_summary import summarise, write_summary
from hctrl_sumo.eval.evaluate import evaluate_scenario
from hctrl_sumo.fileio import atomic_write_json, check_folder
from hctrl_sumo.maps.convert import convert_map
from hctrl_sumo.sim.runner import AGENTS, run_recording

DEFAULT_POLICIES = "cilqr:all,random,sumo"
"""The whole bank, random switching and SUMO's driver."""
DEFAULT_EPISODES = 20
TIME_SPLIT = "time-split"
"""The folder of a map with one recording: its test episodes start in the recording's last 30 %."""
SPEED_KEYS = ("sim_steps_per_s", "bare_sumo_steps_per_s")
"""What :func:`run_recording` measures of the machine, not of the recording: kept in ``timing.json`` only."""
TIMING_FILE = "timing.json"


def find_maps(dataset_dir: str | Path, pattern: str = "*") -> tuple[list[str], list[str]]:
    """The maps of ``dataset_dir`` whose name matches ``pattern`` (a shell glob): those with recordings (the
    benchmark's) and those without. As in a shell, a hidden map (a name starting with ``.``, such as the released
    dataset's ``.TestScenarioForScripts``) is matched only by a pattern that starts with ``.`` itself.

    :raises ScenarioError: no such folder, no map in it, or none that matches.
    """
    root = Path(dataset_dir)
    if not root.is_dir():
        raise ScenarioError(f"{root}: dataset folder not found")
    names = dataset_scenarios(root)
    if not names:
        raise ScenarioError(f"{root}: no maps/*.osm (expected the INTERACTION layout: maps/, recorded_trackfiles/)")
    chosen = [n for n in names if fnmatch.fnmatchcase(n, pattern) and (pattern.startswith(".") or not
                                                                        n.startswith("."))]
    if not chosen:
        raise ScenarioError(f"{root}: no map matches --maps {pattern!r} (maps there: {', '.join(names)})")
    with_recordings = [n for n in chosen if from_dataset(root, n).available()]
    if not with_recordings:
        raise ScenarioError(f"{root}: no map of {', '.join(chosen)} has recordings "
                            "(recorded_trackfiles/<map>/vehicle_tracks_NNN.csv)")
    return with_recordings, [n for n in chosen if n not in with_recordings]


def splits_of(scenario: Scenario) -> list[tuple[str, int | None]]:
    """The evaluations of a map in one agent mode, as (folder name, fold): a fold per recording where it has two
    or more, else its one recording split in time."""
    recordings = scenario.available()
    if len(recordings) >= 2:
        return [(f"fold-{k:03d}", k) for k in recordings]
    return [(TIME_SPLIT, None)]


class Timing:
    """Wall times of the benchmark's steps, in ``timing.json``: this run's, and the sum over every run of the same
    output folder (a resumed run adds its own)."""

    def __init__(self, out: Path) -> None:
        self.path = out / TIMING_FILE
        try:
            self.total: dict[str, float] = dict(json.loads(self.path.read_text(encoding="utf-8"))["total_s"])
        except (OSError, ValueError, KeyError, TypeError):
            self.total = {}
        self.run: dict[str, float] = {}
        self.speed: dict[str, Any] = {}

    @contextlib.contextmanager
    def step(self, key: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            seconds = round(time.perf_counter() - started, 2)
            self.run[key] = seconds
            self.total[key] = round(self.total.get(key, 0.0) + seconds, 2)
            self.save()

    def save(self) -> None:
        atomic_write_json(self.path, {"this_run_s": self.run, "total_s": self.total, "replay_speed": self.speed})


def _cause(exc: BaseException) -> str:
    """A failure as the report's one line: the CLI's prefixes for what is not the user's input."""
    prefix = {EnvironmentCrash: "internal error: ", SimulatorFault: "simulator error: "}.get(type(exc), "")
    return prefix + " ".join(str(exc).split())


@contextlib.contextmanager
def _engine_session(engine: str, address: str | None) -> Iterator[None]:
    """With Ray: one session for every evaluation, its episode actors kept from one evaluation to the next."""
    if engine != "ray":
        yield
        return
    from hctrl_sumo.cluster import ray_session
    from hctrl_sumo.eval.ray_engine import kept_actors

    with ray_session(address), kept_actors():
        yield


def check_agents(agents: Sequence[str]) -> tuple[str, ...]:
    """The agent modes, checked: each of :data:`~hctrl_sumo.sim.runner.AGENTS`, none twice.

    :raises ConfigError: an unknown or repeated mode, or none.
    """
    modes = tuple(a.strip() for a in agents if a.strip())
    if not modes:
        raise ConfigError(f"agents: expected one or more of {', '.join(AGENTS)}")
    for k, mode in enumerate(modes):
        if mode not in AGENTS:
            raise ConfigError(f"agents: unknown mode {mode!r} (expected {' or '.join(AGENTS)})")
        if mode in modes[:k]:
            raise ConfigError(f"agents: {mode!r} given twice")
    return modes


def run_benchmark(
    dataset_dir: str | Path,
    out_dir: str | Path,
    maps: str = "*",
    policies: str = DEFAULT_POLICIES,
    episodes: int = DEFAULT_EPISODES,
    agents: Sequence[str] = AGENTS,
    seed: int = 0,
    env_config: Mapping[str, Any] | None = None,
    jobs: int | None = None,
    engine: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Benchmark ``policies`` on every map of ``dataset_dir`` with recordings; write the summary and the report.

    :param maps: a shell glob of map names (``DR_USA_*``).
    :param policies: comma-separated policy names, as ``hctrl evaluate`` takes them.
    :param episodes: per fold (or time split) and agent mode.
    :param agents: the agent modes evaluated (fidelity is measured in both).
    :param seed: episode ``i`` of every evaluation is reset with ``seed + i``; the episode figures use ``seed``.
    :param env_config: env config keys for every evaluation (``--env-config``).
    :param jobs: episodes at once (local engine), or actors (Ray); results do not depend on it.
    :param engine: ``local`` or ``ray``; ``address`` the cluster with Ray.
    :return: the ``benchmark.json`` object; its ``failed`` lists the maps that failed.
    :raises ScenarioError, PolicyError, ConfigError, OutputError, EngineError: bad input, before anything is written.
    """
    check_engine(engine, address)
    if episodes <= 0:
        raise ConfigError(f"episodes must be positive, got {episodes}")
    modes = check_agents(agents)
    split_policy_names(policies)
    out = check_folder(out_dir)
    names, without = find_maps(dataset_dir, maps)
    root = Path(dataset_dir)
    timing = Timing(out)
    settings = {"dataset_dir": str(dataset_dir), "maps": maps, "policies": policies, "episodes": episodes,
                "agents": list(modes), "seed": seed, "env_config": dict(env_config or {})}
    results: dict[str, dict[str, Any]] = {}
    with _engine_session(engine, address):
        for name in names:
            results[name] = _run_map(root, name, out, settings, timing, jobs, engine, address, progress)
    summary = summarise(settings, results, without, out)
    with timing.step("report"):
        write_summary(summary, out)
        write_report(summary, out)
    return summary


def _run_map(root: Path, name: str, out: Path, settings: Mapping[str, Any], timing: Timing, jobs: int | None,
             engine: str, address: str | None, progress: bool) -> dict[str, Any]:
    """One map's conversion, fidelity, evaluations and figures; a failure is the map's ``error``."""
    folder = out / "maps" / name
    entry: dict[str, Any] = {"status": "ok"}
    try:
        scenario = from_dataset(root, name)
        entry["recordings"] = [f"{k:03d}" for k in scenario.available()]
        with timing.step(f"{name}/conversion"):
            entry["conversion"] = conversion(scenario, folder / "network")
        entry["fidelity"] = {}
        for k in scenario.available():
            entry["fidelity"][f"{k:03d}"] = {mode: fidelity(root, name, k, mode, folder / "fidelity", timing)
                                            for mode in AGENTS}
        entry["evaluations"] = {}
        for mode in settings["agents"]:
            entry["evaluations"][mode] = []
            for label, fold in splits_of(scenario):
                where = folder / mode / label
                with timing.step(f"{name}/{mode}/{label}"):
                    evaluate_scenario(name, root, settings["policies"], settings["episodes"], settings["seed"],
                                      where, agents=mode, progress=progress, show=False,
                                      env_config=settings["env_config"] or None, jobs=jobs, fold=fold,
                                      engine=engine, address=address)
                entry["evaluations"][mode].append({"split": label, "test": _test_of(scenario, fold), "fold": fold,
                                                   "agents": mode, "dir": where.relative_to(out).as_posix()})
        first = entry["evaluations"][settings["agents"][0]][0]
        with timing.step(f"{name}/figures"):
            entry["figures"] = map_figures(scenario, root, out, folder / "figures", first, settings,
                                           entry["fidelity"])
    except (HctrlError, SimulatorFault, EnvironmentCrash) as exc:
        entry = {"status": "failed", "error": _cause(exc), **{k: v for k, v in entry.items() if k != "status"}}
    return entry


def _test_of(scenario: Scenario, fold: int | None) -> str:
    tested = scenario.test if fold is None else (fold,)
    return ",".join(f"{k:03d}" for k in tested)


def conversion(scenario: Scenario, folder: Path) -> dict[str, Any]:
    """The map's conversion report (:meth:`~hctrl_sumo.maps.convert.ConversionReport.to_json`) without its wall
    time and with the map's file name for its path.

    :raises MapError: the map cannot be converted, or its conversion misses a guarantee (the first one named).
    """
    from hctrl_sumo.errors import MapError

    report = convert_map(scenario.map_path, folder)
    data = {k: v for k, v in report.to_json().items() if k != "seconds"}
    data["map"] = scenario.map_path.name
    if report.problems:
        raise MapError(f"{scenario.map_path.name}: converted, but {'; '.join(report.problems)}")
    return data


def fidelity(root: Path, name: str, number: int, mode: str, folder: Path, timing: Timing) -> dict[str, Any]:
    """Recording ``number`` of map ``name`` run whole in SUMO in ``mode`` (:func:`run_recording`'s report without
    the machine's speed), from ``folder/NNN-<mode>.json`` where an earlier run of the benchmark left it."""
    path = folder / f"{number:03d}-{mode}.json"
    if path.is_file():
        with contextlib.suppress(ValueError):
            return dict(json.loads(path.read_text(encoding="utf-8")))
    with timing.step(f"{name}/fidelity/{number:03d}-{mode}"):
        report = run_recording(name, number, dataset_dir=root, agents=mode).as_dict()
    timing.speed[f"{name}/{number:03d}-{mode}"] = {k: report.pop(k) for k in SPEED_KEYS if k in report}
    atomic_write_json(path, report)
    return json.loads(path.read_text(encoding="utf-8"))

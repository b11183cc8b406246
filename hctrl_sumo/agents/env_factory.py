"""Making environments: from scenario names to gymnasium environments, and an environment in its own process.

libsumo runs one simulation per process, so any second environment (the evaluation env beside a training
env, an env that may crash) lives in a :class:`SubprocessEnv`.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import multiprocessing.connection
import sys
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym

from hctrl_sumo.agents.policies import BankIndex
from hctrl_sumo.dataset.scenario import dataset_spec_names, load_scenario
from hctrl_sumo.envs.config import load_env_config  # noqa: F401  (the commands read --env-config from here)
from hctrl_sumo.errors import ConfigError, EnvironmentCrash, HctrlError, ScenarioError, SimulationError
from hctrl_sumo.planning.threads import set_plan_threads

BUNDLED_ENV_IDS = {"intersection": "hctrl/Intersection-v0", "roundabout": "hctrl/Roundabout-v0"}
DATASET_ENV_ID = "hctrl/INTERACTION-v0"


def env_id_for(scenario: str, dataset_dir: str | Path | None) -> str:
    """The registered env id for a scenario: a bundled one, or any scenario of an INTERACTION folder.

    :param scenario: ``intersection`` or ``roundabout`` (bundled), or a scenario name of ``dataset_dir``.
    :param dataset_dir: an INTERACTION dataset folder, or ``None`` for the bundled scenarios.
    :raises ScenarioError: an unknown bundled scenario name.
    """
    if dataset_dir is not None:
        return DATASET_ENV_ID
    if scenario in dataset_spec_names():
        raise ScenarioError(f"scenario '{scenario}' is a spec of an INTERACTION dataset scenario; pass --dataset-dir")
    if scenario not in BUNDLED_ENV_IDS:
        raise ScenarioError(
            f"unknown scenario '{scenario}' (bundled: {', '.join(BUNDLED_ENV_IDS)}; pass --dataset-dir for others)"
        )
    return BUNDLED_ENV_IDS[scenario]


def env_config_for(scenario: str, dataset_dir: str | Path | None, agents: str | None = None,
                   overrides: Mapping[str, Any] | None = None, fold: int | None = None) -> dict[str, Any]:
    """The env config selecting ``scenario`` (of ``dataset_dir`` when given) and the traffic mode.

    :param agents: ``replay`` or ``reactive`` (the env's default when ``None``).
    :param overrides: further env config keys (from :func:`~hctrl_sumo.envs.config.load_env_config`).
    :param fold: leave-one-recording-out: this track-file number is the test split, the others train.
    :raises ScenarioError: a ``fold`` that is not a recording of the scenario (checked here, before any env).
    """
    config: dict[str, Any] = dict(overrides or {})
    if dataset_dir is not None:
        config.update(scenario=scenario, dataset_dir=str(dataset_dir))
    if agents is not None:
        config["agents"] = agents
    if fold is not None:
        load_scenario(scenario, dataset_dir).fold(fold)
        config["fold"] = fold
    return config


def scenario_envs(scenarios: str, dataset_dir: str | Path | None, agents: str | None = None,
                  overrides: Mapping[str, Any] | None = None,
                  fold: int | None = None) -> list[tuple[str, dict[str, Any]]]:
    """(env id, env config) of each of comma-separated ``scenarios`` (``intersection,roundabout``), for one
    coordinator trained in all of them; arguments as :func:`env_config_for`.

    :raises ConfigError: no scenario, one given twice, or ``fold`` with several scenarios.
    :raises ScenarioError: an unknown scenario, a bad ``fold``.
    """
    names = [s.strip() for s in scenarios.split(",")]
    if not all(names) or len(set(names)) < len(names):
        raise ConfigError(f"scenario {scenarios!r}: expected one or more different scenarios, separated by commas")
    if len(names) > 1 and fold is not None:
        raise ConfigError("fold: leave-one-recording-out picks a recording of one scenario, not of several")
    return [(env_id_for(n, dataset_dir), env_config_for(n, dataset_dir, agents, overrides, fold)) for n in names]


def controller_v_refs(env: gym.Env) -> tuple[float, ...]:
    """The reference speed (m/s) of each action of a coordinator env, from its controller bank.

    :raises ConfigError: the env has no controller bank.
    """
    bank = getattr(env.unwrapped, "bank", None)
    if bank is None:
        raise ConfigError(f"environment {env.spec.id if env.spec else env!r} has no controller bank")
    return tuple(float(v) for v in bank.spec.v_refs)


def controller_index(env: gym.Env) -> BankIndex:
    """Action index by the names the policies give a coordinator env's controllers: each CILQR or IPOPT member's
    reference speed (m/s; the first member of a speed) and every member's name; with the bank's names and digest.

    :raises ConfigError: the env has no controller bank.
    """
    bank = getattr(env.unwrapped, "bank", None)
    if bank is None:
        raise ConfigError(f"environment {env.spec.id if env.spec else env!r} has no controller bank")
    index = BankIndex()
    index.record = {"names": list(bank.names), "digest": bank.digest}
    for k, member in enumerate(bank.members):
        if member.kind in ("cilqr", "ipopt"):
            index.setdefault(float(member.v_ref), k)
    index.update({member.name: k for k, member in enumerate(bank.members)})
    return index


def make_env(env_id: str, config: Mapping[str, Any] | None = None, **kwargs: Any) -> gym.Env:
    """``gymnasium.make(env_id, config=config)``, with the project's ids registered first.

    :param env_id: a registered id, or ``module:id`` (gymnasium imports ``module`` first).
    :param config: the env's config dict (highway-env style); omitted from the call when ``None``.
    :param kwargs: passed on to ``gymnasium.make`` (e.g. ``render_mode``).
    :raises ConfigError: an id gymnasium does not know.
    """
    if env_id.startswith("hctrl/"):
        importlib.import_module("hctrl_sumo.envs")  # registers the hctrl/ ids
    if config is not None:
        kwargs["config"] = dict(config)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ConfigError(f"environment '{env_id}': {exc}") from None


def _crash_report(exc: BaseException) -> tuple[str, str]:
    """One line naming an unexpected exception and the innermost frame that raised it, and its full traceback."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""
    message = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {message}{where}", "".join(traceback.format_exception(exc))


def _worker(conn: multiprocessing.connection.Connection, payload: bytes, plan_threads: int | None) -> None:
    env = None
    try:
        try:
            set_plan_threads(plan_threads)
            env = cloudpickle.loads(payload)()
        except HctrlError:
            raise
        except Exception as exc:  # reported to the parent; nothing is printed by the child
            conn.send(("crash", _crash_report(exc)))
            return
        conn.send(("ok", (env.observation_space, env.action_space)))
        while True:
            cmd, args = conn.recv()
            if cmd == "close":
                break
            try:
                if cmd == "reset":
                    result = env.reset(**args)
                elif cmd == "step":
                    result = env.step(args)
                else:
                    result = cloudpickle.loads(args)(env)
                conn.send(("ok", result))
            except HctrlError as exc:
                conn.send(("error", exc))
            except Exception as exc:
                conn.send(("crash", _crash_report(exc)))
    except HctrlError as exc:
        conn.send(("error", exc))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        if env is not None:
            env.close()
        conn.close()


FORKSERVER_PRELOAD = ["__main__", "hctrl_sumo.envs.bundled"]
"""What the fork server of :class:`SubprocessEnv` imports before forking children: the main module (as by default:
a script's own env registrations) and the environments' modules."""
_RAY_WORKER_MAIN = ("ray", "_private", "workers", "default_worker.py")


def forkserver_preload() -> list[str]:
    """:data:`FORKSERVER_PRELOAD`, less the main module in a Ray worker (an evaluation's actor), whose main module is
    Ray's own: nothing of the user's, and a second of CPU to import again in each actor's fork server."""
    main = getattr(sys.modules.get("__main__"), "__file__", None) or ""
    if Path(main).parts[-len(_RAY_WORKER_MAIN):] == _RAY_WORKER_MAIN:
        return [m for m in FORKSERVER_PRELOAD if m != "__main__"]
    return list(FORKSERVER_PRELOAD)


class SubprocessEnv(gym.Env):
    """An environment built by ``env_fn`` in a child process, driven through a pipe.

    The user's errors raised inside (:class:`HctrlError`) are re-raised here unchanged, any other exception as
    an :class:`EnvironmentCrash` naming it (the child prints nothing); a child that dies (killed, segfault in the
    simulator) becomes a :class:`SimulationError` naming its exit code.

    :param env_fn: builds the environment; pickled with cloudpickle, so a closure is fine.
    :param plan_threads: the threads the child's bank plans on (:func:`~hctrl_sumo.planning.threads.set_plan_threads`;
        default one per CPU the child may use).
    """

    def __init__(self, env_fn: Callable[[], gym.Env], plan_threads: int | None = None) -> None:
        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            # the fork server imports the environment's modules once, so that each child after the first starts
            # without importing them again (an evaluation's workers, a Ray actor's env after a config change)
            ctx.set_forkserver_preload(forkserver_preload())
        else:
            ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_worker, args=(child, cloudpickle.dumps(env_fn), plan_threads),
                                    daemon=True)
        self._process.start()
        child.close()
        self.observation_space, self.action_space = self._receive()

    @property
    def pid(self) -> int | None:
        """The child's process id."""
        return self._process.pid

    def _receive(self) -> Any:
        try:
            status, value = self._conn.recv()
        except (EOFError, ConnectionResetError, OSError):
            self._process.join(timeout=5)
            raise SimulationError(f"environment process died (exit code {self._process.exitcode})") from None
        if status == "error":
            raise value
        if status == "crash":
            raise EnvironmentCrash(*value)
        return value

    def _call(self, cmd: str, args: Any) -> Any:
        try:
            self._conn.send((cmd, args))
        except (BrokenPipeError, ConnectionResetError, OSError):
            self._process.join(timeout=5)
            raise SimulationError(f"environment process died (exit code {self._process.exitcode})") from None
        return self._receive()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        return self._call("reset", {"seed": seed, "options": options})

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        return self._call("step", action)

    def call(self, fn: Callable[[gym.Env], Any]) -> Any:
        """``fn(env)`` run in the child on the environment; its result must be picklable."""
        return self._call("call", cloudpickle.dumps(fn))

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=10)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        self._conn.close()

"""Ray, the optional engine for work past one machine: importing it, starting or joining a cluster.

Ray is an extra (``pip install "hctrl-sumo[ray]"``) and is imported only by the commands that ask for it
(``--engine ray``). Without ``--address`` a local Ray instance is started for the command and stopped after it
(even where ``RAY_ADDRESS`` is set); ``--address auto`` joins the cluster named by ``RAY_ADDRESS``, else the one
this machine joined with ``ray start``; ``HOST:PORT`` a cluster's head and ``ray://HOST:PORT`` a head through the
Ray client (``ray start --head --ray-client-server-port PORT``).
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import sys
import time
from collections.abc import Iterator
from types import ModuleType
from typing import Any

from hctrl_sumo.errors import ConfigError
from hctrl_sumo.numeric import numpy_env

ENGINES = ("local", "ray")
"""Where a command's work runs: in this machine's processes, or as Ray tasks and actors."""

INSTALL_HINT = 'pip install "hctrl-sumo[ray]"'

_HOST_PORT = re.compile(r"^(?:ray://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")
CONNECT_TIMEOUT_S = 5.0
"""How long a head's port may take to accept a connection before the address is called unreachable (Ray itself
would wait minutes for a GCS that is not there)."""
CLIENT_INIT_ATTEMPTS = 3
"""How many times a ``ray://`` connection is tried when the head answers but fails to start this client's own
server process. The head's proxy forks one per client from a process with gRPC threads; with gRPC's fork support
on (grpcio's default), the child can die before it runs (``epoll_wait error: Bad file descriptor`` in the head's
``ray_client_server_PORT.err``), most often for a fresh head's first client, and the proxy answers after its 30 s
channel timeout. A head started with ``GRPC_ENABLE_FORK_SUPPORT=0`` does not do it; the next client gets a process
of its own."""
_CLIENT_INIT_FAILED = "Initialization failure from server"


class EngineError(ConfigError):
    """The engine asked for cannot run: Ray is not installed, or its cluster cannot be reached."""


RAY_SETTINGS = {
    # Ray's usage reporting would try to reach the network from every node; nothing here needs it.
    "RAY_USAGE_STATS_ENABLED": "0",
    # Ray prints a line on the driver's stdout for every task it is about to retry; the engines count retried
    # episodes once and say nothing of them, and stdout is kept for --json.
    "RAY_enable_output_error_log_if_still_retry": "0",
}
"""Ray settings of this process, where the environment does not set them (read by Ray when it loads)."""


def import_ray() -> ModuleType:
    """The ``ray`` module.

    :raises EngineError: Ray is not installed, naming the command that installs it.
    """
    for key, value in RAY_SETTINGS.items():
        os.environ.setdefault(key, value)
    try:
        import ray
    except ImportError:
        raise EngineError(f"--engine ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def check_engine(engine: str, address: str | None) -> None:
    """Check ``--engine`` and ``--address`` before any work or output: Ray importable, the head reachable.

    :raises EngineError: an unknown engine, ``--address`` without ``--engine ray``, Ray missing, a malformed or
        unreachable address.
    """
    if engine not in ENGINES:
        raise EngineError(f"--engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    if engine != "ray":
        if address is not None:
            raise EngineError("--address is for --engine ray")
        return
    import_ray()
    named = f"--address {address}"
    if address == "auto" and os.environ.get("RAY_ADDRESS"):
        address = os.environ["RAY_ADDRESS"]
        named = f"--address auto (RAY_ADDRESS={address})"
    if address is None or address == "auto":  # Ray finds the cluster this machine joined, or says there is none
        return
    match = _HOST_PORT.match(address)
    if match is None:
        raise EngineError(f"{named}: expected auto, HOST:PORT or ray://HOST:PORT")
    host, port = match.group(1).strip("[]"), int(match.group(2))
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        why = exc.strerror or str(exc) or type(exc).__name__
        raise EngineError(f"{named}: no Ray cluster answers there ({why}); start one with "
                          f"`ray start --head` or leave --address out for a local one") from None


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray connected for the block: the cluster at ``address``, or a local instance started for it.

    A Ray already connected in this process (a caller's own ``ray.init``) is used as it is and left connected.
    While this block connects, stdout is stderr (Ray prints the cluster's reports on it).

    :param address: ``None`` (start a local instance), ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``.
    :param num_cpus: CPUs of a local instance (default: this machine's); ignored when joining a cluster.
    :raises EngineError: Ray missing, or the cluster not reachable.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    check_engine("ray", address)
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": True, "logging_level": "ERROR"}
    if address is None:
        kwargs.update(num_cpus=num_cpus, include_dashboard=False)
    elif numpy_env():  # a local instance's workers inherit this process's environment; a cluster's are told
        kwargs.update(runtime_env={"env_vars": numpy_env()})
    # Ray prints what the cluster reports to this driver (a worker lost mid-task) on stdout, which is kept for
    # the command's own output (--json): to stderr with it while connected
    with contextlib.redirect_stdout(sys.stderr):
        _init(ray, "local" if address is None else address, kwargs)
        try:
            yield ray
        finally:
            ray.shutdown()


def _init(ray: ModuleType, address: str, kwargs: dict[str, Any]) -> None:
    """``ray.init``, tried again (after 1 s, then 2 s) where a Ray client's server failed to start its session."""
    for attempt in range(CLIENT_INIT_ATTEMPTS):
        try:
            ray.init(address=address, **kwargs)
            return
        except ConnectionError as exc:
            client = address if address != "auto" else os.environ.get("RAY_ADDRESS", "")
            transient = client.startswith("ray://") and _CLIENT_INIT_FAILED in str(exc)
            if not transient or attempt == CLIENT_INIT_ATTEMPTS - 1:
                raise EngineError(f"--address {address}: {' '.join(str(exc).split())}") from None
        print(f"hctrl: --address {address}: the head's Ray client server did not start this session (a head started "
              f"without GRPC_ENABLE_FORK_SUPPORT=0 can do this); trying again in {2 ** attempt} s", file=sys.stderr)
        time.sleep(2.0 ** attempt)


def cluster_cpus() -> int:
    """The CPUs of the connected Ray cluster (at least 1)."""
    ray = import_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))

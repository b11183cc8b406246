"""A real two-node Ray cluster on loopback for the tests: a head and a second node, each `ray start --block`
with a loopback ``--node-ip-address``.

Each node is started in a session of its own, with a temp dir of the test's own, and stopped by signalling the
processes it started (by pid), so no other Ray on the machine is touched.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TESTS = REPO / "tests"
OBJECT_STORE_BYTES = 80 * 1024 * 1024

# Ray replaces 127.0.0.1 (and localhost) by the machine's outward address, to be reachable from other machines;
# the nodes take other loopback addresses, which it keeps, so that the whole cluster stays on loopback.
HEAD_IP, NODE_IP = "127.0.0.2", "127.0.0.3"
# A fixed cluster whose drivers read no worker logs needs neither the autoscaler's monitor nor the log monitors:
# fewer processes competing with the simulators for the test machine's CPUs
LEAN = ("--no-monitor", "--include-log-monitor", "false")
# Ray with token authentication on by default (2.61 here) refuses `ray start --head` without a token (a bare
# ray.init() makes one in ~/.ray/auth_token): the test cluster and its drivers share one of their own, whatever the
# home folder holds.
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
# The nodes as the README starts them: the head's client proxy forks a server per client, which gRPC's fork support
# can kill before it runs (the first client of 3 of 11 fresh heads here); with it off, none of 16 clients of 8 heads
NODE_ENV = {"GRPC_ENABLE_FORK_SUPPORT": "0"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_env() -> dict[str, str]:
    """The environment of the nodes and of the test's drivers: the project and tests/ importable (tiny_env)."""
    path = os.pathsep.join([str(REPO), str(TESTS), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return {**os.environ, **RAY_ENV, "PYTHONPATH": path}


def _descendants(pids: list[int]) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], list(pids)
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


class LoopbackCluster:
    """Head on 127.0.0.2:port with one CPU, a second node on 127.0.0.3 with one CPU; ``address`` is the head's,
    ``client_address`` its Ray client server's."""

    def __init__(self, cpus_per_node: int = 1) -> None:
        self.temp = Path(tempfile.mkdtemp(prefix="hr", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
        self.port = free_port()
        self.address = f"{HEAD_IP}:{self.port}"
        self.client_address = f"ray://{HEAD_IP}:{free_port()}"
        """The head's Ray client server."""
        self.cpus = cpus_per_node
        self.procs: list[subprocess.Popen] = []
        self.nodes: list[subprocess.Popen] = []
        """The `ray start` process of each node that started: the head, then the second node."""

    def _start(self, ip: str, *args: str) -> None:
        cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--block", "--node-ip-address", ip,
               "--num-cpus", str(self.cpus), "--object-store-memory", str(OBJECT_STORE_BYTES), "--temp-dir",
               str(self.temp), "--disable-usage-stats", *LEAN, *args]
        log = open(self.temp / f"node{len(self.procs)}.log", "wb")
        self.procs.append(subprocess.Popen(cmd, env={**child_env(), **NODE_ENV}, stdout=log, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, start_new_session=True))

    def start(self, timeout: float = 180.0) -> LoopbackCluster:
        """Start both nodes; a node that gives up starting (Ray waits 30 s for its raylet, which a loaded machine
        can exceed) is started again. The second node is started as soon as the head's port answers."""
        head = (HEAD_IP, "--head", "--port", str(self.port), "--include-dashboard", "false",
                "--ray-client-server-port", self.client_address.rsplit(":", 1)[1])
        for args, ready, what in ((head, lambda: _accepts(HEAD_IP, self.port), "the head"),
                                  ((NODE_IP, "--address", self.address), self._two_nodes, "the second node")):
            for attempt in range(3):
                self._start(*args)
                if self._wait(ready, timeout):
                    self.nodes.append(self.procs[-1])
                    break
            else:
                raise RuntimeError(f"{what} of the test Ray cluster did not start: {self.logs()}")
        return self

    def start_in_background(self) -> LoopbackCluster:
        """Start both nodes in a thread of this process; :meth:`started` waits for them."""
        self._failure: BaseException | None = None

        def start() -> None:
            try:
                self.start()
            except BaseException as exc:  # raised again by started()
                self._failure = exc

        self._starting = threading.Thread(target=start, name="ray-cluster-start", daemon=True)
        self._starting.start()
        return self

    def started(self) -> LoopbackCluster:
        """The cluster, once both nodes started in the background are up (their failure raised here)."""
        self._starting.join()
        if self._failure is not None:
            raise self._failure
        return self

    def _two_nodes(self, timeout: float = 180.0) -> bool:
        """Whether the cluster has two live nodes within ``timeout`` s, asked by one driver that waits for them (a
        driver is slow to start)."""
        code = ("import time, ray; ray.init(address=%r, log_to_driver=False, logging_level='ERROR')\n"
                "while sum(n['Alive'] for n in ray.nodes()) < 2: time.sleep(0.5)" % self.address)
        probe = subprocess.Popen([sys.executable, "-c", code], env=child_env(), stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout
        try:
            while probe.poll() is None:
                if self.procs[-1].poll() is not None or time.monotonic() > deadline:
                    return False
                time.sleep(0.2)
            return probe.returncode == 0
        finally:
            if probe.poll() is None:
                probe.kill()
                probe.wait()

    def _wait(self, ready, timeout: float) -> bool:
        """Whether ``ready()`` came true before the last node started exited or ``timeout`` s passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.procs[-1].poll() is None:
            if ready():
                return True
            time.sleep(0.2)
        return False

    def nodes_of(self, pids: list[int]) -> set[int]:
        """The nodes (0: the head, 1: the second) that started any of the processes ``pids``."""
        return {k for k, node in enumerate(self.nodes) if set(pids) & set(_descendants([node.pid]))}

    def logs(self) -> str:
        return " | ".join(p.read_text(errors="replace")[-500:] for p in sorted(self.temp.glob("node*.log")))

    def client_logs(self) -> str:
        """The head's Ray client server logs (its proxy's, and those of the server it starts for each client)."""
        return " | ".join(f"{p.name}: {p.read_text(errors='replace')[-800:]}"
                          for p in sorted(self.temp.glob("session_*/logs/ray_client_server*.err")))

    def stop(self) -> None:
        if getattr(self, "_starting", None) is not None:
            self._starting.join()
        pids = _descendants([p.pid for p in self.procs])
        for sig, wait in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):  # a test cluster: no need to wait long
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() and not _zombie(pid)
                                                      for pid in pids):
                time.sleep(0.2)
        for p in self.procs:
            p.wait(timeout=5)
        shutil.rmtree(self.temp, ignore_errors=True)


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _accepts(host: str, port: int) -> bool:
    try:
        socket.create_connection((host, port), timeout=1).close()
        return True
    except OSError:
        return False


def actor_pids(title: str) -> list[int]:
    """Pids of this machine's processes whose title (Ray sets ``ray::Class.method``) starts with ``title``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            except OSError:
                continue
            if cmdline.startswith(title):
                found.append(int(entry.name))
    return found

"""The threads the members of a bank plan on side by side, when every member plans from the same state (the plan
features, the ``failure`` / ``plan`` masks: :meth:`hctrl_sumo.planning.bank.ControllerBank.plan_all`).

The members' compiled solves release the GIL and share nothing they write, so a group of members is split into
slices solved at once, one here and the others on helper threads; each member's answer is the same to the last
bit as when solved alone. By default a process plans on as many threads as it may use CPUs;
:func:`set_plan_threads` changes that (``1``: no helper threads), as a Ray actor holding one CPU does, and a
process that runs ``n`` environments in child processes gives each child its share (:func:`cpu_share`), so that
together they plan on about as many threads as there are CPUs.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_threads: int | None = None


def process_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the platform has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def set_plan_threads(threads: int | None) -> None:
    """Plan the members of a group on at most ``threads`` threads at once (None: one per CPU this process may use).

    :raises ValueError: ``threads`` is not a whole number of at least 1."""
    global _threads
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"plan threads: expected a whole number of at least 1, got {threads!r}")
    _threads = threads


def cpu_share(processes: int) -> int:
    """The threads each of ``processes`` processes side by side plans on: its share of this process's CPUs
    (at least 1)."""
    return max(1, process_cpus() // max(1, int(processes)))


def plan_threads() -> int:
    """How many threads the members of a group plan on at most."""
    return process_cpus() if _threads is None else _threads


def _helpers(size: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size < size:
            if _pool is not None:
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=size, thread_name_prefix="hctrl-plan")
            _pool_size = size
        return _pool


def _forget_helpers() -> None:
    """In a forked child the parent's helper threads do not exist: start new ones when needed."""
    global _pool, _pool_size, _lock
    _pool, _pool_size, _lock = None, 0, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_helpers)


def side_by_side(solve: Callable[[np.ndarray], None], n: int) -> None:
    """Call ``solve(which)`` on the members ``0 .. n-1`` split into ``t = min(plan_threads(), n)`` slices (member
    ``m`` in slice ``m % t``): the first slice on this thread, the others at once on helper threads. Returns when
    every slice is done; the first error of a slice is raised then."""
    t = min(plan_threads(), n)
    if t <= 1:
        solve(np.arange(n))
        return
    pool = _helpers(t - 1)
    futures = [pool.submit(solve, np.arange(i, n, t)) for i in range(1, t)]
    try:
        solve(np.arange(0, n, t))
    finally:
        wait(futures)
    for future in futures:
        future.result()

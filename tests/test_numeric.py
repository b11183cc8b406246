"""numpy held at x86-64-v3 by importing the package first: the same numbers on every x86-64 CPU (see
``hctrl_sumo.numeric``). Each case is a fresh Python, with the environment the test gives it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from hctrl_sumo.numeric import ABOVE_V3, X86_64

PROBE = ("import json, os, sys; {first}; import numpy; from numpy._core._multiarray_umath import __cpu_features__ "
         "as f; print(json.dumps({{'var': os.environ.get('NPY_DISABLE_CPU_FEATURES'), "
         "'avx512': any(f.get(k) for k in ('X86_V4', 'AVX512_SKX')), "
         "'held': __import__('hctrl_sumo.numeric').numeric.numpy_held()}}))")
"""What numpy runs with in a fresh Python after ``first``: its X86_V4 / AVX512_SKX dispatch (numpy 2.4 / older names)."""


def probe(first: str, **env: str) -> dict:
    base = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "HCTRL_NUMPY_NATIVE")}
    proc = subprocess.run([sys.executable, "-c", PROBE.format(first=first)], env={**base, **env},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def _cpu_has_avx512f() -> bool:
    return "avx512f" in open("/proc/cpuinfo").read().split() if os.path.exists("/proc/cpuinfo") else False


needs_x86 = pytest.mark.skipif(not X86_64, reason="the held level is an x86-64 one")


@needs_x86
def test_importing_the_package_first_holds_numpy_below_avx512():
    got = probe("import hctrl_sumo")
    assert got["var"] == ABOVE_V3 and got["held"]
    assert got["avx512"] is False  # on a CPU with AVX-512 too: numpy's AVX-512 loops are not used


@needs_x86
@pytest.mark.skipif(not _cpu_has_avx512f(), reason="this CPU has no AVX-512: nothing to hold back")
def test_numpy_loaded_first_or_asked_for_native_keeps_its_avx512_loops():
    for first, env in (("pass", {}), ("import hctrl_sumo", {"HCTRL_NUMPY_NATIVE": "1"})):
        got = probe(first, **env)
        assert got["var"] is None and got["avx512"] is True and not got["held"], (first, env)


@needs_x86
def test_a_level_the_user_set_is_left_as_it_is():
    got = probe("import hctrl_sumo", NPY_DISABLE_CPU_FEATURES="AVX512_SPR")
    assert got["var"] == "AVX512_SPR" and not got["held"]

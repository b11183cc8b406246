"""numpy at one SIMD level on every x86-64 CPU, for the reference data to compare exactly.

numpy's AVX-512 loops (its SVML sines, cosines and exponentials) compute other last bits than its AVX2 and scalar
loops, and a closed-loop episode carries such a bit to 1e-4 within seconds. The reference data were recorded on
x86-64-v3 (AVX2); ``NPY_DISABLE_CPU_FEATURES``, read when numpy loads and inherited by every command and Ray worker
started from here, keeps numpy at that level wherever the suite or the recording scripts run. Nothing in here
imports numpy.
"""

from __future__ import annotations

import os
import platform
import sys

ABOVE_V3 = ("X86_V4 AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL "
            "AVX512_SPR")
X86_64 = platform.machine().lower() in ("x86_64", "amd64")


def pinned() -> bool:
    """Whether numpy is (or, not yet loaded, will be) held at x86-64-v3 in this process."""
    return not X86_64 or os.environ.get("NPY_DISABLE_CPU_FEATURES") == ABOVE_V3


def pin() -> None:
    """Hold numpy at x86-64-v3 from here on; an error where numpy was loaded before without it."""
    if pinned():
        return
    if "numpy" in sys.modules:
        raise RuntimeError("numpy was loaded before its SIMD level could be set: run with "
                           f"NPY_DISABLE_CPU_FEATURES='{ABOVE_V3}'")
    os.environ["NPY_DISABLE_CPU_FEATURES"] = ABOVE_V3

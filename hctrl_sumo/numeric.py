"""numpy at one SIMD level on every x86-64 CPU, so the same command gives the same numbers on any of them.

numpy's AVX-512 loops (its SVML sines, cosines and exponentials) compute other last bits than its AVX2 and scalar
loops, and a closed-loop episode carries a last bit far: on 100 test episodes of the bundled intersection, CILQR#3's
mean return is 6.62 with numpy at x86-64-v3 and 6.18 with its AVX-512 loops. Importing the package before numpy
holds numpy at x86-64-v3 (``NPY_DISABLE_CPU_FEATURES``, read when numpy loads; commands and Ray workers started
from here inherit it, and a Ray cluster joined by address is given it in the job's environment). It is left alone
where numpy was loaded before, where ``NPY_DISABLE_CPU_FEATURES`` is set already, on other machines than x86-64, and
where ``HCTRL_NUMPY_NATIVE=1`` asks for numpy's fastest loops instead. Nothing in here imports numpy.
"""

from __future__ import annotations

import os
import platform
import sys

ABOVE_V3 = ("X86_V4 AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL "
            "AVX512_SPR")
"""numpy's names (2.4 and older releases') of every SIMD level above x86-64-v3."""
X86_64 = platform.machine().lower() in ("x86_64", "amd64")


def hold_numpy() -> bool:
    """Hold numpy at x86-64-v3 where it can still be (see the module docstring); whether it is held."""
    if X86_64 and "numpy" not in sys.modules and "NPY_DISABLE_CPU_FEATURES" not in os.environ \
            and os.environ.get("HCTRL_NUMPY_NATIVE", "") in ("", "0"):
        os.environ["NPY_DISABLE_CPU_FEATURES"] = ABOVE_V3
    return numpy_held()


def numpy_held() -> bool:
    """Whether numpy's SIMD level in this process is the held one (always on other machines than x86-64)."""
    return not X86_64 or os.environ.get("NPY_DISABLE_CPU_FEATURES") == ABOVE_V3


def numpy_env() -> dict[str, str]:
    """The environment variables that hold numpy in another process as in this one (none where it is not held)."""
    return {"NPY_DISABLE_CPU_FEATURES": ABOVE_V3} if X86_64 and numpy_held() else {}

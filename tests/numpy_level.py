"""The suite's numpy at the package's held SIMD level (``hctrl_sumo.numeric``), for the reference data to compare
exactly on any x86-64 CPU: imported first by ``conftest.py`` and by the reference recorders, before numpy loads.
"""

from __future__ import annotations

import os


def pin() -> None:
    """Import the package (which holds numpy) with ``HCTRL_NUMPY_NATIVE`` ignored; an error where numpy could not
    be held (loaded before, or ``NPY_DISABLE_CPU_FEATURES`` set to something else)."""
    os.environ.pop("HCTRL_NUMPY_NATIVE", None)
    from hctrl_sumo import numeric

    if not numeric.numpy_held():
        raise RuntimeError("numpy could not be held at x86-64-v3 for the reference data: run with "
                           f"NPY_DISABLE_CPU_FEATURES='{numeric.ABOVE_V3}' or unset it")

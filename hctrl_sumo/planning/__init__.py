"""The low-level controllers: reference paths, obstacle prediction, CILQR (numba kernels) and the controller bank.

May import: ``maps``, ``dataset``, ``vehicle``, and ``errors``, ``fileio``, ``paths``, ``spec``.
"""

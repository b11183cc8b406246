"""The SUMO session (the only code that touches libsumo) and the recorded traffic in it, replayed or SUMO-driven;
collision and time-to-collision checks; networks and map-matching.

May import: ``maps``, ``dataset``, ``vehicle``, and ``errors``, ``fileio``, ``paths``, ``spec``.
"""

"""The kinematic bicycle model of the ego.

May import: ``errors``, ``fileio``, ``paths``, ``spec``; no other stage.
"""

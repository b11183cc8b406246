"""INTERACTION track files and scenario specs: reading, validation, and writing recordings in the same format.

May import: ``errors``, ``fileio``, ``paths``, ``spec``; no other stage.
"""

"""Evaluation: running episodes (one rollout module), their journals and metrics, the results table, figures,
videos and the demo.

May import every stage (``agents`` and below) and ``errors``, ``fileio``, ``paths``, ``spec``; only ``cli``
imports it.
"""

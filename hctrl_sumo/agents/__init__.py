"""The coordinator's learning and its baselines: Double DQN (a stable-baselines3 DQN subclass), training runs,
baseline policies, and making environments (in this process or in one of their own).

May import: ``envs`` and every stage below it, and ``errors``, ``fileio``, ``paths``, ``spec``; not ``eval``.
"""

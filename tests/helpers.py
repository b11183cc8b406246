"""Helpers shared by the tests (import them as ``from helpers import ...``; pytest puts ``tests/`` on the path)."""

from __future__ import annotations

import numpy as np


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (m) of each point (N, 2) to the polyline ``line`` (L, 2); repeated vertices are skipped."""
    keep = np.concatenate([[True], np.hypot(*np.diff(line, axis=0).T) > 1e-9])
    line = line[keep]
    a, d = line[:-1], np.diff(line, axis=0)
    t = np.clip(np.einsum("psk,sk->ps", points[:, None] - a[None], d) / np.einsum("sk,sk->s", d, d), 0.0, 1.0)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * d[None]), axis=2).min(axis=1)

"""Bad Lanelet2 maps: the converter's geometry stays within bounded memory on finely drawn lanelets."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hctrl_sumo.maps.sumo_geometry import point_segment_distances, points_in_polygon


def test_distances_on_a_finely_drawn_line_use_bounded_memory() -> None:
    """2,000 vertices and 4,000 points used to build (4000, 1999, 2) arrays, 128 MB each, several at once (9 GB
    in the conversion of a 2 km lanelet drawn every 0.5 m); in blocks the peak stays small, the result the same."""
    rng = np.random.default_rng(0)
    line = np.cumsum(rng.normal(size=(2000, 2)), axis=0)
    points = rng.normal(size=(4000, 2)) * 30.0
    tracemalloc.start()
    try:
        d = point_segment_distances(points, line)
        angle = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
        circle = 50.0 * np.column_stack((np.cos(angle), np.sin(angle)))
        inside = points_in_polygon(points, circle)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40e6, peak
    seg_a, seg_b = line[:-1], line[1:]
    for i in rng.choice(len(points), 50, replace=False):
        p = points[i]
        t = np.clip(np.sum((p - seg_a) * (seg_b - seg_a), axis=1) / np.sum((seg_b - seg_a) ** 2, axis=1), 0, 1)
        assert d[i] == pytest.approx(np.min(np.linalg.norm(seg_a + t[:, None] * (seg_b - seg_a) - p, axis=1)))
    r = np.linalg.norm(points, axis=1)
    clear = np.abs(r - 50.0) > 0.1
    assert inside[clear].tolist() == (r[clear] < 50.0).tolist()

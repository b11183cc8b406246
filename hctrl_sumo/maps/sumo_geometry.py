"""Plane geometry on numpy polylines (``(n, 2)`` arrays of metres), used by the Lanelet2 -> SUMO converter."""

from __future__ import annotations

import numpy as np

_BLOCK = 1 << 16
"""Point-segment pairs computed at once: long, finely drawn lines are done in blocks to bound the memory."""


def arc_lengths(line: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of ``line`` (first entry 0), metres."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    return np.concatenate(([0.0], np.cumsum(seg)))


def resample(line: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along ``line`` at most ``step`` metres apart, keeping every original vertex.

    :param line: polyline, shape (n, 2).
    :param step: largest spacing of the result, metres.
    :returns: (points, their arc lengths).
    """
    s = arc_lengths(line)
    extra = [np.arange(s[i], s[i + 1], step)[1:] for i in range(len(s) - 1)]
    samples = np.unique(np.concatenate([s, *extra]))
    return interpolate(line, s, samples), samples


def interpolate(line: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Points of ``line`` (vertex arc lengths ``s``) at arc lengths ``at``."""
    return np.column_stack((np.interp(at, s, line[:, 0]), np.interp(at, s, line[:, 1])))


def cut(line: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The part of ``line`` between arc lengths ``s0`` and ``s1`` (interpolated end points, inner vertices kept)."""
    s = arc_lengths(line)
    inner = (s > s0 + 1e-6) & (s < s1 - 1e-6)
    ends = interpolate(line, s, np.array([s0, s1]))
    return np.vstack((ends[:1], line[inner], ends[1:]))


def point_segment_distances(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` (m, 2) to the polyline ``line`` (n, 2), metres, shape (m,)."""
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    rows = max(1, _BLOCK // (len(line) - 1))
    if len(points) > rows:
        blocks = [point_segment_distances(points[i : i + rows], line) for i in range(0, len(points), rows)]
        return np.concatenate(blocks)
    a = line[:-1][None, :, :]
    d = (line[1:] - line[:-1])[None, :, :]
    p = points[:, None, :]
    dd = np.maximum(np.sum(d * d, axis=2), 1e-12)
    t = np.clip(np.sum((p - a) * d, axis=2) / dd, 0.0, 1.0)
    closest = a + t[..., None] * d
    return np.min(np.linalg.norm(p - closest, axis=2), axis=1)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of ``points`` (m, 2) lie inside the closed ``polygon`` (n, 2); bool (m,)."""
    rows = max(1, _BLOCK // len(polygon))
    if len(points) > rows:
        blocks = [points_in_polygon(points[i : i + rows], polygon) for i in range(0, len(points), rows)]
        return np.concatenate(blocks)
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = polygon[:, 0][None, :], polygon[:, 1][None, :]
    rolled = np.roll(polygon, -1, axis=0)
    x1, y1 = rolled[:, 0][None, :], rolled[:, 1][None, :]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.sum(crosses & (x < x_at), axis=1) % 2 == 1


def polygon_distances(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance from each point to the closed ``polygon`` area: 0 inside, else to its border; metres."""
    ring = np.vstack((polygon, polygon[:1]))
    dist = point_segment_distances(points, ring)
    dist[points_in_polygon(points, polygon)] = 0.0
    return dist


def intervals_from_mask(s: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """Arc-length intervals of the runs where ``mask`` is true, widened by one sample on each side."""
    out: list[tuple[float, float]] = []
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]]))
    for i0, i1 in zip(starts, ends, strict=True):
        out.append((float(s[max(i0 - 1, 0)]), float(s[min(i1 + 1, len(s) - 1)])))
    return out


def merge_intervals(intervals: list[tuple[float, float]], gap: float) -> list[tuple[float, float]]:
    """Union of intervals, also joining those less than ``gap`` apart."""
    merged: list[tuple[float, float]] = []
    for a, b in sorted(intervals):
        if merged and a - merged[-1][1] < gap:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def polygon_area(ring: np.ndarray) -> float:
    """Area of the simple polygon ``ring`` (n, 2), square metres (shoelace formula)."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of ``points`` (n, 2), counter-clockwise (Andrew's monotone chain)."""
    pts = np.unique(points, axis=0)
    if len(pts) < 3:
        return pts

    def turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def crossings(line: np.ndarray, ring: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """Arc lengths along ``line`` (n, 2) at which it meets the border of the closed polygon ``ring`` (k, 2).

    Touching counts (a shared vertex gives its arc length); where a segment of ``line`` runs along the border,
    the far end of that overlap counts, as netconvert's cut at a node takes the farthest meeting point.
    """
    closed = np.vstack((ring, ring[:1]))
    lo, hi = ring.min(axis=0) - 1e-6, ring.max(axis=0) + 1e-6
    # Only segments whose bounding box meets the ring's can meet it (most of a long lane does not).
    near = np.all((np.minimum(line[:-1], line[1:]) <= hi) & (np.maximum(line[:-1], line[1:]) >= lo), axis=1)
    if not near.any():
        return np.empty(0)
    p, r = line[:-1][near], np.diff(line, axis=0)[near]
    q, s = closed[:-1], np.diff(closed, axis=0)
    s_at = arc_lengths(line)[:-1][near]
    seg_len = np.linalg.norm(r, axis=1)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]
    qp = q[None, :, :] - p[:, None, :]
    scale = np.maximum(seg_len[:, None] * np.linalg.norm(s, axis=1)[None, :], 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]) / denom
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / denom
    proper = np.abs(denom) > eps * scale
    tol = 1e-7
    hit = proper & (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    out = list((s_at[:, None] + np.clip(t, 0.0, 1.0) * seg_len[:, None])[hit])
    # Collinear overlaps: parallel segments on one line.
    on_line = np.abs(qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) <= 1e-6 * np.maximum(seg_len[:, None], 1e-12)
    for i, j in zip(*np.nonzero(~proper & on_line), strict=True):
        rr = max(float(np.dot(r[i], r[i])), 1e-18)
        t0, t1 = (float(np.dot(x - p[i], r[i])) / rr for x in (q[j], q[j] + s[j]))
        lo, hi = max(0.0, min(t0, t1)), min(1.0, max(t0, t1))
        if hi >= lo - tol:
            out.append(float(s_at[i] + hi * seg_len[i]))
    return np.array(sorted(out))


def extended(line: np.ndarray, by: float) -> np.ndarray:
    """``line`` with its first and last segments prolonged by ``by`` metres (netconvert's ``extrapolate2D``)."""
    d0, d1 = line[1] - line[0], line[-1] - line[-2]
    d0 = d0 / max(float(np.linalg.norm(d0)), 1e-12)
    d1 = d1 / max(float(np.linalg.norm(d1)), 1e-12)
    return np.vstack((line[:1] - by * d0, line, line[-1:] + by * d1))

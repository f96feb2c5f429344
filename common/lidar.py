"""Exact planar ray casting against segments and circles, vectorised over a batch of robots and beams.

One call casts B beams from each of K origins against S segments and C circles with numpy
broadcasting over (K, B, S) and (K, B, C): no Python loop over robots or beams.
"""

from __future__ import annotations

import numpy as np


def cast_rays(
    origins: np.ndarray,
    angles: np.ndarray,
    segments: np.ndarray,
    circles: np.ndarray,
    range_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Distances (K, B) along world-frame `angles` (K, B) from `origins` (K, 2) to the first obstacle.

    Returns (ranges, hit): ranges are clipped at `range_max`, `hit` is False where a beam saw
    nothing within range. A segment parallel to a beam is never hit by it (measure zero).
    """
    dtype = np.float32
    ox = origins[:, 0].astype(dtype)[:, None, None]  # (K, 1, 1)
    oy = origins[:, 1].astype(dtype)[:, None, None]
    dx = np.cos(angles).astype(dtype)[:, :, None]  # (K, B, 1)
    dy = np.sin(angles).astype(dtype)[:, :, None]
    best = np.full(angles.shape, np.inf, dtype=dtype)

    if len(segments):
        seg = segments.astype(dtype)
        ax, ay = seg[:, 0], seg[:, 1]
        ex, ey = seg[:, 2] - ax, seg[:, 3] - ay
        apx, apy = ax - ox, ay - oy  # (K, 1, S)
        denom = dx * ey - dy * ex  # (K, B, S): cross(d, e)
        t_num = apx * ey - apy * ex  # (K, 1, S): cross(a - p, e)
        u_num = apx * dy - apy * dx  # (K, B, S): cross(a - p, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.reciprocal(denom)
            t = t_num * inv
            u = u_num * inv
        valid = (t >= 0) & (u >= 0) & (u <= 1)
        best = np.minimum(best, np.where(valid, t, np.inf).min(axis=2))

    if len(circles):
        circ = circles.astype(dtype)
        fx, fy = ox - circ[:, 0], oy - circ[:, 1]  # (K, 1, C): origin relative to centre
        c_term = fx * fx + fy * fy - circ[:, 2] ** 2  # (K, 1, C)
        b = fx * dx + fy * dy  # (K, B, C)
        disc = b * b - c_term
        root = np.sqrt(np.maximum(disc, 0))
        t = np.where(c_term < 0, -b + root, -b - root)  # from inside a circle: the exit point
        valid = (disc >= 0) & (t >= 0)
        best = np.minimum(best, np.where(valid, t, np.inf).min(axis=2))

    hit = best <= range_max
    return np.minimum(best, dtype(range_max)), hit


def distance_to_obstacles(points: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Distance (K,) from each point (K, 2) to the nearest segment or circle boundary/interior."""
    px, py = points[:, 0:1], points[:, 1:2]
    best = np.full(points.shape[0], np.inf)
    if len(segments):
        ax, ay = segments[:, 0], segments[:, 1]
        ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
        length2 = np.maximum(ex * ex + ey * ey, 1e-12)
        s = np.clip(((px - ax) * ex + (py - ay) * ey) / length2, 0.0, 1.0)
        qx, qy = ax + s * ex - px, ay + s * ey - py
        best = np.minimum(best, np.sqrt(qx * qx + qy * qy).min(axis=1))
    if len(circles):
        d = np.hypot(px - circles[:, 0], py - circles[:, 1]) - circles[:, 2]
        best = np.minimum(best, np.maximum(d, 0.0).min(axis=1))
    return best


def sector_minima(ranges: np.ndarray, num_sectors: int) -> np.ndarray:
    """Minimum of each of `num_sectors` equal groups of beams (paper §3.1): (K, B) -> (K, num_sectors)."""
    num_beams = ranges.shape[1]
    if num_beams % num_sectors:
        raise ValueError(f"{num_beams} beams do not split into {num_sectors} equal sectors")
    return ranges.reshape(ranges.shape[0], num_sectors, num_beams // num_sectors).min(axis=2)

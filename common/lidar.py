"""Exact planar ray casting against segments and circles, vectorised over a batch of robots and beams.

One call casts B beams from each of K origins against S segments and C circles with numpy
broadcasting over (K, B, S) and (K, B, C): no Python loop over robots or beams.
"""

from __future__ import annotations

import numpy as np


CHUNK = 32
"""Robots per block: the (block, beams, segments) temporaries stay in cache (1.8x faster than one block)."""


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
    Robots are processed in blocks of CHUNK with preallocated scratch arrays (cache blocking);
    within a block everything is one vectorised pass over (robots, beams, obstacles).
    """
    dtype = np.float32
    num, beams = angles.shape
    best = np.empty((num, beams), dtype)
    cos_all, sin_all = np.cos(angles).astype(dtype), np.sin(angles).astype(dtype)
    ox_all, oy_all = origins[:, 0].astype(dtype), origins[:, 1].astype(dtype)
    seg = segments.astype(dtype)
    per_robot = seg.ndim == 3  # (K, S, 4): every robot its own world (NaN rows are padding)
    ax, ay = seg[..., 0], seg[..., 1]
    ex, ey = seg[..., 2] - ax, seg[..., 3] - ay
    nseg = seg.shape[-2]
    if per_robot:  # valid rows first, NaN padding after: each block only needs its robots' longest list
        seg_count = (~np.isnan(seg[..., 0])).sum(axis=1)
    circ = circles.astype(dtype)
    ncirc = circ.shape[-2]
    block = min(CHUNK, num)
    scratch = [np.empty((block, beams, 0 if per_robot else nseg), dtype) for _ in range(4)]
    masks = [np.empty((block, beams, 0 if per_robot else nseg), bool) for _ in range(2)]
    for k0 in range(0, num, CHUNK):
        k1 = min(num, k0 + CHUNK)
        m = k1 - k0
        dx, dy = cos_all[k0:k1, :, None], sin_all[k0:k1, :, None]  # (m, B, 1)
        ox, oy = ox_all[k0:k1, None, None], oy_all[k0:k1, None, None]  # (m, 1, 1)
        nearest = np.full((m, beams), np.inf, dtype)
        if nseg:
            if per_robot:
                used = int(seg_count[k0:k1].max())
                bax, bay, bex, bey = (a[k0:k1, None, :used] for a in (ax, ay, ex, ey))  # (m, 1, S_used)
                denom, tmp, u, t = (np.empty((m, beams, used), dtype) for _ in range(4))
                ok, ok2 = (np.empty((m, beams, used), bool) for _ in range(2))
            else:
                bax, bay, bex, bey = ax, ay, ex, ey
                denom, tmp, u, t = (a[:m] for a in scratch)
                ok, ok2 = (a[:m] for a in masks)
            apx, apy = bax - ox, bay - oy  # (m, 1, S)
            t_num = apx * bey - apy * bex  # cross(a - p, e): per robot and segment, not per beam
            np.multiply(dx, bey, out=denom)  # cross(d, e)
            np.multiply(dy, bex, out=tmp)
            np.subtract(denom, tmp, out=denom)
            np.multiply(apx, dy, out=u)  # cross(a - p, d)
            np.multiply(apy, dx, out=tmp)
            np.subtract(u, tmp, out=u)
            with np.errstate(divide="ignore", invalid="ignore"):
                np.divide(1.0, denom, out=denom)
                np.multiply(u, denom, out=u)  # position along the segment, 0..1
                np.multiply(t_num, denom, out=t)  # distance along the beam
            np.greater_equal(t, 0, out=ok)
            np.greater_equal(u, 0, out=ok2)
            np.logical_and(ok, ok2, out=ok)
            np.less_equal(u, 1, out=ok2)
            np.logical_and(ok, ok2, out=ok)
            np.min(t, axis=2, where=ok, initial=np.inf, out=nearest)
        if ncirc:
            c = circ[k0:k1, None, :, :] if circ.ndim == 3 else circ  # (m, 1, C, 3) or (C, 3)
            fx, fy = ox - c[..., 0], oy - c[..., 1]  # (m, 1, C): origin relative to centre
            c_term = fx * fx + fy * fy - c[..., 2] ** 2
            b = fx * dx + fy * dy  # (m, B, C)
            disc = b * b - c_term
            root = np.sqrt(np.maximum(disc, 0))
            t_circ = np.where(c_term < 0, root - b, -b - root)  # from inside a circle: the exit point
            np.minimum(nearest, np.min(t_circ, axis=2, where=(disc >= 0) & (t_circ >= 0), initial=np.inf), out=nearest)
        best[k0:k1] = nearest
    hit = best <= range_max
    np.minimum(best, dtype(range_max), out=best)
    return best, hit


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


def clean_scan(raw: np.ndarray, range_max: float) -> np.ndarray:
    """A driver's scan with invalid readings (inf, NaN: no return) as `range_max`, float32.

    ROS's LaserScan convention: +inf is "nothing within range", NaN an invalid reading; both say
    nothing about an obstacle, so for the observation they read as free up to the maximum range.
    """
    raw = np.asarray(raw, dtype=np.float32)
    return np.where(np.isfinite(raw), np.minimum(raw, np.float32(range_max)), np.float32(range_max)).astype(np.float32)


def sector_minima(ranges: np.ndarray, num_sectors: int) -> np.ndarray:
    """Minimum of each of `num_sectors` equal groups of beams (paper §3.1): (K, B) -> (K, num_sectors)."""
    num_beams = ranges.shape[1]
    if num_beams % num_sectors:
        raise ValueError(f"{num_beams} beams do not split into {num_sectors} equal sectors")
    return ranges.reshape(ranges.shape[0], num_sectors, num_beams // num_sectors).min(axis=2)


def cast_rays_discs(origins: np.ndarray, angles: np.ndarray, discs: np.ndarray,
                    cos_sin: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Distances (K, B) along `angles` (K, B) from `origins` (K, 2) to the first of each robot's own
    discs (K, M, 3: x, y, radius); inf where a beam misses them all (or starts inside a disc, which
    is a collision anyway). Any beam directions, O(K B M): the reference `cast_fan_discs` is checked
    against (the simulator uses that one). `cos_sin` may pass the beams' float32 cosines and sines if already known."""
    f32 = np.float32  # like cast_rays: float32 throughout (half the memory traffic)
    if cos_sin is None:
        cos_sin = np.cos(angles).astype(f32), np.sin(angles).astype(f32)
    dx, dy = cos_sin[0][:, :, None], cos_sin[1][:, :, None]  # (K, B, 1)
    fx = (origins[:, 0, None] - discs[:, :, 0]).astype(f32)[:, None, :]  # (K, 1, M): origin relative to centre
    fy = (origins[:, 1, None] - discs[:, :, 1]).astype(f32)[:, None, :]
    c_term = fx * fx + fy * fy - (discs[:, :, 2] ** 2).astype(f32)[:, None, :]
    b = fx * dx  # (K, B, M); b, then disc, then t computed in place
    b += fy * dy
    disc = b * b
    disc -= c_term
    ok = disc >= 0
    np.sqrt(disc, out=disc, where=ok)
    t = np.negative(b, out=b)
    t -= disc  # -b - sqrt(disc): the entry point
    ok &= t >= 0
    return np.min(t, axis=2, where=ok, initial=np.inf)


def nearest_obstacle(points: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (K, P) from points (K, P, 2) to the nearest obstacle, and the unit normal (K, P, 2)
    pointing from that obstacle towards the point.

    `segments` is (S, 4) shared by every row or (K, S, 4) per row, `circles` (C, 3) or (K, C, 3);
    NaN rows are padding and never nearest. A point inside a circle gets distance 0 and the
    outward normal; a point exactly on a segment gets distance 0 and an arbitrary normal.
    """
    k, p = points.shape[:2]
    n = k * p
    rows = np.arange(n)
    best = np.full(n, np.inf)
    nx_best, ny_best = np.ones(n), np.zeros(n)
    px, py = points[..., 0:1], points[..., 1:2]  # (K, P, 1)
    if segments.size:
        seg = segments if segments.ndim == 3 else segments[None]
        ax, ay = seg[:, None, :, 0], seg[:, None, :, 1]  # (K|1, 1, S)
        ex, ey = seg[:, None, :, 2] - ax, seg[:, None, :, 3] - ay
        with np.errstate(invalid="ignore"):
            length2 = np.maximum(ex * ex + ey * ey, 1e-12)
            s = np.clip(((px - ax) * ex + (py - ay) * ey) / length2, 0.0, 1.0)
            qx, qy = px - (ax + s * ex), py - (ay + s * ey)  # from the nearest point to the point: (K, P, S)
            d = np.sqrt(qx * qx + qy * qy)
        width = d.shape[-1]
        d = np.where(np.isnan(d), np.inf, d).reshape(n, width)
        j = np.argmin(d, axis=1)
        best = d[rows, j]
        safe = np.maximum(best, 1e-12)
        far = best > 1e-12
        nx_best = np.where(far, qx.reshape(n, width)[rows, j] / safe, 1.0)
        ny_best = np.where(far, qy.reshape(n, width)[rows, j] / safe, 0.0)
    if circles.size:
        circ = circles if circles.ndim == 3 else circles[None]
        cx, cy, r = circ[:, None, :, 0], circ[:, None, :, 1], circ[:, None, :, 2]
        rx, ry = px - cx, py - cy  # (K, P, C)
        centre = np.sqrt(rx * rx + ry * ry)
        width = centre.shape[-1]
        d = np.maximum(centre - r, 0.0)
        d = np.where(np.isnan(d), np.inf, d).reshape(n, width)
        j = np.argmin(d, axis=1)
        dc = d[rows, j]
        cn = np.maximum(centre.reshape(n, width)[rows, j], 1e-12)
        closer = dc < best
        best = np.where(closer, dc, best)
        nx_best = np.where(closer, rx.reshape(n, width)[rows, j] / cn, nx_best)
        ny_best = np.where(closer, ry.reshape(n, width)[rows, j] / cn, ny_best)
    return best.reshape(k, p), np.stack([nx_best, ny_best], axis=-1).reshape(k, p, 2)


class Capsules:
    """A fixed world's segments and circles as capsules (a segment with a radius; a circle is a
    zero-length one) for nearest-obstacle queries on a few points at a time.

    `nearest` gives what `nearest_obstacle` gives for shared geometry, in one pass over S + C
    capsules with the per-capsule terms computed once: the movers' wall bounce asks it every step
    for the handful of discs near something, where the fixed cost of each numpy call dominates.
    """

    def __init__(self, segments: np.ndarray, circles: np.ndarray) -> None:
        segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        self.ax = np.concatenate([segments[:, 0], circles[:, 0]])
        self.ay = np.concatenate([segments[:, 1], circles[:, 1]])
        self.ex = np.concatenate([segments[:, 2] - segments[:, 0], np.zeros(len(circles))])
        self.ey = np.concatenate([segments[:, 3] - segments[:, 1], np.zeros(len(circles))])
        self.inv_length2 = 1.0 / np.maximum(self.ex * self.ex + self.ey * self.ey, 1e-12)
        self.radius = np.concatenate([np.zeros(len(segments)), circles[:, 2]])

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n,) from points (n, 2) to the nearest capsule (0 inside one) and the unit normal
        (n, 2) from it towards the point ((1, 0) for a point on a segment's centre line)."""
        n = points.shape[0]
        if n == 0 or self.ax.size == 0:
            return np.full(n, np.inf), np.tile([1.0, 0.0], (n, 1))
        qx = points[:, 0:1] - self.ax  # (n, S + C): from each capsule's start to the point
        qy = points[:, 1:2] - self.ay
        s = qx * self.ex
        s += qy * self.ey
        s *= self.inv_length2
        np.clip(s, 0.0, 1.0, out=s)
        qx -= s * self.ex  # now from the nearest point of the centre line to the point
        qy -= s * self.ey
        length = np.hypot(qx, qy)
        j = np.argmin(length - self.radius, axis=1)
        rows = np.arange(n)
        norm = length[rows, j]
        dist = np.maximum(norm - self.radius[j], 0.0)
        far = norm > 1e-12
        safe = np.where(far, norm, 1.0)
        normal = np.column_stack([np.where(far, qx[rows, j] / safe, 1.0), np.where(far, qy[rows, j] / safe, 0.0)])
        return dist, normal


def cast_fan_discs(origins: np.ndarray, headings: np.ndarray, beam_angles: np.ndarray, discs: np.ndarray,
                   range_max: float) -> np.ndarray:
    """`cast_rays_discs` for a fan of evenly spaced beams (B,) relative to each robot's heading (K,):
    the same distances, computed only for the few beams whose angle can meet each disc.

    A disc at distance D and bearing phi spans the angles phi +/- asin(r / D); with evenly spaced
    beams those are one run of beam indices, widened by one beam on each side so rounding never
    loses a grazing beam (the exact test below rejects beams that miss). Discs beyond range_max or
    around the robot's centre are skipped. Work is O(K M + hits) instead of O(K B M).
    """
    k, b = origins.shape[0], beam_angles.size
    out = np.full(k * b, np.inf, np.float32)
    if discs.shape[1] == 0 or b == 0:
        return out.reshape(k, b)
    rx = discs[:, :, 0] - origins[:, 0, None]  # (K, M): centre relative to the robot
    ry = discs[:, :, 1] - origins[:, 1, None]
    radius = discs[:, :, 2]
    dist = np.hypot(rx, ry)
    seen = (dist > radius) & (dist - radius <= range_max)
    spacing = (beam_angles[-1] - beam_angles[0]) / (b - 1) if b > 1 else 1.0
    centre = (beam_angles[0] + beam_angles[-1]) / 2
    # bearing from the fan's centre in [-pi, pi), then from the first beam
    offset = (np.arctan2(ry, rx) - headings[:, None] - centre + np.pi) % (2 * np.pi) - np.pi
    bearing = offset + (centre - beam_angles[0])
    half = np.arcsin(np.clip(radius / np.maximum(dist, 1e-12), 0.0, 1.0))
    span = (beam_angles[-1] - beam_angles[0]) / 2
    # a window can only wrap past +/- pi if the fan and the widest disc reach round the back
    turns = (0.0,) if span + float(half[seen].max(initial=0.0)) + spacing < np.pi else (-2 * np.pi, 0.0, 2 * np.pi)
    windows = []
    for turn in turns:
        lo = np.ceil((bearing + turn - half) / spacing) - 1
        hi = np.floor((bearing + turn + half) / spacing) + 1
        np.maximum(lo, 0, out=lo)
        np.minimum(hi, b - 1, out=hi)
        ok = seen & (hi >= lo)
        kk, mm = np.nonzero(ok)
        windows.append((kk, mm, lo[ok].astype(np.int64), hi[ok].astype(np.int64)))
    kk, mm, lo, hi = windows[0] if len(windows) == 1 else (np.concatenate(x) for x in zip(*windows))
    counts = hi - lo + 1
    if counts.size == 0 or counts.sum() == 0:
        return out.reshape(k, b)
    pair = np.repeat(np.arange(kk.size), counts)
    starts = np.cumsum(counts) - counts
    beam = lo[pair] + (np.arange(pair.size) - starts[pair])
    rob, dsc = kk[pair], mm[pair]
    ang = headings[rob] + beam_angles[beam]
    cx, cy = rx[rob, dsc], ry[rob, dsc]
    along = cx * np.cos(ang) + cy * np.sin(ang)  # projection of the centre on the beam
    disc = along * along - (cx * cx + cy * cy - radius[rob, dsc] ** 2)
    hit = disc >= 0
    t = along[hit] - np.sqrt(disc[hit])  # the entry point
    front = t >= 0
    np.minimum.at(out, (rob[hit] * b + beam[hit])[front], t[front].astype(np.float32))
    return out.reshape(k, b)

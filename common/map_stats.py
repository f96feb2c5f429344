"""How hard a map's evaluation protocol is, from geometry alone (no policy).

For a map with its start and goals (`NavMap.start`, `NavMap.goals`, or given ones):

- the share of goals with a collision-free straight line from the start, for a disc robot of
  `robot_radius` (the line sampled every `step` metres, each point checked with
  `NavMap.is_clear`, i.e. on the map's clearance raster);
- the shortest path from the start to each goal on the map's free-space raster with
  `path_clearance` (`NavMap.clearance_map`, the raster `NavMap.reachable_from` uses),
  8-connected (steps of one cell or one diagonal), by Dijkstra; and its ratio to the straight
  distance, averaged over the goals. An 8-connected path overestimates the Euclidean length by
  up to 8.2 % (a line at 22.5 degrees), so an empty room scores a ratio of 1.00-1.08, not 1.

A reactive policy (lidar in, velocity out, no map) reaches straight-line goals by driving at
them; the others need it to find a way round, which the ratio measures.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from zenav.common.maps import NavMap

ROBOT_RADIUS = 0.25
"""EnvConfig.robot_radius: the disc the straight line must clear."""
PATH_CLEARANCE = 0.25
"""Clearance of the raster the shortest paths run on (the robot's radius: a path the disc fits)."""


def grid_graph(nav_map: NavMap, clearance: float) -> sparse.csr_matrix:
    """The 8-connected graph of the cells with `clearance` (edge weights in metres), built once per map and clearance.

    Moves between neighbouring cells that both have the clearance cost one cell (straight) or
    sqrt(2) cells (diagonal); a diagonal move also needs both cells it cuts past to be clear, so
    paths do not squeeze between two blocked corners.
    """
    key = round(clearance, 4)
    cached = nav_map._graph_cache.get(key)
    if cached is not None:
        return cached
    clear = nav_map.clearance_map(clearance)
    h, w = clear.shape
    index = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    res = nav_map.mask_resolution
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        sl_src = (slice(0, h - dr), slice(max(0, -dc), w - max(0, dc)))
        sl_dst = (slice(dr, h), slice(max(0, dc), w + min(0, dc)))
        ok = clear[sl_src] & clear[sl_dst]
        if dr and dc:  # no corner cutting: the two orthogonal neighbours are clear as well
            ok &= clear[slice(0, h - dr), sl_dst[1]] & clear[slice(dr, h), sl_src[1]]
        rows.append(index[sl_src][ok])
        cols.append(index[sl_dst][ok])
        weights.append(np.full(int(ok.sum()), res * (math.sqrt(2.0) if dr and dc else 1.0)))
    src, dst, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    graph = sparse.coo_matrix((wt, (src, dst)), shape=(h * w, h * w)).tocsr()
    nav_map._graph_cache[key] = graph
    return graph


def grid_distances(nav_map: NavMap, source: tuple[float, float], clearance: float) -> np.ndarray:
    """Metres of the shortest 8-connected path from `source` to every cell of the clearance raster (inf: no path).

    The paths run on `grid_graph`; a source outside the raster reaches nothing.
    """
    clear = nav_map.clearance_map(clearance)
    h, w = clear.shape
    r, c = nav_map.world_to_cell(np.array([source[0]]), np.array([source[1]]))
    if not clear[r[0], c[0]]:
        return np.full((h, w), np.inf)
    dist = csgraph.dijkstra(grid_graph(nav_map, clearance), directed=False, indices=int(r[0] * w + c[0]))
    return dist.reshape(h, w)


def grid_detours(nav_map: NavMap, source: tuple[float, float], clearance: float) -> np.ndarray:
    """Metres by which the shortest 8-connected path from `source` to each cell exceeds the unobstructed one (inf: no path).

    The unobstructed 8-connected path between two cells is the octile distance (max + (sqrt(2) - 1) min
    of the cell offsets), so a cell in the open scores 0 at any distance and the 8-connected raster's
    overestimate of a straight line (up to 8.2 %) never counts as a detour.
    """
    dist = grid_distances(nav_map, source, clearance)
    h, w = dist.shape
    r, c = nav_map.world_to_cell(np.array([source[0]]), np.array([source[1]]))
    dr = np.abs(np.arange(h)[:, None] - r[0]).astype(np.float64)
    dc = np.abs(np.arange(w)[None, :] - c[0]).astype(np.float64)
    octile = (np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)) * nav_map.mask_resolution
    return dist - octile


def straight_line_clear(nav_map: NavMap, start: tuple[float, float], goals: np.ndarray, clearance: float,
                        step: float = 0.02) -> np.ndarray:
    """Bool per goal: every point of the segment start -> goal (sampled every `step` m) has `clearance`."""
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
    out = np.empty(len(goals), dtype=bool)
    for i, (gx, gy) in enumerate(goals):
        n = max(2, int(math.ceil(math.hypot(gx - start[0], gy - start[1]) / step)) + 1)
        t = np.linspace(0.0, 1.0, n)
        out[i] = bool(nav_map.is_clear(start[0] + t * (gx - start[0]), start[1] + t * (gy - start[1]), clearance).all())
    return out


def map_difficulty(nav_map: NavMap, start: tuple[float, ...] | None = None, goals: np.ndarray | None = None,
                   robot_radius: float = ROBOT_RADIUS, path_clearance: float = PATH_CLEARANCE,
                   step: float = 0.02) -> dict[str, Any]:
    """Geometric difficulty of an evaluation protocol: straight-line share and path / straight ratio.

    Uses the map's start and goals unless given. Returns:
    "goals"; "straight_line_share" (fraction of goals whose straight segment from the start is clear
    for a `robot_radius` disc); "mean_straight" (m); "mean_path" and "longest_path" (m, shortest
    8-connected paths on the `path_clearance` raster from the start, see `grid_distances`);
    "path_ratio" (mean over goals of path / straight); "unreachable" (goals with no such path,
    left out of the path numbers); "segments", "circles" (obstacle counts, the 4 outer walls
    included) and "free_area" (fraction of the raster that is free space).
    """
    start = nav_map.start if start is None else start
    goals = nav_map.goals if goals is None else goals
    if start is None or goals is None:
        raise ValueError(f"{nav_map.name}: no start or goals to measure")
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
    sx, sy = float(start[0]), float(start[1])
    straight = np.hypot(goals[:, 0] - sx, goals[:, 1] - sy)
    line_ok = straight_line_clear(nav_map, (sx, sy), goals, robot_radius, step)
    dist = grid_distances(nav_map, (sx, sy), path_clearance)
    r, c = nav_map.world_to_cell(goals[:, 0], goals[:, 1])
    path = dist[r, c]
    reach = np.isfinite(path)
    ratio = path[reach] / np.maximum(straight[reach], 1e-9)
    return {
        "map": nav_map.name,
        "goals": int(len(goals)),
        "straight_line_share": float(line_ok.mean()),
        "mean_straight": float(straight.mean()),
        "mean_path": float(path[reach].mean()) if reach.any() else None,
        "path_ratio": float(ratio.mean()) if reach.any() else None,
        "longest_path": float(path[reach].max()) if reach.any() else None,
        "unreachable": int((~reach).sum()),
        "segments": int(len(nav_map.segments)),
        "circles": int(len(nav_map.circles)),
        "free_area": float(nav_map.free_mask.mean()),
    }

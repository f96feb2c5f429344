"""A batch of log-odds occupancy grids, one per robot, updated from every scan.

This is mapping with known poses: each scan is placed at the pose the simulator gives (or, with
odometry noise switched on, at a drifting dead-reckoned estimate, so the map smears as a real
SLAM front end's would without loop closure). It is not a full SLAM system; it produces the
known-cell counts (O_c and F_c of paper eq. 6) that the map rewards need.

Update rule per scan: every cell inside the scan polygon (the robot and each beam's end point,
pulled back half a cell) gets `log_odds_free` once; the cell at each hit gets `log_odds_occupied`
once. The polygon's straight edges between neighbouring beams make it a slight over-estimate of
the seen area near occlusion edges, the usual trade-off of polygon-filling mappers. A cell is known free below
-`known_threshold`, known occupied above +`known_threshold`. All K grids live in one array and
are updated together: one cv2.fillPoly call fills every robot's scan polygon into its tile of
one tall mask, np.flatnonzero turns that into sorted distinct cells, and flat fancy indexing
updates the log-odds; only the few cells whose known state changes are counted, so the exact
change in known cells per robot costs no loop over robots or beams.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_SHIFT = 4
"""Fractional bits of the polygon vertices given to cv2.fillPoly (1/16 cell)."""


@dataclass
class SlamConfig:
    resolution: float = 0.1
    """Cell size in metres (0.05 to 0.1 is the usual range for a 2D lidar mapper)."""
    log_odds_free: float = -0.4
    """Log-odds added to a cell a beam passes through."""
    log_odds_occupied: float = 0.85
    """Log-odds added to the cell where a beam ends on an obstacle."""
    log_odds_clamp: float = 4.0
    """Log-odds are clamped to +/- this, so a cell can change its mind."""
    known_threshold: float = 0.2
    """|log-odds| above which a cell counts as known."""

    def validate(self) -> None:
        """Raise ValueError naming the setting ([env.slam] ...) that cannot make a grid."""
        if not self.resolution > 0:
            raise ValueError(f"slam.resolution must be a positive cell size in metres, got {self.resolution}")
        if not self.log_odds_free < 0 < self.log_odds_occupied:
            raise ValueError(f"slam.log_odds_free must be < 0 < slam.log_odds_occupied, got {self.log_odds_free} "
                             f"and {self.log_odds_occupied}")
        if not 0 < self.known_threshold < self.log_odds_clamp:
            raise ValueError(f"need 0 < slam.known_threshold < slam.log_odds_clamp, got {self.known_threshold} "
                             f"and {self.log_odds_clamp}")


class OccupancyGrids:
    def __init__(self, num_envs: int, bounds: tuple[float, float, float, float], config: SlamConfig) -> None:
        self.config = config
        self.num_envs = num_envs
        xmin, ymin, xmax, ymax = bounds
        self.origin = np.array([xmin, ymin])
        self.width = int(np.ceil((xmax - xmin) / config.resolution))
        self.height = int(np.ceil((ymax - ymin) / config.resolution))
        self.cells = self.width * self.height
        self.log_odds = np.zeros(num_envs * self.cells, dtype=np.float32)
        self._mask = np.zeros((num_envs * self.height, self.width), np.uint8)  # scan polygons, one tile per robot
        self.free_count = np.zeros(num_envs, dtype=np.int64)
        self.occupied_count = np.zeros(num_envs, dtype=np.int64)
        self._offsets: np.ndarray | None = None

    @property
    def known_count(self) -> np.ndarray:
        return self.free_count + self.occupied_count

    @property
    def nbytes(self) -> int:
        return self.log_odds.nbytes + self._mask.nbytes

    def reset(self, env_ids: np.ndarray) -> None:
        for env in np.asarray(env_ids, dtype=np.int64):
            self.log_odds[env * self.cells : (env + 1) * self.cells] = 0.0
        self.free_count[env_ids] = 0
        self.occupied_count[env_ids] = 0

    def grid(self, env: int) -> np.ndarray:
        """The (H, W) log-odds of one robot, row 0 at ymin."""
        return self.log_odds[env * self.cells : (env + 1) * self.cells].reshape(self.height, self.width)

    def update(
        self,
        env_ids: np.ndarray,
        poses: np.ndarray,
        beam_angles: np.ndarray,
        ranges: np.ndarray,
        hit: np.ndarray,
        range_max: float,
    ) -> np.ndarray:
        """Integrate one scan per listed robot; returns the change in known cells (len(env_ids),).

        poses (N, 3) are the poses the scans are placed at; beam_angles (B,) are relative to the
        heading; ranges and hit are (N, B).
        """
        cfg = self.config
        ids = np.asarray(env_ids, dtype=np.int64)
        before = self.known_count[ids].copy()
        step = np.float32(cfg.resolution)
        inv = np.float32(1.0 / cfg.resolution)
        width, height = self.width, self.height
        # grid coordinates (in cells) of each scan origin, kept inside the grid
        gx0 = np.clip((poses[:, 0] - self.origin[0]) * inv, 0, width - 1e-3).astype(np.float32)
        gy0 = np.clip((poses[:, 1] - self.origin[1]) * inv, 0, height - 1e-3).astype(np.float32)
        world = poses[:, 2:3] + beam_angles[None, :]  # (N, B)
        cos, sin = np.cos(world).astype(np.float32), np.sin(world).astype(np.float32)
        # end of each beam in cells, shortened so every sample stays inside the grid (convex box)
        length = np.minimum(ranges.astype(np.float32) * inv, self._box_exit(gx0, gy0, cos, sin))
        n = len(ids)
        # free space: the scan polygon (the robot, then every beam's end pulled back half a cell),
        # filled by OpenCV for all robots in one call, each robot's grid a tile of one tall image
        reach = np.maximum(length - np.float32(0.5), 0)
        scale = np.float32(1 << _SHIFT)
        poly = np.empty((n, cos.shape[1] + 1, 2), np.int32)
        tile_y = (np.arange(n, dtype=np.float32) * height)[:, None]
        poly[:, 0, 0] = ((gx0 - 0.5) * scale).astype(np.int32)  # OpenCV puts pixel centres at integers
        poly[:, 0, 1] = ((gy0 - 0.5 + tile_y[:, 0]) * scale).astype(np.int32)
        poly[:, 1:, 0] = ((gx0[:, None] + cos * reach - 0.5) * scale).astype(np.int32)
        poly[:, 1:, 1] = ((gy0[:, None] + sin * reach - 0.5 + tile_y) * scale).astype(np.int32)
        if self._mask.shape[0] < n * height:
            self._mask = np.zeros((n * height, width), np.uint8)
        mask = self._mask[: n * height]
        cv2.fillPoly(mask, list(poly[:, :, None, :]), 1, lineType=cv2.LINE_8, shift=_SHIFT)
        points = cv2.findNonZero(mask)  # each filled cell once, in row order (SIMD; faster than np.flatnonzero)
        mask[:] = 0
        if points is None:
            return self.known_count[ids] - before
        points = points.reshape(-1, 2)
        free = points[:, 1].astype(np.int64) * width + points[:, 0]
        if not np.array_equal(ids, np.arange(n)):  # tile j holds robot ids[j]
            tile = free // self.cells
            free = free + (ids[tile] - tile) * self.cells
        self._apply(free, cfg.log_odds_free)

        base = (ids * self.cells).astype(np.int64)
        end = np.maximum(length - np.float32(1e-3), 0)
        hcol = (gx0[:, None] + cos * end).astype(np.int64)
        hrow = (gy0[:, None] + sin * end).astype(np.int64)
        hits = (hrow * width + hcol + base[:, None])[hit]
        hits.sort()  # neighbouring beams often end in one cell: each cell once
        self._apply(hits[np.concatenate(([True], hits[1:] != hits[:-1]))] if hits.size else hits, cfg.log_odds_occupied)
        return self.known_count[ids] - before

    def _box_exit(self, gx0: np.ndarray, gy0: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
        """Distance in cells (N, B) from each origin along each beam to the grid's border."""
        tiny = np.float32(1e-9)
        w, h = np.float32(self.width - 1e-3), np.float32(self.height - 1e-3)
        with np.errstate(divide="ignore"):
            tx = np.where(cos > tiny, (w - gx0[:, None]) / cos, np.where(cos < -tiny, -gx0[:, None] / cos, np.inf))
            ty = np.where(sin > tiny, (h - gy0[:, None]) / sin, np.where(sin < -tiny, -gy0[:, None] / sin, np.inf))
        return np.minimum(tx, ty).astype(np.float32)

    def _apply(self, cells: np.ndarray, delta: float) -> None:
        """Add `delta` to each of the distinct `cells` (flat indices) and keep the per-robot counts exact."""
        if cells.size == 0:
            return
        cfg = self.config
        old = self.log_odds[cells]
        if delta < 0:
            new = np.maximum(old + np.float32(delta), np.float32(-cfg.log_odds_clamp))
        else:
            new = np.minimum(old + np.float32(delta), np.float32(cfg.log_odds_clamp))
        self.log_odds[cells] = new
        thr = np.float32(cfg.known_threshold)
        # a free update lowers log-odds: cells can become free, or stop being occupied; an occupied one the reverse
        if delta < 0:
            changed = ((old >= -thr) & (new < -thr)) | ((old > thr) & (new <= thr))
        else:
            changed = ((old <= thr) & (new > thr)) | ((old < -thr) & (new >= -thr))
        where = np.flatnonzero(changed)  # few cells change state per scan: count only those
        if where.size == 0:
            return
        o, n = old[where], new[where]
        env = cells[where] // self.cells
        d_occ = (n > thr).astype(np.int64) - (o > thr)
        d_free = (n < -thr).astype(np.int64) - (o < -thr)
        self.occupied_count += np.bincount(env, weights=d_occ, minlength=self.num_envs).astype(np.int64)
        self.free_count += np.bincount(env, weights=d_free, minlength=self.num_envs).astype(np.int64)

    def render(self, env: int) -> np.ndarray:
        """uint8 image (H, W), row 0 at the top: 127 unknown, white free, black occupied."""
        grid = self.grid(env)[::-1]
        thr = self.config.known_threshold
        img = np.full(grid.shape, 127, np.uint8)
        img[grid < -thr] = 255
        img[grid > thr] = 0
        return img

"""A batch of log-odds occupancy grids, one per robot, updated from every scan.

This is mapping with known poses: each scan is placed at the pose the simulator gives (or, with
odometry noise switched on, at a drifting dead-reckoned estimate, so the map smears as a real
SLAM front end's would without loop closure). It is not a full SLAM system; it produces the
known-cell counts (O_c and F_c of paper eq. 6) that the map rewards need.

Update rule per scan: every cell a beam passes through before its end point gets `log_odds_free`
once; the cell at a hit gets `log_odds_occupied` once. A cell is known free below
-`known_threshold`, known occupied above +`known_threshold`. All K grids live in one array and
are updated with flat fancy indexing, with a stamp array to visit each touched cell once per scan,
so the exact change in known cells per robot costs no sort and no loop over robots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SlamConfig:
    resolution: float = 0.1
    """Cell size in metres (issue: 0.05 to 0.1)."""
    log_odds_free: float = -0.4
    """Log-odds added to a cell a beam passes through."""
    log_odds_occupied: float = 0.85
    """Log-odds added to the cell where a beam ends on an obstacle."""
    log_odds_clamp: float = 4.0
    """Log-odds are clamped to +/- this, so a cell can change its mind."""
    known_threshold: float = 0.2
    """|log-odds| above which a cell counts as known."""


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
        self._stamp = np.zeros(num_envs * self.cells, dtype=np.int32)
        self.free_count = np.zeros(num_envs, dtype=np.int64)
        self.occupied_count = np.zeros(num_envs, dtype=np.int64)
        self._offsets: np.ndarray | None = None

    @property
    def known_count(self) -> np.ndarray:
        return self.free_count + self.occupied_count

    @property
    def nbytes(self) -> int:
        return self.log_odds.nbytes + self._stamp.nbytes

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
        num_samples = int(np.ceil(range_max * inv))
        along = np.arange(num_samples, dtype=np.float32) + np.float32(0.5)  # one sample per cell length
        valid = along[None, None, :] < (length - np.float32(0.5))[:, :, None]  # stop half a cell short
        cols = (gx0[:, None, None] + cos[:, :, None] * along).astype(np.int32)
        rows = (gy0[:, None, None] + sin[:, :, None] * along).astype(np.int32)
        base = (ids * self.cells).astype(np.int32)
        flat = rows * np.int32(width) + cols + base[:, None, None]
        self._apply(flat[valid], cfg.log_odds_free)

        end = np.maximum(length - np.float32(1e-3), 0)
        hcol = (gx0[:, None] + cos * end).astype(np.int32)
        hrow = (gy0[:, None] + sin * end).astype(np.int32)
        hits = (hrow * np.int32(width) + hcol + base[:, None])[hit]
        self._apply(hits, cfg.log_odds_occupied)
        return self.known_count[ids] - before

    def _box_exit(self, gx0: np.ndarray, gy0: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
        """Distance in cells (N, B) from each origin along each beam to the grid's border."""
        tiny = np.float32(1e-9)
        w, h = np.float32(self.width - 1e-3), np.float32(self.height - 1e-3)
        with np.errstate(divide="ignore"):
            tx = np.where(cos > tiny, (w - gx0[:, None]) / cos, np.where(cos < -tiny, -gx0[:, None] / cos, np.inf))
            ty = np.where(sin > tiny, (h - gy0[:, None]) / sin, np.where(sin < -tiny, -gy0[:, None] / sin, np.inf))
        return np.minimum(tx, ty).astype(np.float32)

    def _apply(self, flat: np.ndarray, delta: float) -> None:
        """Add `delta` once to each distinct cell in `flat` and keep the per-robot counts exact."""
        if flat.size == 0:
            return
        cfg = self.config
        order = np.arange(flat.size, dtype=np.int32)
        self._stamp[flat] = order
        unique = flat[self._stamp[flat] == order]  # one representative per cell, no sort
        old = self.log_odds[unique]
        new = np.clip(old + np.float32(delta), -cfg.log_odds_clamp, cfg.log_odds_clamp)
        self.log_odds[unique] = new
        thr = np.float32(cfg.known_threshold)
        d_occ = (new > thr).view(np.int8) - (old > thr).view(np.int8)
        d_free = (new < -thr).view(np.int8) - (old < -thr).view(np.int8)
        for counts, change in ((self.occupied_count, d_occ), (self.free_count, d_free)):
            changed = np.flatnonzero(change)  # few cells change state per scan: count only those
            if changed.size:
                env = unique[changed] // self.cells
                counts += np.bincount(env, weights=change[changed], minlength=self.num_envs).astype(np.int64)

    def render(self, env: int) -> np.ndarray:
        """uint8 image (H, W), row 0 at the top: 127 unknown, white free, black occupied."""
        grid = self.grid(env)[::-1]
        thr = self.config.known_threshold
        img = np.full(grid.shape, 127, np.uint8)
        img[grid < -thr] = 255
        img[grid > thr] = 0
        return img

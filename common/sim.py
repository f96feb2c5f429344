"""The batched navigation simulator: K differential-drive robots with lidar and SLAM grids on one map.

`NavBatch` is the one implementation behind the single Gymnasium env (K = 1) and the vector env
(K envs stepped by one call). It owns kinematics (unicycle, exact arc integration over a fixed
dt), collision (disc footprint against the map geometry), the lidar, the SLAM grids, the
rewards and the observation. It never sleeps and never resets on its own: the envs decide.
Optionally (docs/WORLD.md): acceleration limits between commanded and executed velocity
(common/dynamics.py), moving obstacles (common/movers.py), lidar faults, and a procedural world
per env and episode (common/procedural.py), each robot then with its own padded geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from zenav.common.dynamics import ramp
from zenav.common.lidar import Capsules, cast_fan_discs, cast_rays, clean_scan, distance_to_obstacles, nearest_obstacle, sector_minima
from zenav.common.maps import MapError, NavMap, load_map
from zenav.common.movers import MoverSpec, Movers
from zenav.common import map_stats, procedural
from zenav.common.rewards import REWARD_NAMES, REWARD_TERMS, RewardConfig, RewardInputs, compute_rewards
from zenav.common.slam import OccupancyGrids, SlamConfig


DROPOUT_VALUES = ("inf", "nan", "max")
MOVER_MOTIONS = ("turns", "waypoints")


@dataclass
class EnvConfig:
    map: str = "train"
    """Built-in map name (train, sparse, cluttered, validation, empty, rooms; each also as X-dynamic),
    procedural:<scattered|aisles|rooms|narrow|stubs|mixed>, or a native/ROS map YAML path."""
    reward: str = "dense"
    """sparse | slam | dense (Table 2)."""
    dt: float = 0.1
    """Simulated seconds per step."""
    max_steps: int = 300
    """Episode step limit; reaching it truncates (never terminates)."""
    robot_radius: float = 0.25
    """Disc footprint radius, metres (a Pioneer 3-DX is about 0.45 x 0.38 m)."""
    v_max: float = 1.0
    """Linear velocity for action +1; action -1 is 0 m/s (§3.2)."""
    w_max: float = math.pi / 2
    """Angular velocity magnitude for action +/-1, rad/s (§3.2)."""
    num_beams: int = 63
    """Lidar beams over the field of view; a multiple of num_sectors."""
    fov_deg: float = 180.0
    """Lidar field of view, centred on the heading."""
    range_max: float = 5.0
    """Lidar maximum range, metres."""
    range_noise_std: float = 0.01
    """Gaussian range noise, metres (clipped to [0, range_max])."""
    num_sectors: int = 21
    """Observation sectors, each the minimum of its beams (§3.1)."""
    goal_tolerance: float = 0.3
    """eta_D: the goal is reached below this distance, metres."""
    start_clearance: float = 0.45
    """Free space around a sampled start, metres."""
    goal_clearance: float = 0.35
    """Free space around a sampled goal, metres."""
    goal_min_distance: float = 1.0
    """Sampled goals are at least this far from the start, metres."""
    goal_detour_share: float = 0.0
    """Share of sampled goals drawn among those the robot must drive round an obstacle to reach (0: uniform goals, the paper's)."""
    goal_detour_min: float = 1.0
    """Such a goal's shortest path is at least this much longer than the unobstructed one, metres."""
    distance_scale: float = 10.0
    """Goal distance is divided by this (and clipped to 1) in the observation."""
    slam_enabled: bool = True
    """Update the SLAM grids every step (needed by the slam and dense rewards)."""
    odometry_noise: float = 0.0
    """Std of the relative error on v and w of the pose the SLAM grid is built at (0: known poses)."""
    # -- velocity dynamics (docs/WORLD.md): off by default, so the paper reproduction is unchanged --
    accel_limits: bool = False
    """Ramp the executed velocity towards the command at the limits below (False: executed = commanded)."""
    lin_accel: float = 0.3
    """Linear acceleration limit, m/s^2 (Pioneer 3-DX ARCOS factory TransAcc, 300 mm/s^2)."""
    lin_decel: float = 0.3
    """Linear deceleration limit, m/s^2 (Pioneer 3-DX ARCOS factory TransDecel, 300 mm/s^2)."""
    ang_accel: float = math.radians(100.0)
    """Angular acceleration limit, rad/s^2 (Pioneer 3-DX ARCOS factory RotAcc, 100 deg/s^2)."""
    ang_decel: float = math.radians(100.0)
    """Angular deceleration limit, rad/s^2 (Pioneer 3-DX ARCOS factory RotDecel, 100 deg/s^2)."""
    # -- sensor faults (seeded from the env's generator) --
    dropout_rate: float = 0.0
    """Fraction of beams per scan that return nothing (independent per beam and scan)."""
    dropout_value: str = "inf"
    """What a dropped beam reads: inf or nan (a driver's invalid reading) or max (range_max)."""
    lidar_angle_offset_deg: float = 0.0
    """Mounting error: beams are cast this far from where the scan says they point, degrees."""
    # -- moving obstacles (common/movers.py); a map that declares movers (e.g. cluttered-dynamic) sets these --
    procedural_narrow_width: float = 0.8
    """procedural:narrow (and mixed): the narrowest passage, metres (robot diameter 0.5 m + 0.3 m by default)."""
    movers: int = 0
    """Moving discs per robot's world."""
    mover_radius: float = 0.25
    """Mover disc radius, metres (a walking adult's shoulder half-width is about 0.23-0.25 m)."""
    mover_speed: tuple[float, float] = (0.2, 0.5)
    """Each mover's speed is drawn uniformly from this range per episode, m/s."""
    mover_motion: str = "turns"
    """turns (constant velocity, random turns) | waypoints (straight to random free points)."""
    mover_turn_rate: float = 0.2
    """turns: mean random turns per second (Poisson); each draws a new heading uniformly."""
    slam: SlamConfig = field(default_factory=SlamConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)

    def validate(self) -> None:
        if self.reward not in REWARD_NAMES:
            raise ValueError(f"unknown reward {self.reward!r}; choose one of {', '.join(REWARD_NAMES)}")
        if self.reward in ("slam", "dense") and not self.slam_enabled:
            raise ValueError(f"the {self.reward} reward needs the SLAM grid (slam_enabled = true)")
        if self.num_beams < self.num_sectors or self.num_beams % self.num_sectors:
            raise ValueError(f"num_beams ({self.num_beams}) must be a positive multiple of num_sectors ({self.num_sectors})")
        for name in ("dt", "robot_radius", "v_max", "w_max", "range_max", "goal_tolerance", "distance_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        # ranges checked at load time, so a bad setting is named here and not by numpy or OpenCV later
        for name in ("range_noise_std", "odometry_noise", "start_clearance", "goal_clearance", "goal_min_distance",
                     "goal_detour_min"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.goal_detour_share <= 1.0:
            raise ValueError(f"goal_detour_share must be in [0, 1], got {self.goal_detour_share}")
        if not 0 < self.fov_deg <= 360:
            raise ValueError(f"fov_deg must be in (0, 360], got {self.fov_deg}")
        self.slam.validate()
        for name in ("lin_accel", "lin_decel", "ang_accel", "ang_decel", "mover_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if procedural.parse(self.map) is not None and self.procedural_narrow_width < 2 * (self.robot_radius + 0.05):
            raise ValueError(f"procedural_narrow_width must be at least the robot's diameter + 0.1 m "
                             f"({2 * (self.robot_radius + 0.05):.2f}), got {self.procedural_narrow_width}")
        if not 0.0 <= self.dropout_rate <= 1.0:
            raise ValueError(f"dropout_rate must be in [0, 1], got {self.dropout_rate}")
        if self.dropout_value not in DROPOUT_VALUES:
            raise ValueError(f"dropout_value must be one of {', '.join(DROPOUT_VALUES)}, got {self.dropout_value!r}")
        if self.movers < 0:
            raise ValueError(f"movers must be >= 0, got {self.movers}")
        lo, hi = self.mover_speed
        if not 0 <= lo <= hi:
            raise ValueError(f"mover_speed must be [low, high] with 0 <= low <= high, got {self.mover_speed}")
        if self.mover_motion not in MOVER_MOTIONS:
            raise ValueError(f"mover_motion must be one of {', '.join(MOVER_MOTIONS)}, got {self.mover_motion!r}")
        if self.mover_turn_rate < 0:
            raise ValueError(f"mover_turn_rate must be >= 0, got {self.mover_turn_rate}")


def mover_spec(cfg: EnvConfig, nav_map: NavMap) -> MoverSpec:
    """The movers of a world: the map's own `movers` section if it declares one, else the env's settings."""
    spec = MoverSpec(cfg.movers, cfg.mover_radius, tuple(cfg.mover_speed), cfg.mover_motion, cfg.mover_turn_rate)
    declared = getattr(nav_map, "movers", None)
    if declared:
        spec = MoverSpec(**{**spec.__dict__, **declared})
    return spec


def sample_by_rejection(nav_map: NavMap, rng: np.random.Generator, n: int, clearance: float) -> np.ndarray:
    """`NavMap.sample_free`'s distribution (uniform over the cells with the clearance, jittered by a
    quarter cell) by drawing cells over the whole raster and keeping those with the clearance: no
    list of free cells, which a world used for one episode would build only to draw a few points."""
    ok = nav_map.clearance_map(clearance)
    h, w = ok.shape
    out = np.zeros((n, 2))
    todo = np.arange(n)
    for _ in range(1000):
        rows, cols = rng.integers(0, h, todo.size), rng.integers(0, w, todo.size)
        good = ok[rows, cols]
        x, y = nav_map.cell_to_world(rows[good], cols[good])
        jitter = rng.uniform(-0.25, 0.25, size=(2, int(good.sum()))) * nav_map.mask_resolution
        out[todo[good]] = np.column_stack([x + jitter[0], y + jitter[1]])
        todo = todo[~good]
        if todo.size == 0:
            return out
    raise MapError(f"{nav_map.source}: no free space with {clearance:.2f} m clearance for a robot")


def observation_bounds(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """Low/high of the observation: sectors/range, d/scale in [0, 1], bearing/pi, v/v_max, w/w_max."""
    low = np.concatenate([np.zeros(cfg.num_sectors), [0.0, -1.0, 0.0, -1.0]]).astype(np.float32)
    high = np.ones(cfg.num_sectors + 4, dtype=np.float32)
    return low, high


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def integrate_unicycle(pose: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Exact constant-(v, w) motion over dt for poses (K, 3): arcs, straight lines where w ~ 0."""
    x, y, th = pose[:, 0], pose[:, 1], pose[:, 2]
    th_new = th + w * dt
    straight = np.abs(w) < 1e-9
    safe_w = np.where(straight, 1.0, w)
    arc_x = v / safe_w * (np.sin(th_new) - np.sin(th))
    arc_y = -v / safe_w * (np.cos(th_new) - np.cos(th))
    x_new = x + np.where(straight, v * dt * np.cos(th), arc_x)
    y_new = y + np.where(straight, v * dt * np.sin(th), arc_y)
    return np.stack([x_new, y_new, wrap_angle(th_new)], axis=1)


class NavBatch:
    """K robots on one map. Call `reset(ids, rng)` for some robots, then `step(actions, rng)` for all."""

    def __init__(self, cfg: EnvConfig, num_envs: int, nav_map: NavMap | None = None) -> None:
        cfg.validate()
        self.cfg = cfg
        self.num_envs = num_envs
        k = num_envs
        self.family = procedural.parse(cfg.map) if nav_map is None else None
        self.env_maps: list[NavMap] | None = None  # procedural: each env's own world, redrawn every episode
        if self.family is not None:
            # every env starts in one seeded world; its first reset draws its own from the env's generator
            self.map = procedural.generate(self.family, np.random.default_rng(0), cfg.procedural_narrow_width)
            self.env_maps = [self.map] * k
            self.segments = np.full((k, 2 * len(self.map.segments) + 16, 4), np.nan)  # NaN rows: padding
            self.circles = np.full((k, 2 * len(self.map.circles) + 8, 3), np.nan)
            for i in range(k):
                self._set_world(i, self.map)
        else:
            self.map = nav_map if nav_map is not None else load_map(cfg.map)
            self.segments = self.map.segments
            self.circles = self.map.circles
        # sampling must be possible at all, checked once here: a clear error, not a hang later
        if not self.map.clearance_map(cfg.start_clearance).any():
            raise MapError(f"{self.map.source}: no free space with {cfg.start_clearance} m clearance for a start")
        half = math.radians(cfg.fov_deg) / 2
        self.beam_angles = np.linspace(-half, half, cfg.num_beams)  # relative to the heading
        self.pose = np.zeros((k, 3))
        self.slam_pose = np.zeros((k, 3))
        self.v = np.zeros(k)
        self.w = np.zeros(k)
        self.goal = np.zeros((k, 2))
        self.steps = np.zeros(k, dtype=np.int64)
        self.distance = np.zeros(k)
        self.total_distance = np.ones(k)
        self.path_length = np.zeros(k)
        self.ranges = np.zeros((k, cfg.num_beams), dtype=np.float32)
        self._hit = np.zeros((k, cfg.num_beams), dtype=bool)  # which beams ended on an obstacle
        self.raw_ranges = np.zeros((k, cfg.num_beams), dtype=np.float32)  # as a driver reports it: inf/NaN = no return
        self._slam_ranges = np.zeros((k, cfg.num_beams), dtype=np.float32) if cfg.dropout_rate > 0 else None
        self._dropout_reading = {"inf": np.inf, "nan": np.nan, "max": cfg.range_max}[cfg.dropout_value]
        self._angle_offset = math.radians(cfg.lidar_angle_offset_deg)
        self.grids = OccupancyGrids(k, self.map.bounds, cfg.slam) if cfg.slam_enabled else None
        res = cfg.slam.resolution
        self.cells_per_step = cfg.v_max * cfg.dt * 2 * cfg.range_max / res**2  # G_t normaliser
        self.reward_terms = REWARD_TERMS[cfg.reward]
        self.mover_spec = mover_spec(cfg, self.map)
        self.movers = Movers(k, self.mover_spec) if self.mover_spec.count else None
        # (accel, decel) columns for the stacked (v, w) rows that `ramp` drives in one call
        self._ramp_rates = (np.array([[cfg.lin_accel], [cfg.ang_accel]]), np.array([[cfg.lin_decel], [cfg.ang_decel]]))
        self._capsules: Capsules | None = None  # the fixed world's nearest-obstacle query, built on first use

    # -- episodes -------------------------------------------------------------------------------

    def reset(
        self,
        env_ids: np.ndarray,
        rng: np.random.Generator,
        starts: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> None:
        """Start new episodes for `env_ids`: sampled in free space, or the given starts (N, 3) / goals (N, 2)."""
        ids = np.asarray(env_ids, dtype=np.int64)
        if ids.size == 0:
            return
        n = ids.size
        cfg = self.cfg
        if self.env_maps is not None:
            starts, goals = self._new_worlds(ids, rng, starts, goals)
        if starts is None:
            xy = self.map.sample_free(rng, n, cfg.start_clearance)
            starts = np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])
        starts = np.asarray(starts, dtype=np.float64).reshape(n, 3)
        if goals is None:
            goals = self._sample_goals(starts[:, :2], rng)
        goals = np.asarray(goals, dtype=np.float64).reshape(n, 2)
        self.pose[ids] = starts
        self.slam_pose[ids] = starts
        self.goal[ids] = goals
        self.v[ids] = 0.0
        self.w[ids] = 0.0
        self.steps[ids] = 0
        self.path_length[ids] = 0.0
        self.distance[ids] = np.hypot(*(goals - starts[:, :2]).T)
        self.total_distance[ids] = np.maximum(self.distance[ids], 1e-6)
        if self.movers is not None:
            self.movers.reset(ids, rng, self._sample_free, starts[:, :2], cfg.robot_radius)
        self._scan(ids, rng)
        if self.grids is not None:
            self.grids.reset(ids)
            self.grids.update(ids, self.slam_pose[ids], self.beam_angles, self._slam_scan(ids), self._hit[ids], cfg.range_max)

    def _new_worlds(self, ids: np.ndarray, rng: np.random.Generator, starts: np.ndarray | None,
                    goals: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Procedural: draw a new world for each listed env, with a start and goal in it unless given."""
        cfg = self.cfg
        out_starts, out_goals = np.zeros((ids.size, 3)), np.zeros((ids.size, 2))
        given_s = None if starts is None else np.asarray(starts, dtype=np.float64).reshape(ids.size, 3)
        given_g = None if goals is None else np.asarray(goals, dtype=np.float64).reshape(ids.size, 2)
        # reachability through passages the robot fits (narrow gaps may be below the goal clearance)
        connect = min(cfg.goal_clearance, cfg.robot_radius + 0.05)
        for j, i in enumerate(ids):
            for _ in range(50):
                world = procedural.generate(self.family, rng, cfg.procedural_narrow_width)
                if not world.clearance_map(cfg.start_clearance).any():
                    continue
                if given_s is not None:
                    start = given_s[j]
                else:
                    start = np.append(sample_by_rejection(world, rng, 1, cfg.start_clearance)[0], rng.uniform(-np.pi, np.pi))
                try:
                    goal = given_g[j] if given_g is not None else self._sample_goals(start[None, :2], rng, world, connect)[0]
                except MapError:  # a start in a pocket with no goal far enough: another world
                    continue
                break
            else:
                raise MapError(f"procedural:{self.family}: no world with a start and a reachable goal in 50 draws")
            self.env_maps[i] = world
            self._set_world(i, world)
            out_starts[j], out_goals[j] = start, goal
        return out_starts, out_goals

    def _set_world(self, i: int, world: NavMap) -> None:
        """Write env i's world into the padded per-env geometry arrays, growing them if needed."""
        for name, rows in (("segments", world.segments), ("circles", world.circles)):
            arr = getattr(self, name)
            if len(rows) > arr.shape[1]:
                grown = np.full((arr.shape[0], len(rows) + 16, arr.shape[2]), np.nan)
                grown[:, : arr.shape[1]] = arr
                setattr(self, name, grown)
                arr = grown
            arr[i, : len(rows)] = rows
            arr[i, len(rows):] = np.nan

    def map_of(self, i: int) -> NavMap:
        """The map env i is on now (its own world on procedural maps)."""
        return self.env_maps[i] if self.env_maps is not None else self.map

    def _sample_goals(self, starts_xy: np.ndarray, rng: np.random.Generator, nav_map: NavMap | None = None,
                      connect: float | None = None) -> np.ndarray:
        """Goals with clearance, far enough from each start, in the start's connected free space.

        With `goal_detour_share` > 0, that share of them (drawn per goal) is redrawn among the goals
        behind obstacles (`_detour_goal`); a start with none keeps its uniform goal."""
        cfg = self.cfg
        nav_map = self.map if nav_map is None else nav_map
        raster = cfg.goal_clearance if connect is None else connect  # the clearance reachability is judged at
        labels = nav_map.component_labels(raster)
        n = len(starts_xy)
        goals = np.zeros((n, 2))
        todo = np.arange(n)
        start_rows, start_cols = nav_map.world_to_cell(starts_xy[:, 0], starts_xy[:, 1])
        start_label = labels[start_rows, start_cols]
        sample = nav_map.sample_free if connect is None else partial(sample_by_rejection, nav_map)
        for _ in range(100):
            cand = sample(rng, todo.size, cfg.goal_clearance)
            r, c = nav_map.world_to_cell(cand[:, 0], cand[:, 1])
            far = np.hypot(*(cand - starts_xy[todo]).T) >= cfg.goal_min_distance
            same = (labels[r, c] == start_label[todo]) | (start_label[todo] == 0)
            ok = far & same
            goals[todo[ok]] = cand[ok]
            todo = todo[~ok]
            if todo.size == 0:
                break
        else:
            raise MapError(
                f"{nav_map.source}: cannot place goals {cfg.goal_min_distance} m from the start in reachable free space"
            )
        if cfg.goal_detour_share > 0:  # no draw at all at 0, so uniform goals stay those of earlier versions
            for i in np.nonzero(rng.random(n) < cfg.goal_detour_share)[0]:
                goal = self._detour_goal(starts_xy[i], rng, nav_map, raster)
                if goal is not None:
                    goals[i] = goal
        return goals

    def _detour_goal(self, start_xy: np.ndarray, rng: np.random.Generator, nav_map: NavMap,
                     connect: float) -> np.ndarray | None:
        """A goal whose shortest path from the start (on the `connect` raster) is at least `goal_detour_min` m
        longer than the unobstructed one, uniformly over such cells (jittered inside the cell); None if there is none."""
        cfg = self.cfg
        detour = map_stats.grid_detours(nav_map, (float(start_xy[0]), float(start_xy[1])), connect)
        reachable = np.isfinite(detour)  # inf: no path (a cell the robot cannot get to scores no detour)
        rows, cols = np.nonzero(nav_map.clearance_map(cfg.goal_clearance) & reachable & (detour >= cfg.goal_detour_min))
        if rows.size:
            x, y = nav_map.cell_to_world(rows, cols)
            far = np.hypot(x - start_xy[0], y - start_xy[1]) >= cfg.goal_min_distance
            rows, cols = rows[far], cols[far]
        if rows.size == 0:
            return None
        k = int(rng.integers(rows.size))
        x, y = nav_map.cell_to_world(rows[k], cols[k])
        jitter = rng.uniform(-0.25, 0.25, size=2) * nav_map.mask_resolution
        return np.array([x + jitter[0], y + jitter[1]])

    def _sample_free(self, env_ids: np.ndarray, rng: np.random.Generator, clearance: float) -> np.ndarray:
        """One free point (n, 2) with the given clearance in each listed env's world."""
        if self.env_maps is not None:
            return np.array([sample_by_rejection(self.env_maps[e], rng, 1, clearance)[0] for e in env_ids]).reshape(-1, 2)
        return self.map.sample_free(rng, len(env_ids), clearance)

    def _nearest_static(self, points: np.ndarray, within: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance (K, P) from points (K, P, 2) to each env's static geometry wherever it is below
        `within` (larger or inf elsewhere), and the unit normal (K, P, 2) from it towards the point
        there (zero elsewhere)."""
        if self.env_maps is not None:
            dist, normal = nearest_obstacle(points, self.segments, self.circles)
            return dist, np.where((dist < within)[..., None], normal, 0.0)
        # the map's distance raster (cell centre to the nearest blocked cell) bounds the true distance
        # from below to within a cell diagonal, so only points it puts near something are computed exactly
        k, p = points.shape[:2]
        if self._capsules is None:
            self._capsules = Capsules(self.segments, self.circles)
            self.map.clearance_map(0.0)  # makes sure the raster exists
        raster, res = self.map._distance, self.map.mask_resolution
        xmin, ymin = self.map.bounds[:2]
        cols = ((points[..., 0] - xmin) * (1.0 / res)).astype(np.intp)
        rows = ((points[..., 1] - ymin) * (1.0 / res)).astype(np.intp)
        np.clip(cols, 0, raster.shape[1] - 1, out=cols)
        np.clip(rows, 0, raster.shape[0] - 1, out=rows)
        dist = np.full((k, p), np.inf)
        normal = np.zeros((k, p, 2))
        near = raster[rows, cols] < within + 1.5 * res
        if near.any():
            d, n = self._capsules.nearest(points[near])
            close = d < within
            dist[near] = d
            normal[near] = np.where(close[:, None], n, 0.0)
        return dist, normal

    # -- stepping -------------------------------------------------------------------------------

    def _scan(self, ids: np.ndarray, rng: np.random.Generator) -> None:
        """Cast every listed robot's lidar; a driver's raw scan (inf/NaN for dropped beams) is kept in
        `raw_ranges`, the cleaned one (no return -> range_max) in `ranges`, which everything reads."""
        cfg = self.cfg
        pose = self.pose[ids]
        angles = pose[:, 2:3] + (self.beam_angles + self._angle_offset)[None, :]
        if self.env_maps is not None:
            ranges, hit = cast_rays(pose[:, :2], angles, self.segments[ids], self.circles[ids], cfg.range_max)
        else:
            ranges, hit = cast_rays(pose[:, :2], angles, self.segments, self.circles, cfg.range_max)
        if self.movers is not None:  # the lidar sees the movers where they are now
            to_mover = cast_fan_discs(pose[:, :2], pose[:, 2] + self._angle_offset, self.beam_angles,
                                      self.movers.discs()[ids], cfg.range_max)
            closer = to_mover < ranges
            ranges = np.where(closer, to_mover, ranges)
            hit = hit | closer
        if cfg.range_noise_std > 0:
            noise = rng.standard_normal(ranges.shape, dtype=np.float32) * np.float32(cfg.range_noise_std)
            ranges = np.clip(ranges + noise, 0.0, cfg.range_max)
        if cfg.dropout_rate > 0:
            dropped = rng.random(ranges.shape) < cfg.dropout_rate
            raw = ranges.copy()
            raw[dropped] = self._dropout_reading
            self.raw_ranges[ids] = raw
            ranges = clean_scan(raw, cfg.range_max)
            hit = hit & ~dropped
            # a mapper skips invalid (inf/NaN) beams: no free space is claimed along them
            self._slam_ranges[ids] = np.where(np.isfinite(raw), ranges, 0.0)
        else:
            self.raw_ranges[ids] = ranges
        self.ranges[ids] = ranges
        self._hit[ids] = hit

    def _slam_scan(self, ids: np.ndarray | slice) -> np.ndarray:
        return self._slam_ranges[ids] if self.cfg.dropout_rate > 0 else self.ranges[ids]

    def step(self, actions: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Apply normalised actions (K, 2) in [-1, 1] to every robot; returns reward (K,) and step data."""
        cfg = self.cfg
        all_ids = np.arange(self.num_envs)
        v_cmd = (actions[:, 0].astype(np.float64) + 1.0) * 0.5 * cfg.v_max  # §3.2: v in [0, v_max]
        w_cmd = actions[:, 1].astype(np.float64) * cfg.w_max
        if cfg.accel_limits:  # the executed velocity ramps towards the command (common/dynamics.py)
            (v, w), (v_mean, w_mean) = ramp(np.stack([self.v, self.w]), np.stack([v_cmd, w_cmd]),
                                            self._ramp_rates[0], self._ramp_rates[1], cfg.dt)
        else:  # kinematic: executed = commanded within the step
            v = v_mean = v_cmd
            w = w_mean = w_cmd
        w_prev = self.w.copy()
        old_xy = self.pose[:, :2].copy()
        if self.movers is not None:  # the world moves over the same dt
            self.movers.step(cfg.dt, rng, self._sample_free, self._nearest_static)
        self.pose = integrate_unicycle(self.pose, v_mean, w_mean, cfg.dt)
        if cfg.odometry_noise > 0:
            noise = 1.0 + cfg.odometry_noise * rng.standard_normal((2, self.num_envs))
            self.slam_pose = integrate_unicycle(self.slam_pose, v_mean * noise[0], w_mean * noise[1], cfg.dt)
        else:
            self.slam_pose = self.pose
        self.v, self.w = v, w
        self.steps += 1
        self.path_length += np.hypot(*(self.pose[:, :2] - old_xy).T)
        prev_distance = self.distance
        self.distance = np.hypot(*(self.goal - self.pose[:, :2]).T)
        reached = self.distance < cfg.goal_tolerance
        if self.env_maps is not None:
            clearance = nearest_obstacle(self.pose[:, None, :2], self.segments, self.circles)[0][:, 0]
        else:
            clearance = distance_to_obstacles(self.pose[:, :2], self.segments, self.circles)
        if self.movers is not None:  # touching a mover is a collision
            gap = np.hypot(*(self.movers.pos - self.pose[:, None, :2]).transpose(2, 0, 1)) - self.mover_spec.radius
            clearance = np.minimum(clearance, np.maximum(gap, 0.0).min(axis=1))
        collided = clearance < cfg.robot_radius
        self._scan(all_ids, rng)
        if self.grids is not None:
            gained = self.grids.update(all_ids, self.slam_pose, self.beam_angles, self._slam_scan(all_ids), self._hit, cfg.range_max)
        else:
            gained = np.zeros(self.num_envs)
        reward, terms = compute_rewards(
            cfg.reward,
            cfg.rewards,
            RewardInputs(
                v=v, w=w, w_prev=w_prev, min_laser=self.ranges.min(axis=1).astype(np.float64),
                distance=self.distance, prev_distance=prev_distance, total_distance=self.total_distance,
                new_cells=gained / self.cells_per_step, reached=reached, collided=collided,
            ),
        )
        data = {"reached": reached, "collided": collided & ~reached, "collision_contact": collided, **terms}
        return reward, data

    def observations(self) -> np.ndarray:
        """(K, num_sectors + 4) float32 (OBS_DIM = 25 by default): 21 sector minima / range, d / scale, bearing / pi, v / v_max, w / w_max."""
        cfg = self.cfg
        sectors = sector_minima(self.ranges, cfg.num_sectors) / np.float32(cfg.range_max)
        delta = self.goal - self.pose[:, :2]
        bearing = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - self.pose[:, 2])
        tail = np.column_stack([
            np.minimum(self.distance / cfg.distance_scale, 1.0),
            bearing / np.pi,
            self.v / cfg.v_max,
            self.w / cfg.w_max,
        ])
        obs = np.concatenate([sectors, tail.astype(np.float32)], axis=1)
        return np.clip(obs, -1.0, 1.0).astype(np.float32, copy=False)

    def known_counts(self) -> tuple[np.ndarray, np.ndarray]:
        if self.grids is None:
            zero = np.zeros(self.num_envs, dtype=np.int64)
            return zero, zero
        return self.grids.free_count, self.grids.occupied_count

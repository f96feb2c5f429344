"""Maps: the native zenav YAML format, the ROS map_server format, and the built-in maps.

A `NavMap` is geometry only: line segments (walls, the edges of rectangles and polygons, the
contours of an occupancy image) and circles, inside world bounds. The simulator ray-casts and
collides against exactly these. For sampling starts and goals it also keeps a rasterised
free-space mask (`free_mask`), from which poses with a given clearance are drawn.

Native format (all lengths in metres, angles in degrees)::

    zenav_map: 1
    name: train
    bounds: [0, 0, 10, 10]          # xmin, ymin, xmax, ymax; the four outer walls are added
    walls: [[x1, y1, x2, y2], ...]  # thin walls
    rectangles: [{center: [x, y], size: [w, h], angle: 0}, ...]
    circles: [{center: [x, y], radius: r}, ...]
    polygons: [[[x, y], [x, y], [x, y], ...], ...]
    start: [x, y, theta_deg]        # evaluation start pose (optional)
    goals: [[x, y], ...]            # evaluation goals (optional)
    movers: {count: 4, radius: 0.25, speed: [0.2, 0.5], motion: turns, turn_rate: 0.2}  # optional

A `movers` section makes the map dynamic: it sets the moving obstacles of every episode on it
(common/movers.py) and takes precedence over the env's mover settings. Every built-in map X
also exists as `X-dynamic`: the same map with DYNAMIC_MOVERS (4 movers at 0.2-0.5 m/s).

ROS map_server format: a YAML with `image`, `resolution`, `origin`, `negate`,
`occupied_thresh`, `free_thresh` (and optional `mode`), next to a PGM/PNG. Occupied pixels are
traced with cv2.findContours and simplified with cv2.approxPolyDP (tolerance: one pixel) into
segments; free pixels (probability below free_thresh) are the sampling space, unknown ones
are neither. Like map_server, the origin's yaw is ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

STATIC_MAPS = ("train", "sparse", "cluttered", "validation", "empty", "rooms")
DYNAMIC_SUFFIX = "-dynamic"
DYNAMIC_MOVERS = {"count": 4, "radius": 0.25, "speed": (0.2, 0.5), "motion": "turns", "turn_rate": 0.2}
"""The movers of the built-in `-dynamic` variants: walking-pace discs the size of a person (docs/WORLD.md)."""
MOVER_KEYS = ("count", "radius", "speed", "motion", "turn_rate")
BUILTIN_MAPS = STATIC_MAPS + tuple(name + DYNAMIC_SUFFIX for name in STATIC_MAPS)
SAMPLING_RESOLUTION = 0.05
"""Metres per cell of the free-space raster used for start/goal sampling."""


class MapError(ValueError):
    """A map that cannot be loaded; the message names the file and the problem."""


@dataclass
class NavMap:
    name: str
    bounds: tuple[float, float, float, float]
    segments: np.ndarray  # (S, 4) float64: x1, y1, x2, y2
    circles: np.ndarray  # (C, 3) float64: cx, cy, r
    free_mask: np.ndarray  # (H, W) bool, row 0 at ymin; True where a robot centre may be
    mask_resolution: float
    start: tuple[float, float, float] | None = None  # x, y, theta (radians)
    goals: np.ndarray | None = None  # (G, 2)
    movers: dict[str, Any] | None = None  # a dynamic map's mover settings (MOVER_KEYS)
    source: str = "builtin"
    _clearance_cache: dict[float, np.ndarray] = field(default_factory=dict, repr=False)
    _cells_cache: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)
    _labels_cache: dict[float, np.ndarray] = field(default_factory=dict, repr=False)
    _distance: np.ndarray | None = field(default=None, repr=False)
    _graph_cache: dict[float, Any] = field(default_factory=dict, repr=False)  # common.map_stats.grid_graph

    @property
    def size(self) -> tuple[float, float]:
        xmin, ymin, xmax, ymax = self.bounds
        return xmax - xmin, ymax - ymin

    @property
    def diagonal(self) -> float:
        return float(math.hypot(*self.size))

    def clearance_map(self, clearance: float) -> np.ndarray:
        """Bool raster: cells whose centre is free and at least `clearance` from any obstacle."""
        key = round(clearance, 4)
        if key not in self._clearance_cache:
            if self._distance is None:  # metres from each cell centre to the nearest blocked cell, once per map
                free = self.free_mask.astype(np.uint8)
                padded = cv2.copyMakeBorder(free, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
                self._distance = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1] * self.mask_resolution
            self._clearance_cache[key] = (self._distance >= clearance) & self.free_mask
        return self._clearance_cache[key]

    def cell_to_world(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xmin, ymin, _, _ = self.bounds
        return xmin + (cols + 0.5) * self.mask_resolution, ymin + (rows + 0.5) * self.mask_resolution

    def world_to_cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xmin, ymin, _, _ = self.bounds
        h, w = self.free_mask.shape
        cols = np.clip(((np.asarray(x) - xmin) / self.mask_resolution).astype(np.int64), 0, w - 1)
        rows = np.clip(((np.asarray(y) - ymin) / self.mask_resolution).astype(np.int64), 0, h - 1)
        return rows, cols

    def is_clear(self, x: np.ndarray, y: np.ndarray, clearance: float) -> np.ndarray:
        rows, cols = self.world_to_cell(x, y)
        return self.clearance_map(clearance)[rows, cols]

    def sample_free(self, rng: np.random.Generator, n: int, clearance: float) -> np.ndarray:
        """n points (n, 2) uniformly among cells with the given clearance (jittered inside the cell)."""
        key = round(clearance, 4)
        if key not in self._cells_cache:
            self._cells_cache[key] = np.nonzero(self.clearance_map(clearance))
        rows, cols = self._cells_cache[key]
        if rows.size == 0:
            raise MapError(f"{self.source}: no free space with {clearance:.2f} m clearance for a robot")
        pick = rng.integers(0, rows.size, size=n)
        x, y = self.cell_to_world(rows[pick], cols[pick])
        # jitter within a quarter cell keeps the point inside a cell that has the clearance
        jitter = rng.uniform(-0.25, 0.25, size=(2, n)) * self.mask_resolution
        return np.stack([x + jitter[0], y + jitter[1]], axis=1)

    def component_labels(self, clearance: float) -> np.ndarray:
        """cv2.connectedComponents labels (8-connected) of the cells with the given clearance; 0 is blocked."""
        key = round(clearance, 4)
        if key not in self._labels_cache:
            clear = self.clearance_map(clearance).astype(np.uint8)
            self._labels_cache[key] = cv2.connectedComponents(clear, connectivity=8)[1]
        return self._labels_cache[key]

    def reachable_from(self, point: tuple[float, float], clearance: float) -> np.ndarray:
        """Bool raster of cells connected to `point` through space with the given clearance."""
        clear = self.clearance_map(clearance).astype(np.uint8)
        _, labels = cv2.connectedComponents(clear, connectivity=8)
        r, c = self.world_to_cell(np.array([point[0]]), np.array([point[1]]))
        label = labels[r[0], c[0]]
        return (labels == label) & (clear > 0) if label else np.zeros_like(clear, dtype=bool)


# ---------------------------------------------------------------------------------------------
# Loading


def load_map(name_or_path: str | Path) -> NavMap:
    """A built-in map by name (see BUILTIN_MAPS) or a native/ROS YAML file."""
    text = str(name_or_path)
    if text in BUILTIN_MAPS and text.endswith(DYNAMIC_SUFFIX):
        nav_map = load_map(text[: -len(DYNAMIC_SUFFIX)])
        nav_map.name, nav_map.source = text, f"builtin:{text}"
        nav_map.movers = dict(DYNAMIC_MOVERS)
        return nav_map
    if text in BUILTIN_MAPS:
        ref = resources.files("zenav.common.maps_data").joinpath(f"{text}.yaml")
        with resources.as_file(ref) as path:
            nav_map = _load_yaml_file(Path(path))
        nav_map.source = f"builtin:{text}"
        return nav_map
    path = Path(text)
    if not path.suffix and not path.exists():
        raise MapError(f"{text}: not a built-in map ({', '.join(BUILTIN_MAPS)}) and no such file")
    return _load_yaml_file(path)


def _load_yaml_file(path: Path) -> NavMap:
    if not path.is_file():
        raise MapError(f"{path}: no such map file")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise MapError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise MapError(f"{path}: expected a YAML mapping at the top level")
    try:
        if "image" in data:
            return _from_ros(data, path)
        return _from_native(data, path)
    except MapError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as err:
        raise MapError(f"{path}: malformed map: {err}") from None


def map_from_dict(data: dict, source: Path) -> NavMap:
    """A native map from its description (the YAML format above, as a dict); `source` names it in errors."""
    try:
        return _from_native(data, source)
    except MapError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as err:
        raise MapError(f"{source}: malformed map: {err}") from None


def _floats(value: Any, n: int | None, what: str, path: Path) -> list[float]:
    if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
        raise MapError(f"{path}: {what} must be a list of {n} numbers, got {value!r}")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise MapError(f"{path}: {what} must hold numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise MapError(f"{path}: {what} holds a non-finite number: {value!r}")
    return out


def _from_native(data: dict, path: Path) -> NavMap:
    known = {"zenav_map", "name", "bounds", "walls", "rectangles", "circles", "polygons", "start", "goals", "movers"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise MapError(f"{path}: unknown key(s) {', '.join(unknown)}; a native map has {', '.join(sorted(known))}")
    if "bounds" not in data:
        raise MapError(f"{path}: a native map needs 'bounds: [xmin, ymin, xmax, ymax]' (or 'image' for a ROS map)")
    xmin, ymin, xmax, ymax = _floats(data["bounds"], 4, "bounds", path)
    if xmax <= xmin or ymax <= ymin:
        raise MapError(f"{path}: bounds must have xmax > xmin and ymax > ymin, got {data['bounds']}")
    segments: list[list[float]] = [
        [xmin, ymin, xmax, ymin], [xmax, ymin, xmax, ymax], [xmax, ymax, xmin, ymax], [xmin, ymax, xmin, ymin]
    ]
    solids: list[np.ndarray] = []  # filled polygons, for the free-space raster
    for i, wall in enumerate(data.get("walls") or []):
        segments.append(_floats(wall, 4, f"walls[{i}]", path))
    for i, rect in enumerate(data.get("rectangles") or []):
        if not isinstance(rect, dict):
            raise MapError(f"{path}: rectangles[{i}] must be a mapping with center, size and optional angle")
        cx, cy = _floats(rect.get("center"), 2, f"rectangles[{i}].center", path)
        w, h = _floats(rect.get("size"), 2, f"rectangles[{i}].size", path)
        if w <= 0 or h <= 0:
            raise MapError(f"{path}: rectangles[{i}].size must be positive, got {rect.get('size')}")
        angle = math.radians(float(rect.get("angle", 0.0)))
        corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        solids.append(corners @ rot.T + [cx, cy])
    for i, poly in enumerate(data.get("polygons") or []):
        if not isinstance(poly, (list, tuple)) or len(poly) < 3:
            raise MapError(f"{path}: polygons[{i}] needs at least 3 vertices")
        solids.append(np.array([_floats(v, 2, f"polygons[{i}] vertex", path) for v in poly]))
    for solid in solids:
        for a, b in zip(solid, np.roll(solid, -1, axis=0)):
            segments.append([a[0], a[1], b[0], b[1]])
    circles: list[list[float]] = []
    for i, circ in enumerate(data.get("circles") or []):
        if not isinstance(circ, dict):
            raise MapError(f"{path}: circles[{i}] must be a mapping with center and radius")
        cx, cy = _floats(circ.get("center"), 2, f"circles[{i}].center", path)
        r = float(circ.get("radius", 0.0))
        if not r > 0:
            raise MapError(f"{path}: circles[{i}].radius must be positive")
        circles.append([cx, cy, r])

    res = SAMPLING_RESOLUTION
    width, height = int(math.ceil((xmax - xmin) / res)), int(math.ceil((ymax - ymin) / res))
    occupied = np.zeros((height, width), np.uint8)
    to_px = lambda pts: np.round((np.asarray(pts) - [xmin, ymin]) / res - 0.5).astype(np.int32)  # noqa: E731
    for solid in solids:
        cv2.fillPoly(occupied, [to_px(solid)], 1)
    if len(segments) > 4:  # every inner segment's end points in one call, then one cv2.line each
        ends = to_px(np.array(segments[4:], dtype=np.float64).reshape(-1, 2, 2)).tolist()
        for p, q in ends:
            cv2.line(occupied, (p[0], p[1]), (q[0], q[1]), 1, thickness=1)
    for cx, cy, r in circles:
        c = to_px([cx, cy])
        cv2.circle(occupied, (int(c[0]), int(c[1])), max(1, int(round(r / res))), 1, thickness=-1)
    nav_map = NavMap(
        name=str(data.get("name", path.stem)),
        bounds=(xmin, ymin, xmax, ymax),
        segments=np.array(segments, dtype=np.float64).reshape(-1, 4),
        circles=np.array(circles, dtype=np.float64).reshape(-1, 3),
        free_mask=occupied == 0,
        mask_resolution=res,
        source=str(path),
    )
    _read_eval_protocol(nav_map, data, path)
    return nav_map


def _read_eval_protocol(nav_map: NavMap, data: dict, path: Path) -> None:
    if data.get("start") is not None:
        x, y, theta = _floats(data["start"], 3, "start", path)
        nav_map.start = (x, y, math.radians(theta))
    if data.get("goals") is not None:
        goals = data["goals"]
        if not isinstance(goals, list) or not goals:
            raise MapError(f"{path}: goals must be a non-empty list of [x, y]")
        nav_map.goals = np.array([_floats(g, 2, f"goals[{i}]", path) for i, g in enumerate(goals)])
    if data.get("movers") is not None:
        nav_map.movers = _read_movers(data["movers"], path)


def _read_movers(section: Any, path: Path) -> dict[str, Any]:
    if not isinstance(section, dict):
        raise MapError(f"{path}: movers must be a mapping with some of {', '.join(MOVER_KEYS)}")
    unknown = sorted(set(section) - set(MOVER_KEYS))
    if unknown:
        raise MapError(f"{path}: unknown movers key(s) {', '.join(unknown)}; known: {', '.join(MOVER_KEYS)}")
    out: dict[str, Any] = {}
    if "count" in section:
        count = section["count"]
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise MapError(f"{path}: movers.count must be a non-negative integer, got {count!r}")
        out["count"] = count
    for key in ("radius", "turn_rate"):
        if key in section:
            (value,) = _floats([section[key]], 1, f"movers.{key}", path)
            if value < 0 or (key == "radius" and value == 0):
                raise MapError(f"{path}: movers.{key} must be {'positive' if key == 'radius' else '>= 0'}, got {value}")
            out[key] = value
    if "speed" in section:
        lo, hi = _floats(section["speed"], 2, "movers.speed", path)
        if not 0 <= lo <= hi:
            raise MapError(f"{path}: movers.speed must be [low, high] with 0 <= low <= high, got {section['speed']}")
        out["speed"] = (lo, hi)
    if "motion" in section:
        if section["motion"] not in ("turns", "waypoints"):
            raise MapError(f"{path}: movers.motion must be turns or waypoints, got {section['motion']!r}")
        out["motion"] = section["motion"]
    return out


def _from_ros(data: dict, path: Path) -> NavMap:
    for key in ("resolution", "origin"):
        if key not in data:
            raise MapError(f"{path}: a ROS map YAML needs '{key}'")
    res = float(data["resolution"])
    if not res > 0:
        raise MapError(f"{path}: resolution must be positive, got {data['resolution']}")
    origin = _floats(data["origin"], None, "origin", path)
    if len(origin) not in (2, 3):
        raise MapError(f"{path}: origin must be [x, y, yaw]")
    occ_t, free_t = float(data.get("occupied_thresh", 0.65)), float(data.get("free_thresh", 0.196))
    if not (0.0 <= free_t < occ_t <= 1.0):
        raise MapError(
            f"{path}: thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, "
            f"got free_thresh={free_t}, occupied_thresh={occ_t}"
        )
    negate = int(data.get("negate", 0))
    if negate not in (0, 1):
        raise MapError(f"{path}: negate must be 0 or 1, got {data['negate']!r}")
    image_path = (path.parent / str(data["image"])).resolve()
    if not image_path.is_file():
        raise MapError(f"{path}: image file {image_path} not found")
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise MapError(f"{path}: OpenCV cannot read image {image_path}")
    if image.ndim == 3:  # map_server averages the colour channels (alpha ignored)
        image = image[..., :3].mean(axis=2)
    scale = 65535.0 if image.dtype == np.uint16 else 255.0
    value = image.astype(np.float64) / scale
    occupancy = value if negate else 1.0 - value  # map_server: p = (255 - x) / 255 unless negated
    occupied = occupancy > occ_t
    free = occupancy < free_t
    if not free.any():
        raise MapError(f"{path}: no free pixel (probability < free_thresh={free_t}) in {image_path.name}")
    height, width = occupied.shape
    xmin, ymin = origin[0], origin[1]
    xmax, ymax = xmin + width * res, ymin + height * res
    flipped = np.ascontiguousarray(occupied[::-1]).astype(np.uint8)  # row 0 at ymin
    contours, _ = cv2.findContours(flipped, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    segments = [[xmin, ymin, xmax, ymin], [xmax, ymin, xmax, ymax], [xmax, ymax, xmin, ymax], [xmin, ymax, xmin, ymin]]
    for contour in contours:
        poly = cv2.approxPolyDP(contour, 1.0, closed=True).reshape(-1, 2).astype(np.float64)
        pts = np.column_stack([xmin + (poly[:, 0] + 0.5) * res, ymin + (poly[:, 1] + 0.5) * res])
        if len(pts) == 1:  # a single occupied pixel: a tiny square
            x, y = pts[0]
            h = res / 2
            pts = np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
        for a, b in zip(pts, np.roll(pts, -1, axis=0)):
            if not np.allclose(a, b):
                segments.append([a[0], a[1], b[0], b[1]])
    free_rows = free[::-1]
    # resample the free mask to the sampling resolution so clearances are in metres either way
    nav_map = NavMap(
        name=str(data.get("name", path.stem)),
        bounds=(xmin, ymin, xmax, ymax),
        segments=np.array(segments, dtype=np.float64),
        circles=np.zeros((0, 3)),
        free_mask=np.ascontiguousarray(free_rows),
        mask_resolution=res,
        source=str(path),
    )
    _read_eval_protocol(nav_map, data, path)
    return nav_map


def save_native(nav_map_data: dict, path: Path) -> None:
    """Write a native map description (a dict in the documented format) as YAML."""
    path.write_text(yaml.safe_dump(nav_map_data, sort_keys=False))


def sample_eval_protocol(
    nav_map: NavMap,
    num_goals: int,
    seed: int,
    start_clearance: float = 0.45,
    goal_clearance: float = 0.35,
    min_distance: float = 1.0,
    max_distance: float = math.inf,
) -> tuple[tuple[float, float, float], np.ndarray]:
    """A fixed start (the map's, or one sampled) and `num_goals` seeded goals reachable from it (§5.2), drawn
    uniformly over the reachable free space `min_distance`-`max_distance` from the start (default: the whole
    reachable map, so an evaluation drives through all of it)."""
    rng = np.random.default_rng(seed)
    if nav_map.start is not None:
        start = nav_map.start
    else:
        x, y = nav_map.sample_free(rng, 1, start_clearance)[0]
        start = (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
    reachable = nav_map.reachable_from(start[:2], goal_clearance)
    rows, cols = np.nonzero(reachable)
    gx, gy = nav_map.cell_to_world(rows, cols)
    dist = np.hypot(gx - start[0], gy - start[1])
    keep = (dist >= min_distance) & (dist <= max_distance)
    if not keep.any():
        raise MapError(f"{nav_map.source}: no reachable goal {min_distance}-{max_distance} m from the start {start[:2]}")
    pick = rng.choice(np.flatnonzero(keep), size=num_goals, replace=keep.sum() < num_goals)
    goals = np.column_stack([gx[pick], gy[pick]])
    return start, np.round(goals, 3)

"""Procedurally generated training worlds: a new 10 x 10 m map per episode, drawn from the env's seed.

Select them like a map: `map = "procedural:<family>"` (`procedural` alone is `mixed`). Families:

- `scattered`: 8-16 posts and boxes (radius 0.2-0.5 m, sides 0.3-1.2 m, any angle) anywhere;
- `aisles`: rows of shelves 0.4-0.7 m deep along x or y, aisles 1.0-1.8 m wide, each row broken
  by one or two cross-aisles 0.9-1.5 m wide (a warehouse);
- `rooms`: a 2-3 x 2-3 grid of rooms (wall positions jittered by up to 0.5 m) with a doorway
  0.9-1.4 m wide in every wall between neighbouring rooms, and a small piece of furniture in some;
- `narrow`: two or three partitions across the map, each passable through one gap of
  `narrow_width` to `narrow_width` + 0.4 m only, with a few posts away from the gaps;
- `stubs`: 4-7 thin wall stubs 1.5-4 m long with free ends, most from the outer wall inwards, the
  rest free-standing (some at an angle); two in five end in a short return (an L that makes a
  bay behind the free end), with a few posts and boxes;
- `mixed`: one of the first four above (`scattered`, `aisles`, `rooms`, `narrow`), uniformly, per
  episode (`stubs`, added later, is drawn only when named, so `mixed` draws the worlds it always drew);
- a list joined by `+`, e.g. `procedural:scattered+rooms`: one of the listed families, uniformly
  over the list, per episode; naming a family twice doubles its share
  (`procedural:scattered+scattered+rooms+rooms+aisles+narrow` is a third each of scattered worlds
  and rooms, a sixth each of aisles and narrow passages);
- the training map `train` in such a list (never alone): that draw is `train` itself, so
  `procedural:train+train+train+rooms` mixes new rooms worlds into a quarter of the episodes
  and keeps `train` for the rest.

Every world is a native zenav map (common/maps.py), so the simulator ray-casts and collides
against its exact geometry. Rooms and narrow passages are connected by construction (a doorway in
every internal wall, a gap in every partition); scattered obstacles and aisles may close off a
pocket now and then, so, as on any map, goals are drawn in the start's connected free space.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from zenav.common.lidar import distance_to_obstacles
from zenav.common.maps import NavMap, map_from_dict

PREFIX = "procedural"
FAMILIES = ("scattered", "aisles", "rooms", "narrow", "stubs")
MIXED = "mixed"
MIXED_FAMILIES = ("scattered", "aisles", "rooms", "narrow")
"""What `mixed` draws from: the four families it has always drawn, so its runs stay reproducible."""
FIXED = ("train",)
"""Built-in maps a `+` list may name beside the families: such a draw is that map itself, as it is (so
`procedural:train+train+train+rooms` drives three episodes in four on `train` and one in a new rooms
world). Only the training map: a test or validation map in a training mix would train on it."""
SIZE = 10.0
"""Every procedural world is SIZE x SIZE metres (one SLAM grid shape for the whole batch)."""


def parse(map_name: str) -> str | None:
    """The family (or `+` list of families) of a `procedural[:family]` map name, None for any other map name."""
    text = str(map_name)
    if text == PREFIX:
        return MIXED
    if not text.startswith(PREFIX + ":"):
        return None
    family = text[len(PREFIX) + 1:]
    if "+" in family:
        listed = family.split("+")
        unknown = [name for name in listed if name not in FAMILIES + FIXED]
        if unknown:
            raise ValueError(f"unknown procedural family {unknown[0]!r} in the list {family!r}; a list joins "
                             f"{', '.join(FAMILIES)} (and the fixed map {', '.join(FIXED)}) with '+'")
        if all(name in FIXED for name in listed):
            raise ValueError(f"procedural list {family!r} names no procedural family: use the map itself")
        return family
    if family not in FAMILIES + (MIXED,):
        raise ValueError(f"unknown procedural family {family!r}; choose one of {', '.join(FAMILIES + (MIXED,))} "
                         f"or join families with '+'")
    return family


def generate(family: str, rng: np.random.Generator, narrow_width: float = 0.8) -> NavMap:
    """One world of `family` (mixed, or a `+` list, draws the family first); its name says which family it is."""
    if family == MIXED or "+" in family:  # mixed is the list of MIXED_FAMILIES
        listed = MIXED_FAMILIES if family == MIXED else family.split("+")
        family = listed[int(rng.integers(len(listed)))]
    if family in FIXED:
        return _fixed(family)
    build = {"scattered": _scattered, "aisles": _aisles, "rooms": _rooms, "narrow": _narrow, "stubs": _stubs}[family]
    data: dict[str, Any] = {"zenav_map": 1, "name": f"{PREFIX}:{family}", "bounds": [0.0, 0.0, SIZE, SIZE],
                            "walls": [], "rectangles": [], "circles": []}
    if family == "narrow":
        build(data, rng, narrow_width)
    else:
        build(data, rng)
    return map_from_dict(data, Path(f"{PREFIX}:{family}"))


@functools.lru_cache(maxsize=None)
def _fixed(name: str) -> NavMap:
    """A FIXED built-in map, loaded once per process (NavMap caches its rasters, so every draw shares them)."""
    from zenav.common.maps import load_map

    nav_map = load_map(name)
    if tuple(nav_map.bounds) != (0.0, 0.0, SIZE, SIZE):  # one SLAM grid shape for the whole batch
        raise ValueError(f"{name}: bounds {nav_map.bounds}, but a procedural mix needs {SIZE} x {SIZE} m")
    return nav_map


def _rect(data: dict, cx: float, cy: float, w: float, h: float, angle: float = 0.0) -> None:
    data["rectangles"].append({"center": [float(cx), float(cy)], "size": [float(w), float(h)], "angle": float(angle)})


def _scattered(data: dict, rng: np.random.Generator) -> None:
    for _ in range(int(rng.integers(8, 17))):
        cx, cy = rng.uniform(0.6, SIZE - 0.6, 2)
        if rng.random() < 0.5:
            data["circles"].append({"center": [float(cx), float(cy)], "radius": float(rng.uniform(0.2, 0.5))})
        else:
            _rect(data, cx, cy, rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2), rng.uniform(0, 180))


def _aisles(data: dict, rng: np.random.Generator) -> None:
    depth, aisle = rng.uniform(0.4, 0.7), rng.uniform(1.0, 1.8)
    along_y = rng.random() < 0.5
    pos = rng.uniform(aisle * 0.8, aisle * 1.2)  # first row's near edge
    margin = 0.9
    while pos + depth <= SIZE - 0.9:
        centre = pos + depth / 2
        # the row spans [margin, SIZE - margin], cut by one or two cross-aisles
        cuts = sorted(rng.uniform(margin + 1.0, SIZE - margin - 1.0, int(rng.integers(1, 3))))
        start = margin
        for cut in cuts:
            gap = rng.uniform(0.9, 1.5)
            lo, hi = start, cut - gap / 2
            if hi - lo > 0.3:
                _shelf(data, lo, hi, centre, depth, along_y)
            start = cut + gap / 2
        if SIZE - margin - start > 0.3:
            _shelf(data, start, SIZE - margin, centre, depth, along_y)
        pos += depth + aisle


def _shelf(data: dict, lo: float, hi: float, centre: float, depth: float, along_y: bool) -> None:
    mid, length = (lo + hi) / 2, hi - lo
    if along_y:  # rows parallel to y: the row's position is its x
        _rect(data, centre, mid, depth, length)
    else:
        _rect(data, mid, centre, length, depth)


def _rooms(data: dict, rng: np.random.Generator) -> None:
    nx, ny = int(rng.integers(2, 4)), int(rng.integers(2, 4))
    xs = [0.0] + [SIZE * i / nx + rng.uniform(-0.5, 0.5) for i in range(1, nx)] + [SIZE]
    ys = [0.0] + [SIZE * j / ny + rng.uniform(-0.5, 0.5) for j in range(1, ny)] + [SIZE]
    # vertical walls x = xs[i], one piece per row of rooms, each with a doorway
    for i in range(1, nx):
        for j in range(ny):
            _wall_with_door(data, rng, xs[i], ys[j], ys[j + 1], vertical=True, width=rng.uniform(0.9, 1.4))
    for j in range(1, ny):
        for i in range(nx):
            _wall_with_door(data, rng, ys[j], xs[i], xs[i + 1], vertical=False, width=rng.uniform(0.9, 1.4))
    for i in range(nx):
        for j in range(ny):
            if rng.random() < 0.5:  # a piece of furniture well inside the room, clear of its doorways
                w, h = rng.uniform(0.3, 0.6, 2)
                cx = rng.uniform(xs[i] + 1.0, xs[i + 1] - 1.0) if xs[i + 1] - xs[i] > 2.0 else (xs[i] + xs[i + 1]) / 2
                cy = rng.uniform(ys[j] + 1.0, ys[j + 1] - 1.0) if ys[j + 1] - ys[j] > 2.0 else (ys[j] + ys[j + 1]) / 2
                _rect(data, cx, cy, w, h, rng.uniform(0, 90))


def _wall_with_door(data: dict, rng: np.random.Generator, at: float, lo: float, hi: float, vertical: bool,
                    width: float) -> None:
    """A thin wall from lo to hi at `at` (x if vertical, else y) with one doorway `width` wide."""
    door = rng.uniform(lo + 0.3 + width / 2, hi - 0.3 - width / 2) if hi - lo > width + 0.6 else (lo + hi) / 2
    for a, b in ((lo, door - width / 2), (door + width / 2, hi)):
        if b - a > 1e-6:
            data["walls"].append([at, a, at, b] if vertical else [a, at, b, at])


def _narrow(data: dict, rng: np.random.Generator, narrow_width: float) -> None:
    count = int(rng.integers(2, 4))
    vertical = rng.random() < 0.5
    gaps = []
    for i in range(count):
        at = SIZE * (i + 1) / (count + 1) + rng.uniform(-0.4, 0.4)
        width = rng.uniform(narrow_width, narrow_width + 0.4)
        centre = rng.uniform(0.5 + width / 2, SIZE - 0.5 - width / 2)
        thickness = 0.2  # a partition, so the gap is a short passage, not a slit in a line
        for a, b in ((0.0, centre - width / 2), (centre + width / 2, SIZE)):
            mid, length = (a + b) / 2, b - a
            if length > 1e-6:
                _rect(data, at, mid, thickness, length) if vertical else _rect(data, mid, at, length, thickness)
        gaps.append((at, centre) if vertical else (centre, at))
    gaps_xy = np.array(gaps)
    for _ in range(int(rng.integers(2, 6))):  # posts, at least 1.2 m from every gap
        for _attempt in range(20):
            p = rng.uniform(0.6, SIZE - 0.6, 2)
            if np.hypot(*(gaps_xy - p).T).min() > 1.2:
                data["circles"].append({"center": [float(p[0]), float(p[1])], "radius": float(rng.uniform(0.15, 0.3))})
                break


def _stubs(data: dict, rng: np.random.Generator) -> None:
    """Thin wall stubs with free ends: the skill `validation`'s worst goals ask for (going round a free end
    into the bay behind it, docs/results/solve/failures/), on layouts of their own every episode.

    A stub (with its return) is redrawn, up to 20 times, while it passes within 0.7 m of a stub already
    placed, so stubs neither cross nor leave slits between them the robot cannot drive through (a free
    end may still stop 0.3 m short of the outer wall, a dead end like any other)."""
    placed: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(int(rng.integers(4, 8))):
        for _attempt in range(20):
            pieces = _one_stub(rng)
            if all(_segment_gap(a, b, c, d) >= 0.7 for a, b in pieces for c, d in placed):
                break
        else:
            continue  # no room left for this one
        placed += pieces
        for a, b in pieces:
            data["walls"].append([float(a[0]), float(a[1]), float(b[0]), float(b[1])])
    for _ in range(int(rng.integers(3, 7))):  # a few posts and boxes
        cx, cy = rng.uniform(0.8, SIZE - 0.8, 2)
        if rng.random() < 0.5:
            data["circles"].append({"center": [float(cx), float(cy)], "radius": float(rng.uniform(0.2, 0.4))})
        else:
            _rect(data, cx, cy, rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9), rng.uniform(0, 180))


def _one_stub(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """One stub 1.5-4 m long (two in three from the outer wall inwards, at least 1.5 m from a corner; the
    rest free-standing, one in three of those at any angle), and in two of five a return 0.8-1.8 m long
    at its free end, to either side."""
    length = rng.uniform(1.5, 4.0)
    if rng.random() < 0.65:
        side = int(rng.integers(4))  # bottom, right, top, left: the base on that side, pointing inwards
        along = rng.uniform(1.5, SIZE - 1.5)
        base, direction = [((along, 0.0), (0.0, 1.0)), ((SIZE, along), (-1.0, 0.0)),
                           ((along, SIZE), (0.0, -1.0)), ((0.0, along), (1.0, 0.0))][side]
        base, direction = np.array(base), np.array(direction)
    else:
        angle = rng.uniform(0, np.pi) if rng.random() < 1 / 3 else (np.pi / 2) * int(rng.integers(2))
        direction = np.array([np.cos(angle), np.sin(angle)])
        base = rng.uniform(2.0, SIZE - 2.0, 2) - direction * length / 2
    tip = np.clip(base + direction * length, 0.3, SIZE - 0.3)
    pieces = [(base, tip)]
    if rng.random() < 0.4:
        side = np.array([-direction[1], direction[0]]) * (1 if rng.random() < 0.5 else -1)
        pieces.append((tip, np.clip(tip + side * rng.uniform(0.8, 1.8), 0.3, SIZE - 0.3)))
    return pieces


def _segment_gap(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    """The distance between segments ab and cd: 0 where they cross, else the nearest of an end to the
    other segment (lidar.distance_to_obstacles, the simulator's own point-to-segment distance)."""
    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    if cross(a, b, c) * cross(a, b, d) < 0 and cross(c, d, a) * cross(c, d, b) < 0:
        return 0.0
    no_circles = np.zeros((0, 3))
    return float(min(distance_to_obstacles(np.array([a, b], dtype=float), np.r_[c, d][None].astype(float), no_circles).min(),
                     distance_to_obstacles(np.array([c, d], dtype=float), np.r_[a, b][None].astype(float), no_circles).min()))

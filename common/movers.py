"""Moving obstacles: discs that walk about each robot's world, batched over K robots.

Every robot's world has its own M movers (K x M discs in one array). A mover keeps a constant
speed, drawn per episode from a range, and moves either

- `turns`: in a straight line, turning to a new uniformly random heading at random instants
  (a Poisson process of `turn_rate` turns per second), or
- `waypoints`: straight towards a random free point, drawing the next one when it arrives or
  bounces.

It bounces off walls and obstacles (mirror reflection about the contact normal, pushed back out
of the overlap) and off other movers the same way, so each mover's speed never changes. Movers do
not see the robot: like a person who is not looking, one may walk into it, which is a collision.
Everything random comes from the generator the caller passes (the env's), so an episode's movers
are a function of the env's seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from zenav.common.maps import MapError

SPAWN_GAP = 0.5
"""Free metres between a mover and the robot's start, beyond their two radii, when an episode starts."""


@dataclass(frozen=True)
class MoverSpec:
    count: int = 0
    radius: float = 0.25
    speed: tuple[float, float] = (0.2, 0.5)
    motion: str = "turns"
    turn_rate: float = 0.2


Sampler = Callable[[np.ndarray, np.random.Generator, float], np.ndarray]
"""sample(env_ids (n,), rng, clearance) -> (n, 2) free points with that clearance, one in each listed env's world."""
Nearest = Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]]
"""nearest(points (K, M, 2), within) -> distance (K, M) to each world's static geometry and the unit
normals (K, M, 2) pointing away from it, wherever that distance is below `within`."""


class Movers:
    def __init__(self, num_envs: int, spec: MoverSpec) -> None:
        self.spec = spec
        k, m = num_envs, spec.count
        self.pos = np.zeros((k, m, 2))
        self.vel = np.zeros((k, m, 2))
        self.speed = np.zeros((k, m))
        self.waypoint = np.zeros((k, m, 2))
        self._pending: np.ndarray | None = None  # waypoint movers that bounced: new waypoint next step
        self._earlier = np.tril(np.ones((m, m), dtype=bool), -1)  # [j, i]: mover i is placed before j

    @property
    def count(self) -> int:
        return self.spec.count

    def discs(self) -> np.ndarray:
        """(K, M, 3): x, y, radius of every mover."""
        r = np.full(self.pos.shape[:2] + (1,), self.spec.radius)
        return np.concatenate([self.pos, r], axis=2)

    def reset(self, ids: np.ndarray, rng: np.random.Generator, sample: Sampler, robot_xy: np.ndarray,
              robot_radius: float) -> None:
        """New movers for envs `ids`, in free space, clear of each other and of the robots' starts (n, 2)."""
        spec = self.spec
        n, m = len(ids), spec.count
        if n == 0 or m == 0:
            return
        r = spec.radius
        # every mover of every listed env drawn at once; those too near the robot's start or an
        # earlier mover of their env are drawn again, until none is (mover 0 never waits on another)
        pos = sample(np.repeat(ids, m), rng, r + 0.02).reshape(n, m, 2)
        bad = np.ones((n, m), dtype=bool)
        earlier = self._earlier  # [j, i]: i < j
        for _ in range(200):
            near_robot = np.hypot(*(pos - robot_xy[:, None, :]).transpose(2, 0, 1)) < robot_radius + r + SPAWN_GAP
            gaps = np.hypot(*(pos[:, :, None, :] - pos[:, None, :, :]).transpose(3, 0, 1, 2))  # (n, M, M)
            overlap = ((gaps < 2 * r + 0.05) & earlier).any(axis=2)
            bad = near_robot | overlap
            if not bad.any():
                break
            env, mover = np.nonzero(bad)
            pos[env, mover] = sample(ids[env], rng, r + 0.02)
        else:
            raise MapError(f"cannot place {m} movers of radius {r} m clear of each other and of the robot's start")
        self.pos[ids] = pos
        self.speed[ids] = rng.uniform(spec.speed[0], spec.speed[1], (n, m))
        heading = rng.uniform(-np.pi, np.pi, (n, m))
        self.vel[ids] = self.speed[ids, :, None] * np.stack([np.cos(heading), np.sin(heading)], axis=2)
        if spec.motion == "waypoints":
            self.waypoint[ids] = sample(np.repeat(ids, m), rng, r + 0.02).reshape(n, m, 2)
            self._aim(ids)

    def _aim(self, ids: np.ndarray | slice) -> None:
        delta = self.waypoint[ids] - self.pos[ids]
        dist = np.maximum(np.hypot(delta[..., 0], delta[..., 1]), 1e-9)
        self.vel[ids] = delta / dist[..., None] * self.speed[ids, :, None]

    def step(self, dt: float, rng: np.random.Generator, sample: Sampler, nearest: Nearest) -> None:
        """Advance every mover by dt: turn or re-aim, move, then bounce off the world and each other."""
        spec = self.spec
        k, m = self.pos.shape[:2]
        if m == 0:
            return
        r = spec.radius
        if spec.motion == "turns":
            if spec.turn_rate > 0:
                turn = rng.random((k, m)) < -np.expm1(-spec.turn_rate * dt)
                if turn.any():
                    heading = rng.uniform(-np.pi, np.pi, int(turn.sum()))
                    self.vel[turn] = self.speed[turn][:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        else:
            arrived = np.hypot(*(self.waypoint - self.pos).transpose(2, 0, 1)) <= self.speed * dt + 1e-9
            self._new_waypoints(arrived, rng, sample)
            self._aim(slice(None))
        self.pos += self.vel * dt
        # each other: against the nearest other mover of the same world
        if m > 1:
            diff = self.pos[:, :, None, :] - self.pos[:, None, :, :]  # (K, M, M, 2): from j to i
            gap = np.hypot(diff[..., 0], diff[..., 1])
            gap[:, np.arange(m), np.arange(m)] = np.inf
            if (gap < 2 * r).any():  # rare: the bookkeeping below only when two touch somewhere
                j = np.argmin(gap, axis=2)
                nearest_gap = np.take_along_axis(gap, j[..., None], 2)[..., 0]
                touch = nearest_gap < 2 * r
                away = np.take_along_axis(diff, j[..., None, None].repeat(2, axis=3), 2)[:, :, 0, :]
                unit = away / np.maximum(nearest_gap, 1e-9)[..., None]
                self.pos += np.where(touch, (2 * r - nearest_gap) / 2, 0.0)[..., None] * unit
                self._reflect(touch, unit)
        # walls and static obstacles last: a mover pushed by another never ends inside a wall
        dist, normal = nearest(self.pos, r)
        contact = dist < r
        if contact.any():
            self.pos += np.where(contact, r - dist, 0.0)[..., None] * normal
            self._reflect(contact, normal)
        if spec.motion == "waypoints":
            self._aim(slice(None))

    def _reflect(self, where: np.ndarray, normal: np.ndarray) -> None:
        """Mirror the velocity about `normal` (pointing away from what was hit) where it points into it."""
        along = np.sum(self.vel * normal, axis=2)
        into = where & (along < 0)
        if not into.any():
            return
        self.vel -= np.where(into, 2 * along, 0.0)[..., None] * normal
        if self.spec.motion == "waypoints":  # heading on would push back into it: pick somewhere else
            self.waypoint[into] = self.pos[into] + self.vel[into] * 2.0  # for this step's re-aim only
            self._pending = into

    def _new_waypoints(self, which: np.ndarray, rng: np.random.Generator, sample: Sampler) -> None:
        if self._pending is not None:
            which = which | self._pending
            self._pending = None
        if which.any():
            env, mover = np.nonzero(which)
            self.waypoint[env, mover] = sample(env, rng, self.spec.radius + 0.02)

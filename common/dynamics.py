"""Velocity dynamics: acceleration and deceleration limits between the commanded and the executed velocity.

A real differential-drive base does not jump to the commanded velocity: its motor controller
ramps towards it at a bounded rate (the Pioneer 3-DX's ARCOS firmware, for one, runs a
trapezoidal velocity profile with separate translational and rotational acceleration and
deceleration limits). `ramp` applies such a profile to a batch of velocities over one control
period: while the speed shrinks towards zero it changes at the deceleration limit, while it grows
away from zero at the acceleration limit, and it stops changing once it reaches the command.
A full reverse (+w to -w) therefore first brakes to zero at the deceleration limit and then
speeds up at the acceleration limit: |w| / decel + |w| / accel seconds.

`ramp` also returns the exact time average of the piecewise-linear velocity profile over the
period, which the simulator integrates the pose with (the heading change is then exact; the
position is the unicycle arc of the mean velocities, an approximation only while a ramp and a
turn overlap within one 0.1 s step).
"""

from __future__ import annotations

import numpy as np


def ramp(u0: np.ndarray, target: np.ndarray, accel: float | np.ndarray, decel: float | np.ndarray,
         dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities after `dt` (and their mean over it) starting at `u0` and driving towards `target`.

    Vectorised over any shape; `accel` and `decel` are positive rates in units per second, scalars
    or arrays that broadcast against `u0` (the simulator ramps v and w in one call, one row each).
    Returns (u_end, u_mean).
    """
    if not (np.all(np.asarray(accel) > 0) and np.all(np.asarray(decel) > 0) and dt > 0):
        raise ValueError(f"ramp needs positive accel, decel and dt, got {accel}, {decel}, {dt}")
    u0 = np.asarray(u0, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    delta = target - u0
    # phase 1, braking: the command lies on the zero side of u0 (same side, nearer zero, or across it)
    slowing = (u0 != 0) & (np.sign(delta) == -np.sign(u0))
    crossing = slowing & (target * u0 < 0)
    goal1 = np.where(crossing, 0.0, target)  # brake to zero first if the command is across it
    t1 = np.where(slowing, np.abs(goal1 - u0) / decel, 0.0)
    reached1 = t1 <= dt
    t1c = np.minimum(t1, dt)
    u1 = np.where(~slowing, u0, np.where(reached1, goal1, u0 - np.sign(u0) * decel * dt))
    area = 0.5 * (u0 + u1) * t1c
    rest = dt - t1c
    # phase 2, speeding up away from zero towards the command for the time left
    delta2 = target - u1
    t2 = np.abs(delta2) / accel
    reached2 = t2 <= rest
    t2c = np.minimum(t2, rest)
    u2 = np.where(reached2, target, u1 + np.sign(delta2) * accel * rest)
    area = area + 0.5 * (u1 + u2) * t2c + u2 * (rest - t2c)  # then constant at the command
    return u2, area / dt

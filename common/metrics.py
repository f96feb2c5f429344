"""Per-episode evaluation metrics (paper §4.2, eq. 17-22) and their summary over a set of episodes.

Everything here is plain numpy on one episode's arrays; the evaluation runner calls
`episode_metrics` once per episode and `summarise` once per (config, map), and the report
(`deploy/experiment/report.py`) recomputes the same summaries from `episodes.json`.

Definitions (the paper gives the continuous forms; these are the discrete ones used):

- traversal time (eq. 17): `T = steps * dt` in seconds of simulated time.
- path length (eq. 18): the sum of the straight segments between consecutive recorded poses,
  `sum_k hypot(x[k+1] - x[k], y[k+1] - y[k])`, in metres. For a curved step this is the chord,
  not the arc: the relative shortfall is about `(w dt)^2 / 24`, under 0.11 % at w = pi/2 rad/s,
  dt = 0.1 s.
- average jerk (eq. 19-20): see `avg_jerk`. Linear jerk is computed on the executed linear
  velocity v (m/s) and angular jerk on the executed angular velocity w (rad/s), so the values are
  mean squared jerks in (m/s^3)^2 and (rad/s^3)^2.
- success rate (eq. 22): successes / episodes, with a Wilson score interval (`wilson_interval`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from zenav.common.types import OUTCOMES

SUMMARY_METRICS = ("ang_jerk", "lin_jerk", "path_length", "steps", "time", "return")
"""Per-episode fields that `summarise` reduces to mean / median / IQR over the successful episodes."""


def traversal_time(steps: int, dt: float) -> float:
    """Eq. 17: simulated seconds from the first command to the end of the episode, `steps * dt`."""
    if steps < 0 or dt <= 0:
        raise ValueError(f"traversal_time needs steps >= 0 and dt > 0, got steps={steps}, dt={dt}")
    return float(steps) * float(dt)


def path_length(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float:
    """Eq. 18 discretised: the summed lengths of the segments joining consecutive poses (metres).

    Fewer than two poses give 0.0.
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    if xs.shape != ys.shape or xs.ndim != 1:
        raise ValueError(f"path_length needs two 1-D arrays of equal length, got {xs.shape} and {ys.shape}")
    if xs.size < 2:
        return 0.0
    return float(np.hypot(np.diff(xs), np.diff(ys)).sum())


def avg_jerk(signal: Sequence[float] | np.ndarray, dt: float) -> float:
    """Eq. 19-20 discretised: the time-average of the squared jerk of an executed velocity command.

    `signal` is the executed command sequence u_1..u_N of one episode (v in m/s, or w in rad/s),
    one value per step, so jerk is its second time derivative. The robot is at rest before the
    first command, u_0 = 0, so the start-up from rest counts once. With u = [0, u_1, ..., u_N]:

        j_k = (u_{k+1} - 2 u_k + u_{k-1}) / dt^2          for k = 1 .. N-1
        avg_jerk = (1 / (N dt)) * sum_k j_k^2 * dt = (1 / N) * sum_{k=1}^{N-1} j_k^2

    i.e. eq. 19's (1/T_tot) * integral of jerk^2 over T_tot = N dt, with the integral taken as a
    Riemann sum over the N-1 instants where a central second difference exists (the last command
    has no successor, so the instant after it contributes nothing).

    Examples: a constant command c for N steps gives exactly c^2 / (N dt^4) (only j_1 = -c/dt^2
    is non-zero); zero commands give 0. Episodes shorter than 3 steps: N = 2 gives
    (u_2 - 2 u_1)^2 / (2 dt^4); N = 1 and N = 0 have no second difference at all and give 0.0
    (such episodes are nearly always collisions, which the common-success statistics exclude).
    """
    if dt <= 0:
        raise ValueError(f"avg_jerk needs dt > 0, got {dt}")
    commands = np.asarray(signal, dtype=np.float64)
    if commands.ndim != 1:
        raise ValueError(f"avg_jerk needs a 1-D command sequence, got shape {commands.shape}")
    steps = commands.size
    if steps < 2:
        return 0.0
    at_rest_first = np.concatenate(([0.0], commands))  # u_0 = 0: the robot starts at rest
    jerk = np.diff(at_rest_first, n=2) / dt**2  # j_1 .. j_{N-1}
    return float(np.sum(jerk**2) / steps)


def episode_metrics(
    trajectory: Mapping[str, Sequence[float]],
    dt: float,
    outcome: str,
    rewards: Sequence[float] | np.ndarray | None = None,
    reward_terms: Mapping[str, float | Sequence[float]] | None = None,
    goal: Sequence[float] | None = None,
    start: Sequence[float] | None = None,
) -> dict[str, Any]:
    """One `episodes.json` record from an episode's trajectory.

    `trajectory` has "x", "y", "theta" (N+1 poses, the start pose first) and "v", "w" (the N
    executed commands). `rewards` are the N per-step rewards (their sum is "return"; omitted, the
    return is the sum of `reward_terms`). `reward_terms` maps a term name to its per-step values or
    to an already summed float. `start` defaults to the first pose. Raises ValueError on arrays of
    inconsistent length or an unknown outcome.
    """
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {OUTCOMES}, got {outcome!r}")
    missing = [key for key in ("x", "y", "theta", "v", "w") if key not in trajectory]
    if missing:
        raise ValueError(f"trajectory lacks {', '.join(missing)}")
    poses = {key: np.asarray(trajectory[key], dtype=np.float64) for key in ("x", "y", "theta")}
    commands = {key: np.asarray(trajectory[key], dtype=np.float64) for key in ("v", "w")}
    steps = int(commands["v"].size)
    for key, values in poses.items():
        if values.size != steps + 1:
            raise ValueError(f"trajectory[{key!r}] has {values.size} poses, expected steps + 1 = {steps + 1}")
    if commands["w"].size != steps:
        raise ValueError(f"trajectory['w'] has {commands['w'].size} commands, trajectory['v'] has {steps}")

    terms = {name: float(np.sum(values)) for name, values in (reward_terms or {}).items()}
    if rewards is not None:
        per_step = np.asarray(rewards, dtype=np.float64)
        if per_step.size != steps:
            raise ValueError(f"rewards has {per_step.size} values, expected one per step ({steps})")
        episode_return = float(per_step.sum())
    else:
        episode_return = float(sum(terms.values()))

    if start is None:
        start = (poses["x"][0], poses["y"][0], poses["theta"][0])
    return {
        "goal": None if goal is None else [float(g) for g in goal],
        "start": [float(s) for s in start],
        "outcome": outcome,
        "steps": steps,
        "time": traversal_time(steps, dt),
        "path_length": path_length(poses["x"], poses["y"]),
        "lin_jerk": avg_jerk(commands["v"], dt),
        "ang_jerk": avg_jerk(commands["w"], dt),
        "return": episode_return,
        "reward_terms": terms,
        "trajectory": {key: values.tolist() for key, values in {**poses, **commands}.items()},
        "dt": float(dt),
    }


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion successes/n (as fractions in [0, 1]).

    Better than the normal approximation near 0 and 1, where these success rates live
    (64/64 gives about [0.943, 1.0] at 95 %, not a zero-width interval). n = 0 gives (0.0, 1.0).
    """
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got {successes}/{n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n == 0:
        return 0.0, 1.0
    from scipy import stats  # here, not at the top: importing the metrics costs no scipy load (~0.85 s)

    z = float(stats.norm.ppf(0.5 + confidence / 2))
    p_hat = successes / n
    denominator = 1 + z**2 / n
    centre = (p_hat + z**2 / (2 * n)) / denominator
    half_width = z * math.sqrt(p_hat * (1 - p_hat) / n + z**2 / (4 * n**2)) / denominator
    return max(0.0, centre - half_width), min(1.0, centre + half_width)


def describe(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """Mean, median, quartiles (numpy's linear interpolation), IQR = Q3 - Q1, sample std and n.

    An empty input gives n = 0 and None for every statistic (never NaN, so JSON stays valid).
    """
    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        return {"n": 0, "mean": None, "median": None, "q1": None, "q3": None, "iqr": None, "std": None}
    q1, median, q3 = np.percentile(data, [25, 50, 75])
    return {
        "n": int(data.size),
        "mean": float(data.mean()),
        "median": float(median),
        "q1": float(q1),
        "q3": float(q3),
        "iqr": float(q3 - q1),
        "std": float(data.std(ddof=1)) if data.size > 1 else 0.0,
    }


def outcome_counts(episodes: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """How many episodes ended with each outcome of OUTCOMES; ValueError for any other outcome."""
    counts = {outcome: 0 for outcome in OUTCOMES}
    for episode in episodes:
        outcome = episode["outcome"]
        if outcome not in counts:
            raise ValueError(f"unknown outcome {outcome!r}; expected one of {OUTCOMES}")
        counts[outcome] += 1
    return counts


def summarise(episodes: Sequence[Mapping[str, Any]], confidence: float = 0.95) -> dict[str, Any]:
    """Counts and rates of each outcome, the success rate's Wilson interval, and `describe` of
    every metric in SUMMARY_METRICS over the successful episodes ("metrics"), plus the mean
    return over all episodes ("mean_return_all", None when there are none).
    """
    n = len(episodes)
    counts = outcome_counts(episodes)
    rates = {outcome: (count / n if n else None) for outcome, count in counts.items()}
    low, high = wilson_interval(counts["success"], n, confidence)
    successes = [episode for episode in episodes if episode["outcome"] == "success"]
    return {
        "episodes": n,
        "counts": counts,
        "rates": rates,
        "success_rate": rates["success"],
        "success_ci": [low, high],
        "confidence": confidence,
        "metrics": {name: describe([float(ep[name]) for ep in successes]) for name in SUMMARY_METRICS},
        "mean_return_all": float(np.mean([float(ep["return"]) for ep in episodes])) if n else None,
    }

"""The three reward functions of the paper (eq. 3-9, Table 2), vectorised over a batch of robots.

Every function returns the reward and its terms; the terms always sum to the reward, and on a
terminal step (goal or collision) the shaping terms are zero and `r_goal` or `r_collision`
carries the whole reward (eq. 3 replaces the sum by the constant). Choices where the paper is
silent, kept here in one place:

- sparse and slam use the dense reward's constants, r_g = 200 and r_c = -100 (Table 2 names
  r_g and r_c without values), so the three rewards differ only in their shaping;
- goal and collision on the same step count as reaching the goal (eq. 3 tests D_t < eta_D first);
- r_vel is v - |w| in sparse/slam (Table 2) and (v - |w|) / 2 in dense (eq. 4), v in m/s, w in rad/s;
- r_safety = -(1 - l) / 2 for l < 1 m (eq. 5: the text calls it a penalty and halves it);
- G_t (eq. 6) is normalised by `cells_per_step`, the cells a full-speed straight step uncovers in
  open space (v_max dt x 2 range_max / resolution^2), so G_t ~ 1 while exploring at full speed;
  r_map = G_t / max(d, map_min_distance) (eq. 7): the floor (eta_D by default) keeps it bounded
  as d -> 0, and r_slam = G_t (the SLAM reward's exploration term, [26]);
- r_dist = 10 (d_old - d) / total_distance (eq. 8), total_distance = the start-to-goal distance;
- r_smooth = -|10 (w - w_prev)| / 4 (eq. 9), w_prev = 0 on the first step (the robot starts at rest).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

REWARD_NAMES = ("sparse", "slam", "dense")
REWARD_TERMS = {
    "sparse": ("r_goal", "r_collision", "r_vel"),
    "slam": ("r_goal", "r_collision", "r_vel", "r_slam"),
    "dense": ("r_goal", "r_collision", "r_vel", "r_safety", "r_map", "r_dist", "r_smooth"),
}


@dataclass
class RewardConfig:
    goal_reward: float = 200.0
    """r_g, paid when D_t < eta_D (eq. 3)."""
    collision_reward: float = -100.0
    """r_c, paid on collision (eq. 3)."""
    safety_distance: float = 1.0
    """Closest laser reading below which r_safety penalises, metres (eq. 5)."""
    safety_scale: float = 0.5
    """r_safety is halved (eq. 5 text)."""
    dist_gain: float = 10.0
    """Gain of the progress term (eq. 8)."""
    smooth_gain: float = 2.5
    """|10 (w - w_prev)| / 4 (eq. 9)."""
    map_min_distance: float = 0.3
    """Floor on d in r_map = G_t / d, metres (eta_D), so r_map stays bounded near the goal."""
    slam_gain: float = 1.0
    """Weight of r_slam (normalised newly known cells) in the SLAM reward."""


class RewardInputs(NamedTuple):
    v: np.ndarray  # executed linear velocity, m/s
    w: np.ndarray  # executed angular velocity, rad/s
    w_prev: np.ndarray  # previous step's angular velocity (0 on the first step)
    min_laser: np.ndarray  # closest lidar reading l, m
    distance: np.ndarray  # d: distance to goal now, m
    prev_distance: np.ndarray  # dist_old
    total_distance: np.ndarray  # start-to-goal distance of the episode
    new_cells: np.ndarray  # G_t normalised (see module docstring)
    reached: np.ndarray  # bool
    collided: np.ndarray  # bool


def compute_rewards(kind: str, cfg: RewardConfig, x: RewardInputs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    if kind not in REWARD_TERMS:
        raise ValueError(f"unknown reward {kind!r}; choose one of {', '.join(REWARD_NAMES)}")
    reached = np.asarray(x.reached, dtype=bool)
    collided = np.asarray(x.collided, dtype=bool) & ~reached  # eq. 3: the goal case comes first
    running = ~(reached | collided)
    turn_penalised = x.v - np.abs(x.w)
    terms: dict[str, np.ndarray] = {
        "r_goal": np.where(reached, cfg.goal_reward, 0.0),
        "r_collision": np.where(collided, cfg.collision_reward, 0.0),
    }
    if kind in ("sparse", "slam"):
        terms["r_vel"] = turn_penalised  # Table 2: v - w
        if kind == "slam":
            terms["r_slam"] = cfg.slam_gain * x.new_cells
    else:
        terms["r_vel"] = turn_penalised / 2.0  # eq. 4
        short = np.clip(cfg.safety_distance - x.min_laser, 0.0, None)
        terms["r_safety"] = -cfg.safety_scale * short  # eq. 5
        terms["r_map"] = x.new_cells / np.maximum(x.distance, cfg.map_min_distance)  # eq. 7
        terms["r_dist"] = cfg.dist_gain * (x.prev_distance - x.distance) / np.maximum(x.total_distance, 1e-6)  # eq. 8
        terms["r_smooth"] = -cfg.smooth_gain * np.abs(x.w - x.w_prev)  # eq. 9
    for name in REWARD_TERMS[kind][2:]:
        terms[name] = np.where(running, terms[name], 0.0)
    reward = sum(terms[name] for name in REWARD_TERMS[kind])
    return np.asarray(reward, dtype=np.float64), {k: np.asarray(v, dtype=np.float64) for k, v in terms.items()}

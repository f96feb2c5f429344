"""The task's left-right mirror symmetry, for replay augmentation (`AlgoConfig.mirror`).

Reflect a world in the robot's heading axis and every transition in it has a twin in the
mirror-image world, exact but for the map grid's rounding (below):

- the lidar's beams lie symmetrically about the heading (`numpy.linspace(-fov/2, fov/2, B)`), and
  sector k holds beams [k m, (k + 1) m), so the twin's sector k is this sector num_sectors - 1 - k:
  the sector minima reverse;
- the goal's bearing and the angular velocity change sign; the goal distance and v do not;
- the action (v, w) becomes (v, -w);
- the reward is the same: every term reads v, |w|, |w - w_prev|, the closest laser reading, goal
  distances or the cells newly seen, each unchanged by a reflection (`common/rewards.py`); so are
  the termination and the discount. One part holds only to the map grid's rounding: the cells newly
  seen (the dense reward's map term, the SLAM reward) are counted on a grid whose cells the mirror
  does not map onto cells exactly (coordinates truncated to cells, polygon fill's edge rule), so the
  twin's count can differ by a few cells; `tests/test_symmetry.py` bounds it on a whole episode.

Mirrored rows are therefore transitions of worlds the robot has not seen, which is what it must
generalise to anyway (Lin et al. 2020, "Invariant Transform Experience Replay", use the same kind
of kinematic symmetry in replay). The symmetry holds only while nothing breaks it: a lidar mounted
at an angle (`lidar_angle_offset_deg` != 0) does, so a run refuses the two together
(`check_mirror_symmetric`).

Layout of an observation row (`NavBatch.observations`): num_sectors sector minima, then distance,
bearing, v, w. Of an action row: v, w.
"""

from __future__ import annotations

from typing import Any

import numpy as np

TAIL = 4
"""Columns after the sector minima: distance, bearing, v, w."""
_BEARING, _W = 1, 3  # their offsets within the tail
_ACTION_W = 1


def mirror_observations(obs: np.ndarray) -> np.ndarray:
    """The twin of each observation row (N, num_sectors + 4): sectors reversed, bearing and w negated."""
    obs = np.asarray(obs)
    sectors = obs.shape[-1] - TAIL
    if obs.ndim != 2 or sectors < 1:
        raise ValueError(f"need observation rows (N, num_sectors + {TAIL}), got shape {obs.shape}")
    out = np.empty_like(obs)
    out[:, :sectors] = obs[:, sectors - 1 :: -1]
    out[:, sectors:] = obs[:, sectors:]
    out[:, sectors + _BEARING] *= -1
    out[:, sectors + _W] *= -1
    return out


def mirror_actions(actions: np.ndarray) -> np.ndarray:
    """The twin of each action row (N, 2): (v, w) -> (v, -w)."""
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] != 2:
        raise ValueError(f"need action rows (N, 2) of (v, w), got shape {actions.shape}")
    out = actions.copy()
    out[:, _ACTION_W] *= -1
    return out


def mirror_alternate_rows(sample: Any) -> Any:
    """A replay sample (`ReplaySample`) with every second row (1, 3, 5, ...) replaced by its twin.

    The rows of a sample are drawn independently, so mirroring fixed positions mirrors each drawn row
    with probability 1/2, with no random draw of its own (a resumed run mirrors exactly as before).
    Rewards, terminations, discounts, importance weights and replay indices stay as they are: the
    twin has the same reward and ending, and its TD error is written back to the row it came from.
    """
    obs, next_obs, actions = sample.obs.copy(), sample.next_obs.copy(), sample.actions.copy()
    odd = slice(1, None, 2)
    obs[odd] = mirror_observations(obs[odd])
    next_obs[odd] = mirror_observations(next_obs[odd])
    actions[odd] = mirror_actions(actions[odd])
    return sample._replace(obs=obs, next_obs=next_obs, actions=actions)


def check_mirror_symmetric(env: Any, obs_dim: int, act_dim: int) -> None:
    """ValueError unless mirrored rows are transitions of the env `env` (an EnvConfig) really makes."""
    problems = []
    if float(env.lidar_angle_offset_deg) != 0.0:
        problems.append(f"the lidar is mounted at {env.lidar_angle_offset_deg} degrees, so its beams are not "
                        "symmetric about the heading")
    if obs_dim != int(env.num_sectors) + TAIL or act_dim != 2:
        problems.append(f"observations of {obs_dim} columns and actions of {act_dim} are not the layout "
                        f"num_sectors ({env.num_sectors}) + {TAIL} and (v, w)")
    if problems:
        raise ValueError("mirror = true needs a left-right symmetric task: " + "; ".join(problems))

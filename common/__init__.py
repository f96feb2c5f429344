"""zenav common: what actors and the learner share (simulator, maps, SLAM grid, rewards, env, codec...).

Importing `common` registers the Gymnasium id `zenav/Nav-v0`.
"""

from common.env import ENV_ID, NavEnv, NavVectorEnv, register_envs

register_envs()

__all__ = ["ENV_ID", "NavEnv", "NavVectorEnv", "register_envs"]

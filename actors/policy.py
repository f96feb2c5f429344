"""The actor-side policy: an actor network rebuilt from a `WeightsMessage`, acting on K observations.

`Policy.from_weights(msg)` builds the network that `msg.meta` describes (algo, hidden sizes,
obs/act dims, exploration noise) and loads `msg.state`; `load(msg)` swaps in newer weights
(rebuilding only if the architecture changed). `act(obs, mode, rng)`:

- SAC explores by sampling its squashed Gaussian and acts greedily with tanh(mean);
- TD3 and DDPG act with their deterministic actor and, when exploring, add Gaussian noise of
  std `exploration_noise`, clipping the result to [-1, 1].

Every message is checked against the actor's own `PolicyLimits` before anything is allocated
(`check`): the algorithm, obs/act dims equal to the actor's env, at most `max_layers` hidden
layers of at most `max_width` units, at most `max_params` parameters in all, and every tensor
of `msg.state` with exactly the name, shape and dtype that meta implies, and the n-step settings
(`return_settings`) in range. A refused message raises ValueError and leaves the loaded network
as it was (docs/THREATS.md).

All exploration noise comes from the numpy Generator passed in, so an actor's randomness is one
seeded stream. Inference runs on CPU under torch.inference_mode(); this module never calls
torch.set_num_threads (the actor process decides that).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from zenav.common.networks import GaussianActor, build_actor
from zenav.common.types import WeightsMessage

MODES = ("explore", "greedy")
ALGOS = ("sac", "td3", "ddpg")


@dataclass(frozen=True)
class PolicyLimits:
    """What an actor accepts from a weights message (the paper's actor, 25 -> 800 -> 600 -> 2 x 2,
    has about 0.5 M parameters)."""

    obs_dim: int | None = None
    """The observation width the actor's env produces (None: any; an actor always names its own)."""
    act_dim: int | None = None
    max_layers: int = 8
    max_width: int = 4096
    max_params: int = 4_000_000
    max_exploration_noise: float = 10.0
    max_n_step: int = 100
    """Longest n-step return an actor computes (zenav.learner.config.MAX_N_STEP)."""


def actor_params(algo: str, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> int:
    """Parameters of the actor network `build_actor` would make, counted without building it."""
    count, width_in = 0, obs_dim
    for width in hidden:
        count += width_in * width + width
        width_in = width
    heads = 2 if algo == "sac" else 1  # SAC: mean and log-std heads
    return count + heads * (width_in * act_dim + act_dim)


class Policy:
    """A CPU copy of the learner's actor network, versioned by the weights it was loaded from."""

    def __init__(self, algo: str, obs_dim: int, act_dim: int, hidden: tuple[int, ...], exploration_noise: float) -> None:
        self.algo = algo
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.hidden = tuple(hidden)
        self.exploration_noise = float(exploration_noise)
        self.version = -1
        self.network = build_actor(algo, obs_dim, act_dim, self.hidden)
        self.network.requires_grad_(False)
        self.network.eval()

    @staticmethod
    def _architecture(meta: dict[str, Any]) -> tuple[str, int, int, tuple[int, ...]]:
        try:
            return str(meta["algo"]), int(meta["obs_dim"]), int(meta["act_dim"]), tuple(int(w) for w in meta["hidden"])
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise ValueError(f"weights meta must give algo, obs_dim, act_dim and hidden; got {str(meta)[:200]}") from err

    @classmethod
    def check(cls, msg: WeightsMessage, limits: PolicyLimits | None = None) -> tuple[str, int, int, tuple[int, ...]]:
        """The architecture of `msg` if it is within `limits` and its state fits it; ValueError otherwise.

        Nothing of the message's size is allocated: the parameter count is arithmetic and the
        expected shapes come from a network on torch's meta device (no storage)."""
        limits = limits or PolicyLimits()
        algo, obs_dim, act_dim, hidden = cls._architecture(msg.meta)
        if algo not in ALGOS:
            raise ValueError(f"weights meta names algo {algo!r}; this actor runs {', '.join(ALGOS)}")
        if not 1 <= obs_dim <= limits.max_width or not 1 <= act_dim <= limits.max_width:
            raise ValueError(f"weights meta obs_dim/act_dim {obs_dim}/{act_dim} outside 1 to {limits.max_width}")
        if (limits.obs_dim, limits.act_dim) != (None, None) and (obs_dim, act_dim) != (limits.obs_dim, limits.act_dim):
            raise ValueError(f"weights meta obs_dim/act_dim {obs_dim}/{act_dim} do not fit this actor's env "
                             f"({limits.obs_dim}/{limits.act_dim})")
        if not hidden or len(hidden) > limits.max_layers or not all(1 <= w <= limits.max_width for w in hidden):
            raise ValueError(f"weights meta hidden {list(hidden)[:16]} outside this actor's limits "
                             f"(1 to {limits.max_layers} layers of 1 to {limits.max_width} units)")
        params = actor_params(algo, obs_dim, act_dim, hidden)
        if params > limits.max_params:
            raise ValueError(f"weights meta hidden {list(hidden)} means {params} parameters, this actor takes at most {limits.max_params}")
        noise = msg.meta.get("exploration_noise", 0.1)
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0 <= noise <= limits.max_exploration_noise:
            raise ValueError(f"weights meta exploration_noise {noise!r} outside [0, {limits.max_exploration_noise}]")
        return_settings(msg.meta, limits)
        with torch.device("meta"):
            expected = {name: tuple(t.shape) for name, t in build_actor(algo, obs_dim, act_dim, hidden).state_dict().items()}
        state = msg.state
        if not isinstance(state, dict) or set(state) != set(expected):
            names = sorted(state)[:8] if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"weights version {msg.version} do not fit a {algo} actor {list(hidden)}: tensors {names}, "
                             f"expected {sorted(expected)}")
        for name, shape in expected.items():
            array = state[name]
            if not isinstance(array, np.ndarray) or array.dtype != np.float32 or tuple(array.shape) != shape:
                got = (getattr(array, "dtype", type(array).__name__), getattr(array, "shape", None))
                raise ValueError(f"weights version {msg.version} do not fit a {algo} actor {list(hidden)}: "
                                 f"{name} is {got}, expected float32 {shape}")
            if not np.isfinite(array).all():
                raise ValueError(f"weights version {msg.version}: {name} holds NaN or inf")
        return algo, obs_dim, act_dim, hidden

    @classmethod
    def from_weights(cls, msg: WeightsMessage, limits: PolicyLimits | None = None) -> Policy:
        """A policy with the architecture named in `msg.meta` and the weights in `msg.state` (checked first)."""
        algo, obs_dim, act_dim, hidden = cls.check(msg, limits)
        policy = cls(algo, obs_dim, act_dim, hidden, float(msg.meta.get("exploration_noise", 0.1)))
        policy.load(msg, limits)
        return policy

    def load(self, msg: WeightsMessage, limits: PolicyLimits | None = None) -> None:
        """Swap in newer weights; a message for another architecture rebuilds the network.

        The message is checked first (`check`); a refused one raises ValueError and the policy
        keeps its network, weights and version."""
        algo, obs_dim, act_dim, hidden = self.check(msg, limits)
        network = self.network
        if (algo, obs_dim, act_dim, hidden) != (self.algo, self.obs_dim, self.act_dim, self.hidden):
            network = build_actor(algo, obs_dim, act_dim, hidden)
            network.requires_grad_(False)
            network.eval()
        state = {name: torch.from_numpy(np.asarray(array, dtype=np.float32)) for name, array in msg.state.items()}
        try:
            network.load_state_dict(state)
        except RuntimeError as err:
            raise ValueError(f"weights version {msg.version} do not fit a {algo} actor {hidden}: {err}") from err
        self.network = network
        self.algo, self.obs_dim, self.act_dim, self.hidden = algo, obs_dim, act_dim, hidden
        self.exploration_noise = float(msg.meta.get("exploration_noise", self.exploration_noise))
        self.version = int(msg.version)

    def act(self, obs: np.ndarray, mode: str, rng: np.random.Generator) -> np.ndarray:
        """Actions (K, act_dim) float32 in [-1, 1] for observations (K, obs_dim)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
        obs_tensor = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, self.obs_dim))
        with torch.inference_mode():
            if isinstance(self.network, GaussianActor):
                mean_tensor, log_std_tensor = self.network(obs_tensor)
                mean = mean_tensor.numpy()
                if mode == "greedy":
                    return np.tanh(mean).astype(np.float32)
                noise = rng.standard_normal(mean.shape, dtype=np.float32)
                return np.tanh(mean + np.exp(log_std_tensor.numpy()) * noise).astype(np.float32)
            actions = self.network(obs_tensor).numpy()
        if mode == "greedy":
            return actions.astype(np.float32)
        noise = rng.standard_normal(actions.shape, dtype=np.float32) * np.float32(self.exploration_noise)
        return np.clip(actions + noise, -1.0, 1.0).astype(np.float32)

    def uniform(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """`count` uniform random actions in [-1, 1] (the warm-up before learning starts)."""
        return uniform_actions(count, self.act_dim, rng)


def return_settings(meta: dict[str, Any], limits: PolicyLimits | None = None) -> tuple[int, float]:
    """(n_step, gamma) of the returns the learner wants (meta "n_step", "gamma"); a learner from before n-step
    returns sends neither: (1, 1.0), one-step rows, whose gamma is never used. ValueError if out of range."""
    limits = limits or PolicyLimits()
    n_step, gamma = meta.get("n_step", 1), meta.get("gamma", 1.0)
    if isinstance(n_step, bool) or not isinstance(n_step, int) or not 1 <= n_step <= limits.max_n_step:
        raise ValueError(f"weights meta n_step {n_step!r} outside 1 to {limits.max_n_step}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 <= gamma <= 1:
        raise ValueError(f"weights meta gamma {gamma!r} outside [0, 1]")
    return n_step, float(gamma)


def uniform_actions(count: int, act_dim: int, rng: np.random.Generator) -> np.ndarray:
    """(count, act_dim) float32 uniform in [-1, 1], for actors that have no weights yet."""
    return rng.uniform(-1.0, 1.0, size=(count, act_dim)).astype(np.float32)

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
seeded stream. The network runs in numpy (float32 matrix products through numpy's BLAS), so an
actor process never imports torch, which took 2.6 of its 3.2 s of start-up. `torch_network()`
builds the same network as a torch module for those who want one (`zenav export`). This module
never sets thread counts (the actor process decides).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from zenav.common.types import LOG_STD_MAX, LOG_STD_MIN, WeightsMessage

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


def actor_shapes(algo: str, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """The state-dict names and shapes of `common.networks.build_actor(algo, ...)`, without torch:
    trunk.{2i}.weight (width, d_in) and trunk.{2i}.bias per hidden layer (Linear, ReLU, Linear, ...),
    then the heads fc_mean and fc_logstd (SAC) or fc_mu (TD3, DDPG)."""
    shapes: dict[str, tuple[int, ...]] = {}
    d_in = obs_dim
    for i, width in enumerate(hidden):
        shapes[f"trunk.{2 * i}.weight"], shapes[f"trunk.{2 * i}.bias"] = (width, d_in), (width,)
        d_in = width
    for head in ("fc_mean", "fc_logstd") if algo == "sac" else ("fc_mu",):
        shapes[f"{head}.weight"], shapes[f"{head}.bias"] = (act_dim, d_in), (act_dim,)
    return shapes


class Policy:
    """A numpy copy of the learner's actor network, versioned by the weights it was loaded from."""

    def __init__(self, algo: str, obs_dim: int, act_dim: int, hidden: tuple[int, ...], exploration_noise: float) -> None:
        self.algo = algo
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.hidden = tuple(hidden)
        self.exploration_noise = float(exploration_noise)
        self.version = -1
        self.state: dict[str, np.ndarray] = {}
        """The loaded weights by state-dict name (float32, read-only); {} before the first `load`."""
        self._trunk: list[tuple[np.ndarray, np.ndarray]] = []
        """(W^T (d_in, width), a view of state's W, and b) per hidden layer: h <- relu(h @ W^T + b)."""
        self._heads: list[tuple[np.ndarray, np.ndarray]] = []
        """(W^T, b) of fc_mean and fc_logstd (SAC) or fc_mu."""

    @staticmethod
    def _architecture(meta: dict[str, Any]) -> tuple[str, int, int, tuple[int, ...]]:
        try:
            return str(meta["algo"]), int(meta["obs_dim"]), int(meta["act_dim"]), tuple(int(w) for w in meta["hidden"])
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise ValueError(f"weights meta must give algo, obs_dim, act_dim and hidden; got {str(meta)[:200]}") from err

    @classmethod
    def check(cls, msg: WeightsMessage, limits: PolicyLimits | None = None) -> tuple[str, int, int, tuple[int, ...]]:
        """The architecture of `msg` if it is within `limits` and its state fits it; ValueError otherwise.

        Nothing of the message's size is allocated: the parameter count and the expected shapes are
        arithmetic (`actor_params`, `actor_shapes`)."""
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
        expected = actor_shapes(algo, obs_dim, act_dim, hidden)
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
        """Swap in newer weights (of any architecture within `limits`).

        The message is checked first (`check`); a refused one raises ValueError and the policy
        keeps its weights and version."""
        algo, obs_dim, act_dim, hidden = self.check(msg, limits)
        state = {}
        for name, array in msg.state.items():
            array = np.array(array, dtype=np.float32, copy=True)  # the actor's own copy: the message may be reused
            array.flags.writeable = False
            state[name] = array
        # transposed views: BLAS multiplies by W^T without a copy
        layers = [(state[f"trunk.{2 * i}.weight"].T, state[f"trunk.{2 * i}.bias"]) for i in range(len(hidden))]
        heads = [(state[f"{h}.weight"].T, state[f"{h}.bias"]) for h in (("fc_mean", "fc_logstd") if algo == "sac" else ("fc_mu",))]
        self.state, self._trunk, self._heads = state, layers, heads
        self.algo, self.obs_dim, self.act_dim, self.hidden = algo, obs_dim, act_dim, hidden
        self.exploration_noise = float(msg.meta.get("exploration_noise", self.exploration_noise))
        self.version = int(msg.version)

    def _forward(self, obs: np.ndarray) -> list[np.ndarray]:
        """The heads' outputs (K, act_dim) for observations (K, obs_dim): SAC's mean and bounded log-std
        (as GaussianActor.forward), or the deterministic actor's tanh action."""
        if not self._trunk:
            raise RuntimeError("no weights loaded: Policy.from_weights(msg) or load(msg) first")
        h = obs
        for weight_t, bias in self._trunk:
            h = h @ weight_t
            h += bias
            np.maximum(h, 0.0, out=h)
        if self.algo != "sac":
            weight_t, bias = self._heads[0]
            return [np.tanh(h @ weight_t + bias)]
        (mean_w, mean_b), (std_w, std_b) = self._heads
        log_std = np.tanh(h @ std_w + std_b)
        half_range = np.float32(0.5 * (LOG_STD_MAX - LOG_STD_MIN))
        return [h @ mean_w + mean_b, np.float32(LOG_STD_MIN) + half_range * (log_std + np.float32(1.0))]

    def act(self, obs: np.ndarray, mode: str, rng: np.random.Generator) -> np.ndarray:
        """Actions (K, act_dim) float32 in [-1, 1] for observations (K, obs_dim)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
        out = self._forward(np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, self.obs_dim))
        if self.algo == "sac":
            mean, log_std = out
            if mode == "greedy":
                return np.tanh(mean).astype(np.float32)
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
            return np.tanh(mean + np.exp(log_std) * noise).astype(np.float32)
        actions = out[0]
        if mode == "greedy":
            return actions.astype(np.float32)
        noise = rng.standard_normal(actions.shape, dtype=np.float32) * np.float32(self.exploration_noise)
        return np.clip(actions + noise, -1.0, 1.0).astype(np.float32)

    def torch_network(self):
        """The loaded weights as the learner's torch actor module (GaussianActor or DeterministicActor), in
        eval mode without gradients: for export (ONNX, TorchScript) and comparisons. Imports torch."""
        import torch

        from zenav.common.networks import build_actor

        network = build_actor(self.algo, self.obs_dim, self.act_dim, self.hidden)
        network.load_state_dict({name: torch.from_numpy(array.copy()) for name, array in self.state.items()})
        network.requires_grad_(False)
        return network.eval()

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

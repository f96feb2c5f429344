"""Data that crosses component boundaries: batches of arrays and the small Protocols between roles.

Batches are NamedTuples of numpy arrays, never loose dicts. The Protocols are the
seams between the actor, the learner and a transport: the same actor and learner
code runs over the in-process transport (tests, `--transport inproc`) and over Zenoh.
"""

from __future__ import annotations

import enum
from typing import Any, NamedTuple, Protocol

import numpy as np

OBS_DIM = 25
"""21 lidar sector minima + goal distance + goal bearing + last v + last w (paper §3.1)."""
OBS_SECTORS = slice(0, -4)
"""Where the lidar sector minima sit in an observation (scaled to [0, 1]; sector 0 is the rightmost),
for any sector count: the four scalars come last."""
OBS_GOAL_DISTANCE, OBS_GOAL_BEARING, OBS_V, OBS_W = -4, -3, -2, -1
"""The indices of the scaled goal distance, goal bearing (/pi), last v and last w."""
ACT_DIM = 2
"""Normalised (v, w) in [-1, 1]^2 (paper §3.2)."""
LOG_STD_MIN = -5.0
"""Lower bound of SAC's log-std (CleanRL's bounds, applied with a smooth tanh rescaling); here, torch-free,
for the actors' numpy policy as well as the learner's network."""
LOG_STD_MAX = 2.0
"""Upper bound of SAC's log-std."""


class TransitionBatch(NamedTuple):
    """N transitions, row-aligned. Terminated and truncated stay separate (a time limit is not a terminal)."""

    obs: np.ndarray  # (N, OBS_DIM) float32
    actions: np.ndarray  # (N, ACT_DIM) float32, normalised to [-1, 1]
    rewards: np.ndarray  # (N,) float32
    next_obs: np.ndarray  # (N, OBS_DIM) float32, the real next observation (not the reset one)
    terminations: np.ndarray  # (N,) bool: goal or collision
    truncations: np.ndarray  # (N,) bool: step limit
    discounts: np.ndarray | None = None  # (N,) float32 gamma^m of an m-step row (n-step returns); None: one-step rows

    @property
    def size(self) -> int:
        """Number of transitions (`len()` stays the NamedTuple's field count, so `_replace` works)."""
        return int(self.rewards.shape[0])

    def rows(self, index: slice | np.ndarray) -> TransitionBatch:
        """The rows `index` selects (a slice or a boolean mask) of every array field; a None field stays None."""
        return TransitionBatch(*(None if part is None else np.asarray(part)[index] for part in self))


OUTCOMES = ("success", "collision", "timeout")
"""How an episode ends: the goal reached, a collision, or the step limit (the only three)."""


class StopReason(str, enum.Enum):
    """Why a learner stopped (zenav.learner.service sets it); its value is what status JSON and final_status.json carry."""

    MAX_UPDATES = "max_updates"
    MAX_ENV_STEPS = "max_env_steps"
    MAX_SECONDS = "max_seconds"
    STOP_REQUESTED = "stop requested"
    INTERRUPTED = "interrupted"
    """A user's Ctrl-C or SIGTERM (the in-process run; the supervisor marks a distributed run)."""
    SOLVED = "eval target reached"
    """A greedy evaluation on the eval map reached the run's `stop_at_success`."""
    DIVERGED = "diverged"
    FAILED = "failed"
    """The learner process died or raised; see its log."""

    @property
    def budget_met(self) -> bool:
        """The run ended as configured: a budget spent, or its eval target reached."""
        return self in (StopReason.MAX_UPDATES, StopReason.MAX_ENV_STEPS, StopReason.MAX_SECONDS, StopReason.SOLVED)


class EpisodeSummary(NamedTuple):
    """One finished episode as an actor reports it."""

    episode_return: float
    length: int
    outcome: str  # one of OUTCOMES
    path_length: float
    reward_terms: dict[str, float]  # summed over the episode, e.g. {"r_vel": ..., "r_map": ...}
    policy_version: int


class SenderRestart(NamedTuple):
    """A stream item saying that a sender id now belongs to a new process (a restarted actor).

    Its credits count from zero again: the new process's credit gate starts at zero sent, so the
    learner must stop counting what the dead one sent, or the newcomer inherits all of it as credit.
    """

    host: str
    pid: int


class WeightsMessage(NamedTuple):
    """A versioned policy snapshot: `state` is a flat {name: float32 ndarray} of the actor network."""

    version: int
    state: dict[str, np.ndarray]
    meta: dict[str, Any]  # algo, profile, hidden sizes: enough to build the network


class TransitionSink(Protocol):
    """Where an actor sends experience.

    Call order: `publish_transitions(...)` and `publish_episodes(...)` any number of times, in any
    order, then `close()` once. `wait_for_credit()` is called before each publish and blocks
    while the learner asks actors to slow down (flow control).
    """

    def wait_for_credit(self, timeout: float | None = None) -> bool: ...

    def publish_transitions(self, batch: TransitionBatch, policy_version: int) -> None: ...

    def publish_episodes(self, episodes: list[EpisodeSummary]) -> None: ...

    def close(self) -> None: ...


class WeightSource(Protocol):
    """Where an actor gets policy weights.

    Call order: `fetch(timeout)` once at start (blocks until a learner answers or the timeout
    passes, returning None then), then `latest()` as often as wanted: it returns the newest
    weights received since the previous call, or None if nothing newer arrived.
    """

    def fetch(self, timeout: float) -> WeightsMessage | None: ...

    def latest(self) -> WeightsMessage | None: ...

    def close(self) -> None: ...


class TransitionStream(Protocol):
    """The learner's view of incoming experience.

    Call order: `drain(max_items)` repeatedly; each call returns the validated items that arrived
    since the last call (TransitionBatch with its sender id and policy version, EpisodeSummary
    lists, or a SenderRestart ahead of the first frame of a sender id's new process). `close()`
    once at the end.
    """

    def drain(self, max_items: int | None = None
              ) -> list[tuple[str, int, TransitionBatch | list[EpisodeSummary] | SenderRestart]]: ...

    def close(self) -> None: ...


class WeightPublisher(Protocol):
    """The learner as a weight source: `publish(msg)` after every N updates; late joiners get the last one."""

    def publish(self, msg: WeightsMessage) -> None: ...

    def close(self) -> None: ...


class ReplaySample(NamedTuple):
    """A sample from the replay buffer, as the update functions take it (numpy, float32); the optional
    fields are None unless the run uses n-step returns or prioritized replay."""

    obs: np.ndarray  # (B, OBS_DIM)
    actions: np.ndarray  # (B, ACT_DIM)
    rewards: np.ndarray  # (B,)
    next_obs: np.ndarray  # (B, OBS_DIM)
    terminations: np.ndarray  # (B,) float32 1.0 where the episode really ended (not on truncation)
    discounts: np.ndarray | None = None  # (B,) float32 gamma^m per row (n-step returns); None: the algorithm's gamma
    weights: np.ndarray | None = None  # (B,) float32 importance-sampling weights (prioritized replay); None: uniform
    indices: np.ndarray | None = None  # (B,) int64 replay rows sampled, for writing priorities back (prioritized replay)


class CreditPublisher(Protocol):
    """Learner-side flow control (Reverb's SampleToInsertRatio, made distributed).

    `publish_credits({actor_id: allowed})` tells each actor the cumulative number of transitions
    it may have sent so far; an actor whose sent count reaches its allowance blocks in
    `TransitionSink.wait_for_credit` until a larger allowance arrives. Actors not named keep
    their last allowance (a new actor starts with the transport's initial credit).
    """

    def publish_credits(self, credits: dict[str, int]) -> None: ...

    def close(self) -> None: ...

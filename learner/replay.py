"""Preallocated numpy ring buffer with uniform sampling (paper §3.4, Table 1: 1e6 transitions).

Memory is allocated once, up front: about capacity x (2 x obs + action + reward + flags) x 4
bytes, i.e. ~216 MB for 1e6 transitions of 25-dim observations and 2-dim actions (the two
flags are stored as bool, so the exact figure, `nbytes`, is a little lower: 214 MB).

Whole batches go in with at most two slice copies (one on wrap-around), never a per-row Python
loop. Rows with a non-finite value anywhere are dropped and counted in `rejected`, never stored:
one NaN in a critic target poisons every network that samples it.

Two options (see AlgoConfig; off in the paper profile, prioritized replay on for the small profile's SAC): a buffer built with `gamma` keeps a per-row
discount column for n-step returns (gamma^m of an m-step row; rows sent without one get gamma),
and `PrioritizedReplayBuffer` samples in proportion to priority from a vectorised sum tree
(another 16 bytes per row of capacity, rounded up to a power of two). `make_replay(cfg)` picks.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zenav.common.types import ReplaySample, TransitionBatch

_FIELDS = ("obs", "actions", "rewards", "next_obs", "terminations", "truncations")
DISCOUNTS = "discounts"
"""The per-row discount column (gamma^m of m-step rows), kept only by buffers built with a `gamma`."""


class ReplayBuffer:
    """FIFO ring buffer: once full, each insert overwrites the oldest rows."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int = 0, gamma: float | None = None) -> None:
        if capacity <= 0:
            raise ValueError(f"replay capacity must be positive, got {capacity}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.actions = np.zeros((self.capacity, self.act_dim), dtype=np.float32)
        self.rewards = np.zeros((self.capacity,), dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.terminations = np.zeros((self.capacity,), dtype=bool)
        self.truncations = np.zeros((self.capacity,), dtype=bool)
        self.gamma = gamma
        """One-step discount, given to rows inserted without `discounts`; None: no discount column (one-step
        rows only, samples carry discounts=None and the algorithm applies its own gamma, as before n-step)."""
        self._fields = _FIELDS if gamma is None else (*_FIELDS, DISCOUNTS)
        if gamma is not None:
            self.discounts = np.zeros((self.capacity,), dtype=np.float32)
        self.cursor = 0
        """Row the next insert writes to."""
        self.size = 0
        """Filled rows (<= capacity)."""
        self.inserted = 0
        """Rows accepted since creation (including those since overwritten)."""
        self.rejected = 0
        """Rows dropped because they held a non-finite value."""
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes held by the preallocated arrays."""
        return sum(getattr(self, name).nbytes for name in self._fields)

    def _validate(self, batch: TransitionBatch) -> int:
        n = batch.size
        expected = {
            "obs": (n, self.obs_dim),
            "actions": (n, self.act_dim),
            "rewards": (n,),
            "next_obs": (n, self.obs_dim),
            "terminations": (n,),
            "truncations": (n,),
        }
        for name, shape in expected.items():
            got = np.shape(getattr(batch, name))
            if got != shape:
                raise ValueError(f"replay: batch field {name} has shape {got}, expected {shape}")
        if batch.discounts is not None:
            if self.gamma is None:  # n-step returns bootstrapped with gamma would be wrong targets
                raise ValueError("replay: batch has n-step discounts but this buffer keeps one-step rows only")
            if np.shape(batch.discounts) != (n,):
                raise ValueError(f"replay: batch field discounts has shape {np.shape(batch.discounts)}, expected {(n,)}")
        return n

    def _columns(self, batch: TransitionBatch) -> dict[str, np.ndarray]:
        rows = {name: np.asarray(getattr(batch, name)) for name in _FIELDS}
        if self.gamma is not None:
            rows[DISCOUNTS] = (np.full(batch.size, self.gamma, np.float32) if batch.discounts is None
                               else np.asarray(batch.discounts, dtype=np.float32))
        return rows

    def add(self, batch: TransitionBatch) -> int:
        """Insert a whole batch; returns the number of rows accepted (finite ones).

        A batch larger than the capacity keeps only its newest `capacity` rows, in order.
        Raises ValueError on wrong shapes (nothing is stored then).
        """
        n = self._validate(batch)
        if n == 0:
            return 0
        finite = (
            np.isfinite(batch.obs).all(axis=1)
            & np.isfinite(batch.next_obs).all(axis=1)
            & np.isfinite(batch.actions).all(axis=1)
            & np.isfinite(batch.rewards)
        )
        if batch.discounts is not None:
            finite &= np.isfinite(np.asarray(batch.discounts))
        accepted = int(finite.sum())
        self.rejected += n - accepted
        if accepted == 0:
            return 0
        rows = self._columns(batch)
        if accepted < n:
            rows = {name: value[finite] for name, value in rows.items()}
        self.inserted += accepted
        keep = min(accepted, self.capacity)
        if keep < accepted:  # older rows would be overwritten by this same batch anyway
            rows = {name: value[accepted - keep :] for name, value in rows.items()}
        first = min(keep, self.capacity - self.cursor)  # rows before the end of the ring
        for name, value in rows.items():
            target = getattr(self, name)
            target[self.cursor : self.cursor + first] = value[:first]
            target[: keep - first] = value[first:]
        self._written(self.cursor, keep)
        self.cursor = (self.cursor + keep) % self.capacity
        self.size = min(self.size + keep, self.capacity)
        return accepted

    def _written(self, start: int, count: int) -> None:
        """Hook: rows start .. start + count - 1 (mod capacity) were just overwritten (prioritized replay)."""

    def sample(self, batch_size: int) -> ReplaySample:
        """Uniform sample with replacement over the filled rows."""
        if self.size == 0:
            raise ValueError("replay: cannot sample from an empty buffer")
        idx = self._rng.integers(0, self.size, size=batch_size)
        return self._gather(idx)

    def _gather(self, idx: np.ndarray) -> ReplaySample:
        return ReplaySample(
            obs=self.obs[idx],
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            next_obs=self.next_obs[idx],
            terminations=self.terminations[idx].astype(np.float32),
            discounts=None if self.gamma is None else self.discounts[idx],
        )

    def state_dict(self) -> dict[str, Any]:
        """The filled rows, cursor, counters and sampling RNG (not the empty preallocated tail)."""
        return {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "cursor": self.cursor,
            "size": self.size,
            "inserted": self.inserted,
            "rejected": self.rejected,
            "rng": self._rng.bit_generator.state,
            **{name: getattr(self, name)[: self.size].copy() for name in self._fields},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from `state_dict()`; ValueError if the capacity or dimensions differ."""
        for key in ("capacity", "obs_dim", "act_dim"):
            if int(state[key]) != getattr(self, key):
                raise ValueError(f"replay: saved {key}={state[key]} but this buffer has {key}={getattr(self, key)}")
        size = int(state["size"])
        if DISCOUNTS in state and self.gamma is None:
            raise ValueError("replay: saved rows are n-step returns (a discounts column) but this buffer keeps one-step rows only")
        for name in self._fields:
            target = getattr(self, name)
            # a checkpoint from before n-step returns holds one-step rows: their discount is gamma
            target[:size] = state[name] if name in state else self.gamma
            target[size:] = 0
        self.size = size
        self.cursor = int(state["cursor"])
        self.inserted = int(state["inserted"])
        self.rejected = int(state["rejected"])
        self._rng.bit_generator.state = state["rng"]


class SumTree:
    """Sums of `capacity` non-negative leaves in a flat binary heap (node i's children 2i and 2i + 1, leaves
    from index `leaves`), kept from the leaves up to level `top` (2^top nodes); the levels above it are not
    kept. A search takes the prefix sums of level `top` (one cumsum of at most 4 096 values), a binary
    search there, then one step per level below it. A batch of B rows costs ~depth - top numpy
    operations on B-element arrays, never a per-row Python loop. Sums are float64 and recomputed from
    the children on every change (never adjusted by differences), so they do not drift.

    Measured in a full 300 000-row buffer (batches of 128, random masses, one core): a search 126 -> 91 us
    and a change 100 -> 35 us against the heap kept to its root that it replaced."""

    TOP = 12
    """The default `top`: the level whose 4 096 sums are summed afresh per search (the fastest measured)."""

    def __init__(self, capacity: int, top: int | None = None) -> None:
        self.capacity = int(capacity)
        self.leaves = 1 << max(0, (self.capacity - 1).bit_length())
        """Leaf slots: the power of two at or above capacity (the slots past capacity stay 0)."""
        self.depth = self.leaves.bit_length() - 1
        self.top = min(self.depth, self.TOP if top is None else int(top))
        """The highest level kept (0 keeps the root); 2^top nodes, leaves at level `depth`."""
        if self.top < 0:
            raise ValueError(f"SumTree top level must be >= 0, got {top}")
        self.tree = np.zeros(2 * self.leaves, dtype=np.float64)

    def _level(self) -> np.ndarray:
        return self.tree[1 << self.top : 2 << self.top]

    @property
    def total(self) -> float:
        return float(self._level().sum())

    def values(self, idx: np.ndarray) -> np.ndarray:
        return self.tree[self.leaves + np.asarray(idx, dtype=np.int64)]

    def set(self, idx: np.ndarray, values: np.ndarray | float) -> None:
        """Leaves `idx` <- `values` (a repeated index keeps one of its values) and their ancestors' sums."""
        nodes = np.asarray(idx, dtype=np.int64) + self.leaves
        tree = self.tree
        tree[nodes] = values
        if nodes.size > self.leaves // 8:  # a large share of the leaves: one pass over every level is cheaper
            self.rebuild()
            return
        for _ in range(self.depth - self.top):  # a parent listed twice gets the same sum twice: no need to deduplicate
            nodes >>= 1
            children = nodes << 1
            tree[nodes] = tree.take(children) + tree.take(children + 1)

    def rebuild(self) -> None:
        """Every kept inner sum from the leaves up."""
        for level in range(self.depth - 1, self.top - 1, -1):
            lo, hi = 1 << level, 2 << level
            self.tree[lo:hi] = self.tree[2 * lo : 2 * hi : 2] + self.tree[2 * lo + 1 : 2 * hi : 2]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """For each `mass` in [0, total): the leaf i with prefix(i) <= mass < prefix(i) + value(i)."""
        level = self._level()
        prefix = np.empty(level.size + 1, dtype=np.float64)  # prefix[j]: the sum of the level's nodes before j
        prefix[0] = 0.0
        np.cumsum(level, out=prefix[1:])
        mass = np.array(mass, dtype=np.float64)
        first = np.minimum(np.searchsorted(prefix[1:], mass, side="right"), level.size - 1)
        mass -= prefix[first]
        nodes = first + (1 << self.top)
        tree = self.tree
        for _ in range(self.depth - self.top):
            nodes <<= 1
            left = tree.take(nodes)
            right = mass >= left
            np.subtract(mass, left, out=mass, where=right)
            nodes += right
        return nodes - self.leaves


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay (Schaul et al. 2016; Ape-X): row i is drawn with probability
    P(i) = p_i / sum_k p_k, p_i = (|TD error_i| + eps)^alpha, and the sample carries importance weights
    w_i = (N P(i))^-beta / max_batch w, beta annealed linearly from `beta` to 1 over `beta_updates` samples.

    New rows get the largest priority given so far (so each is replayed soon after it arrives, and a row
    overwritten on wrap-around loses its old priority); the learner writes |TD error| back with
    `update_priorities(sample.indices, td_errors)` after each update. Weights are normalised by the
    batch's largest (Schaul et al.'s Algorithm 1), so they only ever scale the loss down.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int = 0, gamma: float | None = None,
                 alpha: float = 0.6, beta: float = 0.4, beta_updates: int = 100_000, eps: float = 1e-6) -> None:
        super().__init__(capacity, obs_dim, act_dim, seed, gamma)
        self.alpha, self.beta_start, self.beta_updates, self.eps = float(alpha), float(beta), int(beta_updates), float(eps)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        """The largest p_i given so far: what new rows get."""
        self.samples = 0
        """Batches drawn: the clock of the beta schedule (one batch per update)."""

    @property
    def nbytes(self) -> int:
        return super().nbytes + self.tree.tree.nbytes

    @property
    def beta(self) -> float:
        """The importance-sampling exponent of the next batch."""
        return self.beta_start + (1.0 - self.beta_start) * min(1.0, self.samples / self.beta_updates)

    def _written(self, start: int, count: int) -> None:
        self.tree.set((start + np.arange(count)) % self.capacity, self.max_priority)

    def sample(self, batch_size: int) -> ReplaySample:
        """A batch drawn with replacement in proportion to priority, with its indices and importance weights."""
        if self.size == 0:
            raise ValueError("replay: cannot sample from an empty buffer")
        total = self.tree.total
        # the clip only matters where float rounding walks past the last filled row (its leaves are 0)
        idx = np.minimum(self.tree.find(self._rng.random(batch_size) * total), self.size - 1)
        weights = (self.size * self.tree.values(idx) / total) ** -self.beta
        self.samples += 1
        return self._gather(idx)._replace(weights=(weights / weights.max()).astype(np.float32), indices=idx)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """p_i <- (|td_error_i| + eps)^alpha for the rows sampled; non-finite errors leave their rows as they were."""
        indices, errors = np.asarray(indices, dtype=np.int64), np.abs(np.asarray(td_errors, dtype=np.float64))
        keep = np.isfinite(errors) & (indices >= 0) & (indices < self.size)
        if not keep.any():
            return
        priorities = (errors[keep] + self.eps) ** self.alpha
        self.tree.set(indices[keep], priorities)
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "priorities": self.tree.values(np.arange(self.size)).copy(),
                "max_priority": self.max_priority, "samples": self.samples}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """As ReplayBuffer's; a state saved without priorities (uniform replay) gives every row priority 1."""
        super().load_state_dict(state)
        self.tree.tree[:] = 0.0
        self.max_priority = float(state.get("max_priority", 1.0))
        self.tree.tree[self.tree.leaves : self.tree.leaves + self.size] = state.get("priorities", self.max_priority)
        self.tree.rebuild()
        self.samples = int(state.get("samples", 0))


def make_replay(cfg: Any, obs_dim: int, act_dim: int, seed: int = 0) -> ReplayBuffer:
    """The buffer an AlgoConfig asks for: uniform or prioritized, with a discount column when n_step > 1
    (n_step 1 keeps none, so its samples and targets are exactly the one-step ones)."""
    gamma = float(cfg.gamma) if cfg.n_step > 1 else None
    if not cfg.prioritized:
        return ReplayBuffer(cfg.buffer_size, obs_dim, act_dim, seed=seed, gamma=gamma)
    return PrioritizedReplayBuffer(cfg.buffer_size, obs_dim, act_dim, seed=seed, gamma=gamma, alpha=cfg.per_alpha,
                                   beta=cfg.per_beta, beta_updates=cfg.per_beta_updates, eps=cfg.per_eps)

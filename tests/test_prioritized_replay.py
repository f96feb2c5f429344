"""Prioritized replay (AlgoConfig.prioritized): the sum tree, proportional sampling, importance weights,
priorities written back by the learner, and the weighted critic loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from zenav.common.config import ConfigError
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample, TransitionBatch
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config
from zenav.learner.replay import PrioritizedReplayBuffer, ReplayBuffer, SumTree, make_replay
from zenav.learner.service import Learner, LearnerServiceConfig
from learner_fakes import Publisher, Stream


def rows(n: int, seed: int = 0, first: float = 0.0) -> TransitionBatch:
    """n rows whose reward names them: first, first + 1, ..."""
    rng = np.random.default_rng(seed)
    return TransitionBatch(rng.random((n, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
                           first + np.arange(n, dtype=np.float32), rng.random((n, OBS_DIM), dtype=np.float32),
                           np.zeros(n, bool), np.zeros(n, bool))


@pytest.mark.parametrize("top", [None, 0, 2])  # None: the default (above the depth of these trees: one cumsum of the leaves)
@pytest.mark.parametrize("capacity", [1, 2, 7, 8, 100])
def test_sum_tree_against_brute_force(capacity: int, top: int | None) -> None:
    rng = np.random.default_rng(capacity)
    tree, values = SumTree(capacity, top=top), np.zeros(capacity)
    for _ in range(30):  # small and large (full-rebuild) changes, with repeated indices
        idx = rng.integers(0, capacity, size=int(rng.integers(1, 2 * capacity + 1)))
        new = rng.random(idx.size) * 10
        tree.set(idx, new)
        values[idx] = new  # numpy keeps the last of a repeated index, as the tree's leaves do
        np.testing.assert_allclose(tree.values(np.arange(capacity)), values)
        np.testing.assert_allclose(tree.total, values.sum(), rtol=1e-12)
        for level in range(tree.top, tree.depth):  # every kept inner node is the sum of its children
            lo, hi = 1 << level, 2 << level
            np.testing.assert_allclose(tree.tree[lo:hi], tree.tree[2 * lo:2 * hi:2] + tree.tree[2 * lo + 1:2 * hi:2])
        mass = rng.random(200) * values.sum()
        want = np.searchsorted(np.cumsum(values), mass, side="right")  # first leaf whose prefix sum exceeds mass
        np.testing.assert_array_equal(tree.find(mass), want)


def test_sum_tree_top_level_keeps_the_search_exact() -> None:
    """A tree of 2^16 leaves kept to level 12 finds the same leaves as one kept to its root for masses
    drawn at random, and at most a neighbour where a mass falls exactly on a leaf's prefix sum."""
    rng = np.random.default_rng(7)
    capacity = 50_000
    values = rng.random(capacity) ** 3
    values[rng.integers(0, capacity, 500)] = 0.0  # empty leaves are never found
    kept, rooted = SumTree(capacity), SumTree(capacity, top=0)
    assert (kept.top, rooted.top, kept.depth) == (12, 0, 16)
    for tree in (kept, rooted):
        tree.set(np.arange(capacity), values)  # a full rebuild
        tree.set(np.arange(0, capacity, 7), values[::7] * 2)  # a partial change, level by level
    values[::7] *= 2
    np.testing.assert_allclose(kept.total, values.sum(), rtol=1e-12)
    mass = rng.random(5000) * values.sum()
    found = kept.find(mass)
    np.testing.assert_array_equal(found, rooted.find(mass))
    assert (values[found] > 0).all()
    # a mass exactly on a leaf's prefix sum: the two kinds of sum round differently there, so the leaf found
    # may be a neighbour, but always a nonempty one whose span holds the mass to rounding
    starts = np.concatenate([[0.0], np.cumsum(values)])
    leaf = np.flatnonzero(values)[1:-1:37]
    found = kept.find(starts[leaf])
    slack = 1e-12 * values.sum()
    assert (values[found] > 0).all()
    assert ((starts[found] <= starts[leaf] + slack) & (starts[leaf] <= starts[found + 1] + slack)).all()
    with pytest.raises(ValueError, match="top level"):
        SumTree(8, top=-1)


def test_sampling_frequencies_follow_priorities() -> None:
    buf = PrioritizedReplayBuffer(2, OBS_DIM, ACT_DIM, seed=0, alpha=1.0, eps=0.0)
    buf.add(rows(2))
    buf.update_priorities(np.array([0, 1]), np.array([1.0, 3.0]))
    draws = np.concatenate([buf.sample(1000).indices for _ in range(40)])
    share = (draws == 1).mean()
    assert abs(share - 0.75) < 0.02  # 40_000 draws: 0.02 is over 9 standard deviations (0.0022)


def test_alpha_flattens_priorities() -> None:
    buf = PrioritizedReplayBuffer(2, OBS_DIM, ACT_DIM, seed=0, alpha=0.5, eps=0.0)
    buf.add(rows(2))
    buf.update_priorities(np.array([0, 1]), np.array([1.0, 9.0]))  # p = 1 and 3
    draws = np.concatenate([buf.sample(1000).indices for _ in range(40)])
    assert abs((draws == 1).mean() - 0.75) < 0.02


def test_importance_weights_by_hand() -> None:
    buf = PrioritizedReplayBuffer(4, OBS_DIM, ACT_DIM, seed=3, alpha=1.0, beta=0.5, beta_updates=2, eps=0.0)
    buf.add(rows(4))
    buf.update_priorities(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    got = buf.sample(64)
    probs = np.array([0.1, 0.2, 0.3, 0.4])[got.indices]
    raw = (4 * probs) ** -0.5
    np.testing.assert_allclose(got.weights, raw / raw.max(), rtol=1e-6)
    np.testing.assert_array_equal(got.rewards, got.indices.astype(np.float32))  # the rows are the indexed ones
    assert buf.beta == pytest.approx(0.75)  # one batch of two: halfway from 0.5 to 1
    got = buf.sample(64)
    raw = (4 * np.array([0.1, 0.2, 0.3, 0.4])[got.indices]) ** -0.75
    np.testing.assert_allclose(got.weights, raw / raw.max(), rtol=1e-6)
    assert buf.beta == 1.0 and buf.sample(8) is not None and buf.beta == 1.0


def test_written_back_priorities_change_what_is_sampled() -> None:
    buf = PrioritizedReplayBuffer(10, OBS_DIM, ACT_DIM, seed=1)
    buf.add(rows(10))
    assert set(buf.sample(500).indices) == set(range(10))  # all new rows: the same (max) priority
    buf.update_priorities(np.arange(10), np.where(np.arange(10) == 7, 1.0, 0.0))
    assert (buf.sample(500).indices == 7).mean() > 0.9  # 1 vs 1e-6^0.6 = 2.5e-4 each for the others


def test_new_and_overwritten_rows_get_the_max_priority() -> None:
    buf = PrioritizedReplayBuffer(4, OBS_DIM, ACT_DIM, seed=0, alpha=1.0, eps=0.0)
    buf.add(rows(4))
    buf.update_priorities(np.arange(4), np.array([0.5, 5.0, 0.5, 0.5]))
    assert buf.max_priority == 5.0
    buf.add(rows(1, first=100.0))  # wraps around onto row 0
    np.testing.assert_allclose(buf.tree.values(np.arange(4)), [5.0, 5.0, 0.5, 0.5])
    assert buf.rewards[0] == 100.0 and buf.tree.total == pytest.approx(11.0)


def test_prioritized_state_round_trip_and_uniform_states() -> None:
    buf = PrioritizedReplayBuffer(8, OBS_DIM, ACT_DIM, seed=2, alpha=1.0, eps=0.0, gamma=0.9)
    buf.add(rows(5))
    buf.update_priorities(np.arange(5), np.arange(1.0, 6.0))
    buf.sample(4)
    again = PrioritizedReplayBuffer(8, OBS_DIM, ACT_DIM, alpha=1.0, eps=0.0, gamma=0.9)
    again.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(again.tree.tree, buf.tree.tree)
    assert (again.samples, again.max_priority) == (1, 5.0)
    np.testing.assert_array_equal(again.sample(16).indices, buf.sample(16).indices)
    uniform = ReplayBuffer(8, OBS_DIM, ACT_DIM, gamma=0.9)
    uniform.add(rows(3))
    again.load_state_dict(uniform.state_dict())  # a checkpoint of a uniform buffer: every row priority 1
    np.testing.assert_array_equal(again.tree.values(np.arange(8)), [1, 1, 1, 0, 0, 0, 0, 0])


def test_prioritized_off_is_the_uniform_buffer_and_stream() -> None:
    off = make_replay(algo_config("sac", "small", buffer_size=50, prioritized=False), OBS_DIM, ACT_DIM, seed=5)
    assert type(off) is ReplayBuffer
    today = ReplayBuffer(50, OBS_DIM, ACT_DIM, seed=5)
    for buf in (off, today):
        buf.add(rows(30))
    a, b = off.sample(16), today.sample(16)
    np.testing.assert_array_equal(a.obs, b.obs)
    assert a.weights is None and a.indices is None
    on = make_replay(algo_config("sac", "small", buffer_size=50, prioritized=True, per_alpha=0.7), OBS_DIM, ACT_DIM)
    assert isinstance(on, PrioritizedReplayBuffer) and on.alpha == 0.7


@pytest.mark.parametrize("bad, word", [({"per_alpha": -0.1}, "per_alpha"), ({"per_beta": 1.5}, "per_beta"),
                                       ({"per_beta": -0.1}, "per_beta"), ({"per_eps": 0.0}, "per_eps"),
                                       ({"per_beta_updates": 0}, "per_beta_updates")])
def test_per_config_validation(bad, word) -> None:
    with pytest.raises(ConfigError, match=word):
        algo_config("sac", "small", **bad)


def batch(seed: int, weights=None) -> ReplaySample:
    rng = np.random.default_rng(seed)
    return ReplaySample(rng.random((8, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (8, ACT_DIM)).astype(np.float32),
                        rng.normal(size=8).astype(np.float32), rng.random((8, OBS_DIM), dtype=np.float32),
                        np.zeros(8, np.float32), weights=None if weights is None else np.asarray(weights, np.float32))


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_unit_weights_give_the_unweighted_update(algo: str) -> None:
    weighted, plain = (make_algorithm(algo_config(algo, "small", hidden=(8, 8))) for _ in range(2))
    for seed in range(3):
        a = weighted.update(batch(seed, weights=np.ones(8)))
        b = plain.update(batch(seed))
        td = a.pop("td_errors")
        assert a == b and "td_errors" not in b
        assert td.shape == (8,) and (td >= 0).all()
    for x, y in zip(weighted.qf.parameters(), plain.qf.parameters()):
        assert torch.equal(x, y)


def test_weights_scale_each_rows_share_of_the_loss() -> None:
    """Weight 0 on a row removes it: the loss over 8 rows with 4 zero weights is half the loss over those 4
    (DDPG: no smoothing noise, whose draws would differ between the two batch sizes)."""
    full, half = (make_algorithm(algo_config("ddpg", "small", hidden=(8, 8))) for _ in range(2))
    sample = batch(0)
    mask = np.array([1, 0, 1, 0, 1, 0, 1, 0], np.float32)
    a = full.update(sample._replace(weights=mask))
    keep = mask.astype(bool)
    b = half.update(ReplaySample(*(part[keep] for part in sample[:5])))
    assert a["critic_loss"] == pytest.approx(b["critic_loss"] / 2, rel=1e-5)


def test_learner_writes_priorities_back(tmp_path: Path) -> None:
    cfg = algo_config("sac", "small", hidden=(8, 8), batch_size=16, buffer_size=64, prioritized=True)
    service = LearnerServiceConfig(min_replay_size=32, samples_per_insert=16, checkpoint_every_s=0, max_updates=4)
    replay = make_replay(cfg, OBS_DIM, ACT_DIM)
    learner = Learner(cfg, service, make_algorithm(cfg), replay, Stream([("a", 0, rows(32))]), Publisher(), None, None, tmp_path)
    learner.step()
    assert learner.updates >= 1 and replay.samples == learner.updates
    priorities = replay.tree.values(np.arange(32))
    assert (priorities != 1.0).any()  # sampled rows now hold (|TD error| + eps)^alpha, not the initial 1
    assert "td_errors" not in learner._train_sums

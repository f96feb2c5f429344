"""The left-right mirror augmentation (`AlgoConfig.mirror`, common/symmetry.py): hand-built rows, the
twin of a whole driven episode in the mirror-image world, the learner's batches, and the refusal
of a task that is not symmetric."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from zenav.common.config import ConfigError
from zenav.common.env import make_config
from zenav.common.maps import map_from_dict
from zenav.common.sim import EnvConfig, NavBatch
from zenav.common.symmetry import check_mirror_symmetric, mirror_actions, mirror_alternate_rows, mirror_observations
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample, TransitionBatch
from zenav.deploy.runconfig import load_run_config
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import LearnerServiceConfig, algo_config
from zenav.learner.replay import make_replay
from zenav.learner.service import Learner


def test_a_hand_built_row_mirrors_as_the_layout_says():
    # 3 sectors, then distance, bearing, v, w
    obs = np.array([[0.1, 0.2, 0.3, 0.5, 0.25, 0.8, -0.4]], dtype=np.float32)
    np.testing.assert_array_equal(mirror_observations(obs), np.array([[0.3, 0.2, 0.1, 0.5, -0.25, 0.8, 0.4]], np.float32))
    np.testing.assert_array_equal(mirror_actions(np.array([[0.7, -0.2]])), [[0.7, 0.2]])
    assert obs[0, 0] == np.float32(0.1)  # the input is not changed in place
    rows = np.random.default_rng(0).uniform(-1, 1, (5, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(mirror_observations(mirror_observations(rows)), rows)  # an involution
    with pytest.raises(ValueError, match="observation rows"):
        mirror_observations(np.zeros(OBS_DIM))
    with pytest.raises(ValueError, match="action rows"):
        mirror_actions(np.zeros((2, 3)))


def _room(sign: float) -> dict:
    """A 10 x 8 m room with a short thin wall, a box and a pillar; sign -1 gives its mirror image in y = 0."""
    def p(x: float, y: float) -> list[float]:
        return [x, sign * y]
    return {"zenav_map": 1, "name": "room" if sign > 0 else "room-mirrored", "bounds": [-5.0, -4.0, 5.0, 4.0],
            "walls": [[*p(-1.0, 0.6), *p(1.5, 0.6)]],
            "rectangles": [{"center": p(2.5, -1.8), "size": [1.0, 0.6], "angle": 20.0 * sign}],
            "circles": [{"center": p(-2.0, -2.0), "radius": 0.4}]}


def test_an_episode_and_its_twin_in_the_mirrored_world_match_step_for_step():
    """Drive a robot with random commands in a room; drive another with the mirrored commands in the
    room's mirror image from the mirrored start: its observations are the mirrored ones, its rewards,
    reward terms and endings the same (the SLAM term to within a few grid cells of rasterisation)."""
    cfg = make_config(map="train", reward="dense", range_noise_std=0.0)
    here = NavBatch(cfg, 1, map_from_dict(_room(1.0), Path("room.yaml")))
    there = NavBatch(cfg, 1, map_from_dict(_room(-1.0), Path("room-mirrored.yaml")))
    start, goal = np.array([[-3.5, 1.5, -0.3]]), np.array([[3.5, -0.5]])
    here.reset(np.array([0]), np.random.default_rng(1), start, goal)
    there.reset(np.array([0]), np.random.default_rng(1), start * [1, -1, -1], goal * [1, -1])
    np.testing.assert_allclose(there.observations(), mirror_observations(here.observations()), atol=1e-5)
    rng = np.random.default_rng(7)
    steps = 0
    map_here = map_there = 0.0
    for _ in range(120):
        action = np.clip(rng.normal([0.4, 0.0], [0.5, 0.8], (1, 2)), -1, 1).astype(np.float32)
        reward_here, data_here = here.step(action, np.random.default_rng(0))
        reward_there, data_there = there.step(mirror_actions(action), np.random.default_rng(0))
        steps += 1
        np.testing.assert_allclose(there.observations(), mirror_observations(here.observations()), atol=1e-4)
        for term in ("r_goal", "r_collision", "r_vel", "r_safety", "r_dist", "r_smooth"):
            np.testing.assert_allclose(data_there[term], data_here[term], atol=1e-6, err_msg=term)
        # the cells newly seen, counted on a grid the mirror does not map onto itself: per step within
        # 0.01 (measured: at most 0.007 where a step's term is up to 0.18), over the episode within 1%
        np.testing.assert_allclose(data_there["r_map"], data_here["r_map"], atol=0.01)
        np.testing.assert_allclose(reward_there, reward_here, atol=0.01)
        map_here += float(data_here["r_map"][0])
        map_there += float(data_there["r_map"][0])
        assert bool(data_there["reached"][0]) == bool(data_here["reached"][0])
        assert bool(data_there["collided"][0]) == bool(data_here["collided"][0])
        if data_here["reached"][0] or data_here["collided"][0]:
            break
    assert steps >= 10  # the robots drove, whatever ended the episode
    assert map_here > 1.0 and abs(map_there - map_here) <= 0.01 * map_here  # the map term was paid, and alike
    assert not np.allclose(here.observations()[:, :21], there.observations()[:, :21])  # the room is not symmetric


def test_every_second_row_of_a_batch_is_its_twin_and_the_rest_is_untouched():
    rng = np.random.default_rng(3)
    b = 6
    sample = ReplaySample(obs=rng.uniform(-1, 1, (b, OBS_DIM)).astype(np.float32),
                          actions=rng.uniform(-1, 1, (b, ACT_DIM)).astype(np.float32),
                          rewards=rng.normal(size=b).astype(np.float32),
                          next_obs=rng.uniform(-1, 1, (b, OBS_DIM)).astype(np.float32),
                          terminations=np.array([0, 1, 0, 0, 1, 0], dtype=np.float32),
                          discounts=np.full(b, 0.97, dtype=np.float32), weights=np.linspace(0.5, 1, b, dtype=np.float32),
                          indices=np.arange(10, 10 + b))
    out = mirror_alternate_rows(sample)
    for name in ("obs", "next_obs"):
        np.testing.assert_array_equal(getattr(out, name)[0::2], getattr(sample, name)[0::2])
        np.testing.assert_array_equal(getattr(out, name)[1::2], mirror_observations(getattr(sample, name)[1::2]))
    np.testing.assert_array_equal(out.actions[:, 0], sample.actions[:, 0])
    np.testing.assert_array_equal(out.actions[:, 1], sample.actions[:, 1] * [1, -1, 1, -1, 1, -1])
    for name in ("rewards", "terminations", "discounts", "weights", "indices"):
        assert getattr(out, name) is getattr(sample, name)
    assert not np.array_equal(out.obs, sample.obs)  # (the input arrays are not written)


def test_the_learner_mirrors_the_batches_it_trains_on(tmp_path: Path):
    """A learner with mirror on hands its algorithm batches whose even rows are replay rows as stored
    and whose odd rows are replay rows' twins; off, every row is as stored."""
    from learner_fakes import Publisher, Stream  # noqa: PLC0415

    rng = np.random.default_rng(5)
    n = 64
    data = TransitionBatch(rng.random((n, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
                           rng.normal(size=n).astype(np.float32), rng.random((n, OBS_DIM), dtype=np.float32),
                           np.zeros(n, bool), np.zeros(n, bool))
    seen: dict[bool, list[ReplaySample]] = {}
    for mirror in (False, True):
        cfg = algo_config("sac", "small", hidden=(8, 8), batch_size=16, buffer_size=128, prioritized=False,
                          mirror=mirror)  # uniform: the rows drawn do not depend on the updates
        service = LearnerServiceConfig(min_replay_size=32, samples_per_insert=16, checkpoint_every_s=0, max_updates=3)
        algorithm = make_algorithm(cfg)
        batches = seen.setdefault(mirror, [])
        update = algorithm.update
        algorithm.update = lambda batch, update=update, batches=batches: batches.append(batch) or update(batch)
        learner = Learner(cfg, service, algorithm, make_replay(cfg, OBS_DIM, ACT_DIM), Stream([("a", 0, data)]),
                          Publisher(), None, None, tmp_path / str(mirror))
        learner.step()
        assert len(batches) == 3
    stored = {row.tobytes() for row in data.obs}
    for plain, mirrored in zip(seen[False], seen[True]):
        assert {row.tobytes() for row in plain.obs} <= stored
        np.testing.assert_array_equal(mirrored.obs[0::2], plain.obs[0::2])  # the same rows drawn: same replay seed
        np.testing.assert_array_equal(mirrored.obs[1::2], mirror_observations(plain.obs[1::2]))
        np.testing.assert_array_equal(mirrored.next_obs[1::2], mirror_observations(plain.next_obs[1::2]))
        np.testing.assert_array_equal(mirrored.actions[1::2, 1], -plain.actions[1::2, 1])
        np.testing.assert_array_equal(mirrored.rewards, plain.rewards)


def test_a_learner_given_an_asymmetric_env_refuses_to_mirror(tmp_path: Path):
    """From Python (no run config check in between) the learner itself refuses the two together."""
    from learner_fakes import Publisher, Stream  # noqa: PLC0415

    cfg = algo_config("sac", "small", hidden=(8, 8), batch_size=16, buffer_size=128, mirror=True)
    for offset, refused in ((10.0, True), (0.0, False)):
        run_config = {"env": dataclasses.asdict(EnvConfig(lidar_angle_offset_deg=offset))}
        def build() -> Learner:
            return Learner(cfg, LearnerServiceConfig(min_replay_size=32, checkpoint_every_s=0), make_algorithm(cfg),
                           make_replay(cfg, OBS_DIM, ACT_DIM), Stream([]), Publisher(), None, None,
                           tmp_path / str(offset), run_config=run_config)
        if refused:
            with pytest.raises(ValueError, match="lidar is mounted at 10.0 degrees"):
                build()
        else:
            assert build().mirror


def test_a_run_that_is_not_symmetric_is_refused_with_a_clear_error():
    with pytest.raises(ConfigError, match="lidar is mounted at 10.0 degrees"):
        load_run_config(None, algo_flags={"mirror": True}, env_flags={"lidar_angle_offset_deg": 10.0})
    cfg = load_run_config(None, algo_flags={"mirror": True})
    assert cfg.algo_config().mirror
    assert not load_run_config(None).algo_config().mirror  # off unless asked
    with pytest.raises(ValueError, match="not the layout"):
        check_mirror_symmetric(cfg.env_config(), OBS_DIM + 1, ACT_DIM)

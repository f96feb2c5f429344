"""Procedurally generated training worlds (common/procedural.py): selection by map name, a new
world per episode from the env's seed, each robot sensing and colliding with its own world."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from zenav.common import procedural
from zenav.common.lidar import cast_rays
from zenav.common.sim import EnvConfig, NavBatch


def test_map_names_select_a_family():
    assert procedural.parse("procedural:rooms") == "rooms"
    assert procedural.parse("procedural") == "mixed"
    assert procedural.parse("train") is None
    with pytest.raises(ValueError, match="caves"):
        procedural.parse("procedural:caves")
    with pytest.raises(ValueError, match="procedural_narrow_width"):
        EnvConfig(map="procedural:narrow", procedural_narrow_width=0.4).validate()
    assert procedural.parse("procedural:rooms+scattered+rooms") == "rooms+scattered+rooms"
    for bad in ("procedural:rooms+caves", "procedural:rooms+mixed", "procedural:rooms+"):
        with pytest.raises(ValueError, match="in the list"):
            procedural.parse(bad)


def test_a_family_list_draws_each_listed_family_by_its_share():
    rng = np.random.default_rng(0)
    names = [procedural.generate("rooms+rooms+narrow", rng).name for _ in range(600)]
    assert set(names) == {"procedural:rooms", "procedural:narrow"}
    assert abs(names.count("procedural:rooms") / 600 - 2 / 3) < 0.06  # 2/3 +- about 3 standard errors
    batch = NavBatch(EnvConfig(map="procedural:scattered+aisles"), 16)
    batch.reset(np.arange(16), np.random.default_rng(1))
    assert {batch.map_of(i).name for i in range(16)} == {"procedural:scattered", "procedural:aisles"}


def test_the_training_map_mixes_in_as_itself_and_senses_as_on_its_own():
    """`procedural:train+train+train+rooms`: about three draws in four are the `train` map itself (one object,
    its rasters shared), the rest new rooms worlds; a robot there sees and collides as on `train`."""
    assert procedural.parse("procedural:train+rooms") == "train+rooms"
    for bad, match in (("procedural:train+train", "names no procedural family"),
                       ("procedural:train+validation", "in the list"), ("procedural:train+cluttered", "in the list"),
                       ("procedural:train", "unknown procedural family")):
        with pytest.raises(ValueError, match=match):
            procedural.parse(bad)
    rng = np.random.default_rng(3)
    worlds = [procedural.generate("train+train+train+rooms", rng) for _ in range(400)]
    fixed = [w for w in worlds if w.name == "train"]
    assert {w.name for w in worlds} == {"train", "procedural:rooms"}
    assert abs(len(fixed) / 400 - 0.75) < 0.07  # 3/4 +- about 3 standard errors (0.022)
    assert all(w is fixed[0] for w in fixed)
    batch = NavBatch(EnvConfig(map="procedural:train+train+train+rooms"), 16)
    alone = NavBatch(EnvConfig(map="train"), 1)
    batch.reset(np.arange(16), np.random.default_rng(5))
    on_train = [i for i in range(16) if batch.map_of(i).name == "train"]
    assert on_train and len(on_train) < 16
    i = on_train[0]
    alone.reset(np.array([0]), np.random.default_rng(0), starts=batch.pose[i:i + 1], goals=batch.goal[i:i + 1])
    np.testing.assert_allclose(batch.ranges[i], alone.ranges[0], atol=0.05)  # the same walls (0.01 m range noise)


@pytest.mark.parametrize("family", procedural.FAMILIES)
def test_every_family_gives_worlds_with_starts_and_reachable_goals(family):
    batch = NavBatch(EnvConfig(map=f"procedural:{family}", reward="dense"), 8)
    rng = np.random.default_rng(0)
    for _ in range(3):
        batch.reset(np.arange(8), rng)
        for i in range(8):
            world = batch.map_of(i)
            assert world.name == f"procedural:{family}"
            assert world.is_clear(batch.pose[i:i + 1, 0], batch.pose[i:i + 1, 1], batch.cfg.start_clearance)[0]
            assert np.hypot(*(batch.goal[i] - batch.pose[i, :2])) >= batch.cfg.goal_min_distance
            labels = world.component_labels(batch.cfg.robot_radius + 0.05)
            (sr, gr), (sc, gc) = world.world_to_cell(np.array([batch.pose[i, 0], batch.goal[i, 0]]),
                                                     np.array([batch.pose[i, 1], batch.goal[i, 1]]))
            assert labels[sr, sc] == labels[gr, gc] != 0  # the goal is reachable for the robot


@pytest.mark.parametrize("family", ["rooms", "narrow"])
def test_rooms_and_narrow_passages_are_connected_by_construction(family):
    rng = np.random.default_rng(1)
    for _ in range(20):
        world = procedural.generate(family, rng, narrow_width=0.8)
        labels = world.component_labels(0.3)
        sizes = np.bincount(labels.ravel())[1:]
        assert sizes.max() >= 0.97 * sizes.sum()  # one component holds (nearly) all the robot's space


def test_narrow_passages_go_down_to_the_configured_width():
    rng = np.random.default_rng(2)
    for _ in range(10):
        world = procedural.generate("narrow", rng, narrow_width=0.6)
        # a 0.6 m gap lets a centre with 0.29 m clearance through, no gap is wider than 1.0 m
        through = world.component_labels(0.29)
        assert np.bincount(through.ravel())[1:].max() >= 0.97 * (through > 0).sum()
        blocked = world.component_labels(0.55)
        assert blocked.max() >= 2  # at 0.55 m clearance the partitions split the map


def test_a_new_world_every_episode_drawn_from_the_seed():
    def worlds(seed):
        batch = NavBatch(EnvConfig(map="procedural:mixed"), 4)
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(3):
            batch.reset(np.arange(4), rng)
            out.append([batch.map_of(i).segments.copy() for i in range(4)] + [batch.observations().copy()])
        return out

    a, b, c = worlds(7), worlds(7), worlds(8)
    for ea, eb in zip(a, b):
        for x, y in zip(ea, eb):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][0], a[1][0])  # env 0's world changed between episodes
    assert not np.array_equal(a[0][0], a[0][1])  # envs 0 and 1 are in different worlds
    assert not all(np.array_equal(x, y) for x, y in zip(a[0][:4], c[0][:4]))
    families = {NavBatch(EnvConfig(map="procedural:mixed"), 1).map.name}
    batch = NavBatch(EnvConfig(map="procedural:mixed"), 16)
    batch.reset(np.arange(16), np.random.default_rng(0))
    families |= {batch.map_of(i).name for i in range(16)}
    assert len(families) >= 3  # mixed draws several families


def test_each_robot_senses_and_collides_with_its_own_world():
    cfg = EnvConfig(map="procedural:mixed", range_noise_std=0.0, reward="sparse", slam_enabled=False)
    batch = NavBatch(cfg, 6)
    rng = np.random.default_rng(3)
    batch.reset(np.arange(6), rng)
    for i in range(6):
        world = batch.map_of(i)
        pose = batch.pose[i:i + 1]
        alone, _ = cast_rays(pose[:, :2], pose[:, 2:3] + batch.beam_angles[None], world.segments, world.circles, cfg.range_max)
        np.testing.assert_allclose(batch.ranges[i], alone[0], atol=1e-5)
    # drive everyone straight ahead until they hit something: a collision happens where that world has a wall
    for _ in range(200):
        _, data = batch.step(np.tile([[1.0, 0.0]], (6, 1)).astype(np.float32), rng)
        hit = np.flatnonzero(data["collided"])
        for i in hit:
            world = batch.map_of(i)
            from zenav.common.lidar import distance_to_obstacles

            assert distance_to_obstacles(batch.pose[i:i + 1, :2], world.segments, world.circles)[0] < cfg.robot_radius
        if hit.size:
            return
    pytest.fail("nobody hit anything driving straight for 20 s")


def test_check_env_on_procedural_worlds_with_movers_and_the_run_records_the_family():
    from gymnasium.utils.env_checker import check_env

    from zenav.deploy.runconfig import load_run_config

    env = gym.make("zenav/Nav-v0", map="procedural:mixed", movers=3, accel_limits=True, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=False)
    cfg = load_run_config(None, map="procedural:rooms")
    assert cfg.to_dict()["map"] == "procedural:rooms" and cfg.env_config().map == "procedural:rooms"


def test_segment_gap_on_hand_made_segments():
    gap = procedural._segment_gap
    a = np.array
    assert gap(a([0, 0]), a([2, 0]), a([1, -1]), a([1, 1])) == 0.0  # crossing
    assert gap(a([0, 0]), a([2, 0]), a([0, 1]), a([2, 1])) == pytest.approx(1.0)  # parallel, 1 m apart
    assert gap(a([0, 0]), a([2, 0]), a([3, 0]), a([5, 0])) == pytest.approx(1.0)  # in line, end to end
    assert gap(a([0, 0]), a([2, 0]), a([1, 0.5]), a([1, 3])) == pytest.approx(0.5)  # a T short of touching
    assert gap(a([0, 0]), a([2, 0]), a([2, 0]), a([2, 2])) == pytest.approx(0.0)  # an L's corner


def test_stubs_have_free_ends_and_keep_apart():
    rng = np.random.default_rng(4)
    returns = 0
    for _ in range(40):
        data = {"walls": [], "rectangles": [], "circles": []}
        procedural._stubs(data, rng)
        walls = [(np.array(w[:2]), np.array(w[2:])) for w in data["walls"]]
        assert 3 <= len(walls) <= 14 and 3 <= len(data["circles"]) + len(data["rectangles"]) <= 6
        for a, b in walls:
            assert 0.8 - 1e-9 <= np.hypot(*(b - a)) <= 4.0 + 1e-9
            assert np.all((np.r_[a, b] >= 0) & (np.r_[a, b] <= procedural.SIZE))
        # pieces that share an end are one stub and its return; any other two are at least 0.7 m apart
        for i, (a, b) in enumerate(walls):
            for c, d in walls[i + 1:]:
                joined = any(np.allclose(p, q) for p in (a, b) for q in (c, d))
                returns += joined
                assert joined or procedural._segment_gap(a, b, c, d) >= 0.7 - 1e-9
        # a free end: an end off the outer wall and shared with no other piece, at least 0.7 m from all others
        free = [p for a, b in walls for p in (a, b)
                if 0.0 < p.min() and p.max() < procedural.SIZE
                and sum(np.allclose(p, q) for c, d in walls for q in (c, d)) == 1]
        assert len(free) >= 3
    assert returns >= 20  # about two stubs in five end in a return: ~40 in 40 worlds


def test_mixed_draws_the_four_families_it_always_drew():
    rng = np.random.default_rng(5)
    names = {procedural.generate("mixed", rng).name for _ in range(300)}
    assert names == {f"procedural:{f}" for f in procedural.MIXED_FAMILIES}
    assert "stubs" in procedural.FAMILIES and "stubs" not in procedural.MIXED_FAMILIES
    assert procedural.generate("train+stubs", np.random.default_rng(0)).name in ("train", "procedural:stubs")

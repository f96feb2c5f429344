"""Goals behind obstacles (`EnvConfig.goal_detour_share`): the detour raster on hand-made maps, the sampler, its flags."""

import math
import textwrap

import numpy as np
import pytest

from zenav.common.env import make_config
from zenav.common.map_stats import grid_detours
from zenav.common.maps import load_map
from zenav.common.sim import NavBatch
from zenav.deploy.cli import _run_config, build_parser
from zenav.deploy.runconfig import load_run_config
from zenav.common.config import ConfigError

WALL = """
    zenav_map: 1
    bounds: [0, 0, 10, 4]
    walls:
      - [5.0, 0.0, 5.0, 3.0]
"""
"""A 10 x 4 m room cut by a wall from the bottom to 1 m below the top: the right half is reached round its end."""


def wall_map(tmp_path):
    path = tmp_path / "wall.yaml"
    path.write_text(textwrap.dedent(WALL))
    return load_map(path)


def cell_value(m, raster, x, y):
    r, c = m.world_to_cell(np.array([x]), np.array([y]))
    return float(raster[r[0], c[0]])


def test_an_open_room_has_no_detour_at_any_distance(tmp_path):
    path = tmp_path / "open.yaml"
    path.write_text("zenav_map: 1\nbounds: [0, 0, 8, 8]\n")
    m = load_map(path)
    detour = grid_detours(m, (1.0, 1.0), 0.35)
    reach = np.isfinite(detour)
    assert reach.mean() > 0.8
    # the 8-connected path in the open is the octile distance itself (up to 8 % longer than the straight line)
    assert np.abs(detour[reach]).max() < 1e-9


def test_the_detour_round_a_wall_end_is_the_geometric_one(tmp_path):
    m = wall_map(tmp_path)
    detour = grid_detours(m, (2.0, 1.0), 0.35)
    # same side of the wall: nothing in the way
    assert abs(cell_value(m, detour, 4.0, 1.0)) < 1e-9
    # behind it: round the end (5, 3) with 0.35 m clearance, 2 * hypot(3, 2.35) = 7.62 m against 6 m in the open,
    # so 1.62 m in continuous space; the raster's two legs at 38 degrees are up to 4.3 % longer than straight
    behind = cell_value(m, detour, 8.0, 1.0)
    geometric = 2 * math.hypot(3.0, 2.35) - 6.0
    assert geometric - 0.05 < behind < geometric + 0.4
    # no path through the wall's own cells
    assert np.isinf(cell_value(m, detour, 5.0, 1.0))


def goals_after_resets(cfg, m, n, seed=0):
    batch = NavBatch(cfg, n, m)
    batch.reset(np.arange(n), np.random.default_rng(seed))
    return batch


def test_every_detour_goal_is_behind_the_wall_far_enough_and_clear(tmp_path):
    m = wall_map(tmp_path)
    cfg = make_config(map="train", goal_detour_share=1.0, goal_detour_min=1.0)
    batch = goals_after_resets(cfg, m, 64)
    for start, goal in zip(batch.pose[:, :2], batch.goal):
        detour = cell_value(m, grid_detours(m, tuple(start), cfg.goal_clearance), *goal)
        if start[0] < 4.0:  # from well left of the wall, a goal 1 m behind obstacles exists: it must be one
            assert math.isfinite(detour) and detour >= cfg.goal_detour_min
        assert bool(m.is_clear(goal[:1], goal[1:], cfg.goal_clearance)[0])
        assert math.hypot(*(goal - start)) >= cfg.goal_min_distance


def test_the_share_of_detour_goals_follows_the_setting(tmp_path):
    m = wall_map(tmp_path)

    def share(value, seed):
        cfg = make_config(map="train", goal_detour_share=value, goal_detour_min=1.0, start_clearance=0.45)
        batch = goals_after_resets(cfg, m, 400, seed)
        hits = [cell_value(m, grid_detours(m, tuple(s), cfg.goal_clearance), *g) >= 1.0
                for s, g in zip(batch.pose[:, :2], batch.goal)]
        return float(np.mean(hits))

    uniform, half = share(0.0, 1), share(0.5, 1)
    # uniform goals: a goal is 1 m behind the wall only when start and goal lie on its two sides and low enough
    assert 0.1 < uniform < 0.5
    # half the goals redrawn behind obstacles (when the start has any): 0.5 + 0.5 * uniform, give or take the
    # starts close to the wall's end with no such goal; 400 draws, so +-0.1 is about four standard errors (0.025)
    assert half == pytest.approx(0.5 + 0.5 * uniform, abs=0.1)
    assert half > uniform + 0.2


def test_share_zero_draws_the_same_episodes_as_before(tmp_path):
    m = wall_map(tmp_path)
    a = goals_after_resets(make_config(map="train"), m, 32, seed=5)
    b = goals_after_resets(make_config(map="train", goal_detour_share=0.0, goal_detour_min=3.0), m, 32, seed=5)
    np.testing.assert_array_equal(a.goal, b.goal)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_given_goals_are_kept_whatever_the_share(tmp_path):
    # evaluations pass the map's fixed goals: the sampler must not touch them
    m = wall_map(tmp_path)
    batch = NavBatch(make_config(map="train", goal_detour_share=1.0), 2, m)
    starts = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0]])
    goals = np.array([[3.0, 1.0], [4.0, 2.0]])
    batch.reset(np.arange(2), np.random.default_rng(0), starts=starts, goals=goals)
    np.testing.assert_array_equal(batch.goal, goals)


def test_a_room_with_no_detour_keeps_uniform_goals(tmp_path):
    path = tmp_path / "open.yaml"
    path.write_text("zenav_map: 1\nbounds: [0, 0, 6, 6]\n")
    m = load_map(path)
    batch = goals_after_resets(make_config(map="train", goal_detour_share=1.0), m, 16)
    assert np.all(np.hypot(*(batch.goal - batch.pose[:, :2]).T) >= 1.0)
    assert np.all(m.is_clear(batch.goal[:, 0], batch.goal[:, 1], 0.35))


def test_a_closed_pocket_never_gets_a_goal(tmp_path):
    # the box's inside has clearance but no path from outside: an infinite detour, never a long one
    path = tmp_path / "pocket.yaml"
    path.write_text(textwrap.dedent("""
        zenav_map: 1
        bounds: [0, 0, 10, 4]
        walls:
          - [6.5, 0.0, 6.5, 3.5]
          - [6.5, 3.5, 10.0, 3.5]
    """))
    m = load_map(path)
    batch = NavBatch(make_config(map="train", goal_detour_share=1.0, goal_detour_min=0.5), 64, m)
    batch.reset(np.arange(64), np.random.default_rng(0), starts=np.tile([1.0, 2.0, 0.0], (64, 1)))
    assert np.all(batch.goal[:, 0] < 6.5)


def test_procedural_detour_goals_are_reachable():
    # a goal no path reaches scores an infinite detour; it must never be taken for a long one
    cfg = make_config(map="procedural:mixed", goal_detour_share=1.0, goal_detour_min=1.0)
    batch = NavBatch(cfg, 24)
    batch.reset(np.arange(24), np.random.default_rng(3))
    connect = min(cfg.goal_clearance, cfg.robot_radius + 0.05)
    detours = []
    for i in range(24):
        world = batch.map_of(i)
        detours.append(cell_value(world, grid_detours(world, tuple(batch.pose[i, :2]), connect), *batch.goal[i]))
    assert all(math.isfinite(d) for d in detours)
    assert np.mean(np.array(detours) >= 1.0) > 0.7  # most worlds have goals behind something


@pytest.mark.parametrize("key,value", [("goal_detour_share", 1.5), ("goal_detour_share", -0.1), ("goal_detour_min", -1.0)])
def test_bad_settings_are_named(key, value):
    with pytest.raises(ValueError, match=key):
        make_config(map="train", **{key: value}).validate()


def test_the_flags_reach_the_run_config():
    args = build_parser().parse_args(["train", "--goal-detour-share", "0.5", "--goal-detour-min", "1.5", "--accel-limits"])
    cfg = _run_config(args)
    assert cfg.env.goal_detour_share == 0.5 and cfg.env.goal_detour_min == 1.5 and cfg.env.accel_limits
    assert load_run_config(None).env.goal_detour_share == 0.0  # the default: uniform goals, the paper's


def test_a_flag_beats_the_toml_and_bad_values_are_config_errors(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text("[env]\ngoal_detour_share = 0.25\nmovers = 2\n")
    cfg = load_run_config(toml, env_flags={"goal_detour_share": 0.75})
    assert cfg.env.goal_detour_share == 0.75 and cfg.env.movers == 2
    with pytest.raises((ConfigError, ValueError), match="goal_detour_share"):
        load_run_config(None, env_flags={"goal_detour_share": 2.0})
    with pytest.raises(ConfigError, match="--map"):
        load_run_config(None, env_flags={"map": "cluttered"})

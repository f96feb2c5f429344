"""Map difficulty statistics (common/map_stats.py) on hand-made maps, and the built-in `rooms` map."""

import dataclasses
import json
import math
import textwrap

import numpy as np
import pytest
import torch

from zenav.common.map_stats import grid_distances, map_difficulty, straight_line_clear
from zenav.common.maps import BUILTIN_MAPS, load_map
from zenav.common.sim import EnvConfig


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_empty_square_all_straight_ratio_near_one(tmp_path):
    m = load_map(write(tmp_path, "square.yaml", """
        zenav_map: 1
        bounds: [0, 0, 6, 6]
        start: [1.0, 1.0, 0]
        goals: [[5.0, 1.0], [1.0, 5.0], [5.0, 5.0], [3.0, 4.5]]
    """))
    d = map_difficulty(m)
    assert d["straight_line_share"] == 1.0 and d["unreachable"] == 0
    # axis-aligned and diagonal goals: the 8-connected path is the straight line (to a cell)
    straight = np.array([4.0, 4.0, 4 * math.sqrt(2), math.hypot(2.0, 3.5)])
    assert d["mean_straight"] == pytest.approx(straight.mean())
    # the off-axis goal is at most 8.2 % longer on the grid; every path within a cell or two
    assert 1.0 - 1e-6 <= d["path_ratio"] <= 1.03
    assert d["longest_path"] == pytest.approx(4 * math.sqrt(2), abs=0.08)
    assert d["segments"] == 4 and d["circles"] == 0 and d["free_area"] == 1.0


def test_wall_between_start_and_goal(tmp_path):
    # a wall x = 3 from y = 0 to y = 4 in a 6 x 6 room; start (1, 1), goal (5, 1): no straight line,
    # the way round passes the wall's end with 0.25 m clearance: (1, 1) -> (3, 4.25) -> (5, 1)
    m = load_map(write(tmp_path, "wall.yaml", """
        zenav_map: 1
        bounds: [0, 0, 6, 6]
        walls: [[3.0, 0.0, 3.0, 4.0]]
        start: [1.0, 1.0, 0]
        goals: [[5.0, 1.0]]
    """))
    d = map_difficulty(m)
    assert d["straight_line_share"] == 0.0
    taut = 2 * math.hypot(2.0, 3.25)  # 7.63 m, the Euclidean string round the inflated wall end
    # the 8-connected (octile) length of the same two legs, dx = 2, dy = 3.25 (+ a raster cell at the end):
    # (dy - dx) + sqrt(2) dx each = 8.26 m; the grid also rounds the end cap a little
    octile = 2 * ((3.30 - 2.0) + math.sqrt(2) * 2.0)
    assert d["mean_path"] == pytest.approx(octile, rel=0.03)
    assert d["mean_path"] > taut
    assert d["path_ratio"] == pytest.approx(d["mean_path"] / 4.0)
    assert d["path_ratio"] > 1.8
    # with the wall shorter than the robot's clearance above the line, the straight line is free
    assert straight_line_clear(m, (1.0, 5.0), np.array([[5.0, 5.0]]), 0.25).tolist() == [True]


def test_unreachable_goal_is_counted_not_averaged(tmp_path):
    m = load_map(write(tmp_path, "split.yaml", """
        zenav_map: 1
        bounds: [0, 0, 6, 6]
        walls: [[3.0, 0.0, 3.0, 6.0]]
        start: [1.0, 1.0, 0]
        goals: [[5.0, 1.0], [1.0, 5.0]]
    """))
    d = map_difficulty(m)
    assert d["unreachable"] == 1 and d["mean_path"] == pytest.approx(4.0, abs=0.05)
    assert np.isinf(grid_distances(m, (1.0, 1.0), 0.25)[m.world_to_cell(5.0, 1.0)])


def test_validation_numbers_match_docs_world():
    # docs/WORLD.md: validation's mean straight 6.11 m, mean path 6.99 m, ratio 1.15, longest 12.3 m
    d = map_difficulty(load_map("validation"))
    assert d["mean_straight"] == pytest.approx(6.11, abs=0.01)
    assert d["mean_path"] == pytest.approx(6.99, abs=0.05)
    assert d["path_ratio"] == pytest.approx(1.15, abs=0.01)
    assert d["longest_path"] == pytest.approx(12.3, abs=0.1)


def test_rooms_map_loads_reachable_and_harder_than_cluttered():
    assert "rooms" in BUILTIN_MAPS and "rooms-dynamic" in BUILTIN_MAPS
    m = load_map("rooms")
    cfg = EnvConfig()
    assert m.start is not None and m.goals is not None and len(m.goals) == 64
    assert m.is_clear(np.array([m.start[0]]), np.array([m.start[1]]), cfg.start_clearance)[0]
    assert m.is_clear(m.goals[:, 0], m.goals[:, 1], cfg.goal_clearance).all()
    reach = m.reachable_from(m.start[:2], cfg.goal_clearance)
    assert reach[m.world_to_cell(m.goals[:, 0], m.goals[:, 1])].all()
    d = map_difficulty(m)
    assert d["unreachable"] == 0
    assert d["straight_line_share"] <= 0.5
    c = map_difficulty(load_map("cluttered"))
    assert d["straight_line_share"] < c["straight_line_share"] and d["path_ratio"] > c["path_ratio"]
    dyn = load_map("rooms-dynamic")
    assert dyn.movers is not None and np.array_equal(dyn.goals, m.goals)


@pytest.mark.parametrize("map_name", ["rooms", "rooms-dynamic"])
def test_eval_runs_on_rooms(map_name, tmp_path):
    from zenav.actors.evaluate import evaluate
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.checkpoint import save_checkpoint
    from zenav.learner.config import algo_config

    torch.set_num_threads(1)
    algorithm = make_algorithm(algo_config("sac", "small", hidden=(32, 32), bf16=False))
    ckpt = tmp_path / "latest.pt"
    save_checkpoint(ckpt, algorithm=algorithm, counters={"version": 1, "env_steps": 10},
                    config={"env": dataclasses.asdict(EnvConfig(max_steps=20))})
    evaluate(ckpt, map_name, 2, tmp_path / "eval", seed=0)
    episodes = json.loads((tmp_path / "eval" / "episodes.json").read_text())
    assert len(episodes) == 2
    assert np.allclose([e["goal"] for e in episodes], load_map("rooms").goals[:2])

"""`zenav eval`: files and fields, metrics recomputable from trajectories, and clear errors for bad input."""

import dataclasses
import json
import math
import textwrap

import numpy as np
import pytest
import torch

from zenav.actors.evaluate import EvalError, evaluate
from zenav.common.maps import load_map
from zenav.common.sim import EnvConfig
from zenav.learner.algorithms import make_algorithm
from zenav.learner.checkpoint import save_checkpoint
from zenav.learner.config import algo_config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.set_num_threads(1)
    algorithm = make_algorithm(algo_config("sac", "small", hidden=(32, 32), bf16=False))
    path = tmp_path_factory.mktemp("ckpt") / "latest.pt"
    save_checkpoint(path, algorithm=algorithm, counters={"version": 3, "env_steps": 1234},
                    config={"env": dataclasses.asdict(EnvConfig(max_steps=60))})
    return path


def test_eval_writes_every_file_and_field(checkpoint, tmp_path):
    summary = evaluate(checkpoint, "sparse", 8, tmp_path, seed=0)
    episodes = json.loads((tmp_path / "episodes.json").read_text())
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert len(episodes) == 8 and summary["episodes"] == 8 and meta["episodes"] == 8
    assert meta["algo"] == "sac" and meta["map"] == "sparse" and meta["train_steps"] == 1234
    csv_rows = (tmp_path / "episodes.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 1 + 8
    for ep in episodes:
        for key in ("goal", "outcome", "steps", "time", "path_length", "lin_jerk", "ang_jerk", "return", "trajectory"):
            assert key in ep
        traj = ep["trajectory"]
        assert len(traj["x"]) == ep["steps"] + 1 and len(traj["v"]) == ep["steps"]
        assert ep["time"] == pytest.approx(ep["steps"] * 0.1)
        # another tool can recompute the path length from the trajectory alone
        assert ep["path_length"] == pytest.approx(float(np.hypot(np.diff(traj["x"]), np.diff(traj["y"])).sum()))
        assert ep["outcome"] in ("success", "collision", "timeout")
        assert ep["outcome"] != "timeout" or ep["steps"] == 60
        assert math.isclose(sum(ep["reward_terms"].values()), ep["return"], rel_tol=1e-6, abs_tol=1e-6)
    np.testing.assert_allclose([ep["goal"] for ep in episodes], load_map("sparse").goals[:8])  # the shipped goal list


def test_a_users_map_gets_seeded_goals(checkpoint, tmp_path):
    room = tmp_path / "room.yaml"
    room.write_text("bounds: [0, 0, 5, 5]\ncircles: [{center: [2.5, 2.5], radius: 0.3}]\n")
    evaluate(checkpoint, str(room), 6, tmp_path / "a", seed=3)
    evaluate(checkpoint, str(room), 6, tmp_path / "b", seed=3)
    goals_a = [e["goal"] for e in json.loads((tmp_path / "a" / "episodes.json").read_text())]
    goals_b = [e["goal"] for e in json.loads((tmp_path / "b" / "episodes.json").read_text())]
    assert goals_a == goals_b
    assert json.loads((tmp_path / "a" / "meta.json").read_text())["goals"] == "sampled with seed 3"


def test_checkpoint_from_another_observation_layout(tmp_path):
    algorithm = make_algorithm(algo_config("td3", "small", hidden=(16, 16), bf16=False), obs_dim=30)
    path = tmp_path / "other.pt"
    save_checkpoint(path, algorithm=algorithm, counters={"version": 1}, config={"env": {}})
    with pytest.raises(EvalError, match="another observation layout"):
        evaluate(path, "sparse", 4, tmp_path / "out")


def test_goal_list_that_does_not_match_the_map(checkpoint, tmp_path):
    room = tmp_path / "room.yaml"
    room.write_text(textwrap.dedent("""
        bounds: [0, 0, 5, 5]
        rectangles: [{center: [3.5, 3.5], size: [1.0, 1.0]}]
        start: [1.0, 1.0, 0]
        goals: [[2.0, 1.0], [3.5, 3.5]]
    """))
    with pytest.raises(EvalError, match="not in free space"):
        evaluate(checkpoint, str(room), 2, tmp_path / "out")


def test_more_episodes_than_the_map_ships(checkpoint, tmp_path):
    with pytest.raises(EvalError, match="ships 64 goals"):
        evaluate(checkpoint, "sparse", 65, tmp_path / "out")


def test_corrupt_or_missing_checkpoint(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(EvalError, match="not a readable checkpoint"):
        evaluate(bad, "sparse", 4, tmp_path / "out")
    with pytest.raises(EvalError, match="no such checkpoint"):
        evaluate(tmp_path / "missing.pt", "sparse", 4, tmp_path / "out")


def test_eval_with_env_overrides_warns_and_records_them(checkpoint, tmp_path, caplog):
    import logging

    from zenav.actors.evaluate import prepare

    with caplog.at_level(logging.WARNING, logger="zenav.eval"):
        evaluate(checkpoint, "sparse", 4, tmp_path, env_overrides={"robot_radius": 0.105, "slam.resolution": 0.05})
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "differ from training" in warned and "robot_radius: 0.25 -> 0.105" in warned
    assert "slam.resolution: 0.1 -> 0.05" in warned and "map" not in warned.split("training:")[1]
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["env"]["robot_radius"] == 0.105 and meta["env"]["slam"]["resolution"] == 0.05
    assert meta["env"]["max_steps"] == 60  # everything else stays as trained
    assert meta["env_overrides"] == {"robot_radius": 0.105, "slam.resolution": 0.05}
    _, _, cfg, *_ = prepare(checkpoint, "sparse", 1, env_overrides={"robot_radius": 0.105})
    assert cfg.robot_radius == 0.105


@pytest.mark.parametrize("overrides, message", [
    ({"robot_radus": 0.1}, "unknown setting.*robot_radus"),
    ({"robot_radius": -1.0}, "robot_radius must be positive"),
    ({"robot_radius": "big"}, "robot_radius: expected float"),
    ({"reward": "dnse"}, "unknown reward 'dnse'"),
    ({"lidar.beams": 3}, "no such env setting"),
])
def test_bad_env_overrides_are_clear_errors(checkpoint, tmp_path, overrides, message):
    with pytest.raises(EvalError, match=message):
        evaluate(checkpoint, "sparse", 2, tmp_path, env_overrides=overrides)


def test_cli_eval_env_flag(checkpoint, tmp_path, capsys):
    from zenav.deploy.cli import main

    assert main(["eval", "--checkpoint", str(checkpoint), "--map", "sparse", "--episodes", "2", "--out", str(tmp_path),
                 "--env", "robot_radius=0.105", "--env", "range_noise_std=0"]) == 0
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["env"]["robot_radius"] == 0.105 and meta["env"]["range_noise_std"] == 0.0
    assert main(["eval", "--checkpoint", str(checkpoint), "--out", str(tmp_path), "--env", "robot_radius=big"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_zero_goals_is_a_clear_error(checkpoint):
    from zenav.actors.evaluate import load_policy, run_episodes

    policy, _ = load_policy(checkpoint)
    with pytest.raises(EvalError, match="at least one goal"):
        run_episodes(policy, EnvConfig(max_steps=60), load_map("sparse"), (1.0, 1.0, 0.0), np.zeros((0, 2)), seed=0)


def test_each_goal_is_straight_or_detour_and_the_summary_counts_each(checkpoint, tmp_path, capsys):
    from zenav.deploy.cli import main

    room = tmp_path / "room.yaml"
    room.write_text(textwrap.dedent("""
        bounds: [0, 0, 6, 6]
        rectangles: [{center: [3.0, 3.0], size: [1.0, 1.0]}]
        start: [1.0, 1.0, 0]
        goals: [[5.0, 1.0], [5.0, 5.0], [1.0, 5.0], [4.2, 3.0]]
    """))
    # the diagonal to (5, 5) runs through the block, the line to (4.2, 3) clips its corner (it crosses
    # x = 3.5 at y = 2.56, inside the block); the other two run 1 m from the outer walls
    assert main(["eval", "--checkpoint", str(checkpoint), "--map", str(room), "--episodes", "4", "--out", str(tmp_path)]) == 0
    episodes = json.loads((tmp_path / "episodes.json").read_text())
    assert [ep["route"] for ep in episodes] == ["straight", "detour", "straight", "detour"]
    by_route = json.loads((tmp_path / "summary.json").read_text())["by_route"]
    for route, indices in (("straight", (0, 2)), ("detour", (1, 3))):
        outcomes = [episodes[i]["outcome"] for i in indices]
        assert by_route[route]["episodes"] == 2
        assert by_route[route]["counts"] == {o: outcomes.count(o) for o in ("success", "collision", "timeout")}
        assert by_route[route]["success_rate"] == outcomes.count("success") / 2
    rows = (tmp_path / "episodes.csv").read_text().strip().splitlines()
    assert rows[0].endswith(",route") and [row.rsplit(",", 1)[1] for row in rows[1:]] == [ep["route"] for ep in episodes]
    straight = by_route["straight"]["counts"]
    assert f"straight {straight['success']}/2 ({straight['collision']} collisions" in capsys.readouterr().out

"""`zenav eval` with several checkpoints: the same goals for each, per-goal counts that match each
policy's own evaluation, the concentration statistic on hand-made cases, and the refusals."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from zenav.actors.evaluate import EvalError, evaluate
from zenav.common.sim import EnvConfig
from zenav.deploy.cli import main
from zenav.deploy.experiment.goal_failures import concentration, evaluate_across
from zenav.learner.algorithms import make_algorithm
from zenav.learner.checkpoint import save_checkpoint
from zenav.learner.config import algo_config


def _checkpoint(path, seed, **env):
    torch.manual_seed(seed)
    algorithm = make_algorithm(algo_config("sac", "small", hidden=(32, 32), bf16=False, seed=seed))
    save_checkpoint(path, algorithm=algorithm, counters={"version": 1, "env_steps": 100},
                    config={"env": dataclasses.asdict(EnvConfig(max_steps=40, **env))})
    return path


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("ckpts")
    return [_checkpoint(folder / f"p{seed}.pt", seed) for seed in (0, 1, 2)]


def test_all_failures_on_one_goal_are_concentrated_and_spread_ones_are_not():
    one_goal = np.zeros((5, 10), dtype=bool)
    one_goal[:, 3] = True  # every policy fails goal 3 and only it
    c = concentration(one_goal, shuffles=500)
    assert c["worst_goals"] == 1 and c["failures"] == 5 and c["share"] == 1.0
    # at random, five single failures on ten goals rarely pile up: the worst goal gets 2 of 5 in the median
    assert c["random_median"] == pytest.approx(0.4) and c["p"] < 0.01
    spread = np.eye(10, dtype=bool)  # policy i fails goal i: every goal failed once, the least concentrated there is
    c = concentration(spread, shuffles=200)
    assert c["share"] == pytest.approx(0.1) and c["p"] == 1.0  # no random draw is less concentrated
    assert concentration(np.zeros((3, 64), dtype=bool))["share"] is None  # no failure: nothing to place
    assert concentration(np.zeros((3, 64), dtype=bool))["worst_goals"] == 7  # the worst tenth of 64 goals, rounded up


def test_the_counts_per_goal_are_each_policys_own_evaluation(checkpoints, tmp_path):
    result = evaluate_across(checkpoints, "sparse", 8, tmp_path / "across", log=lambda line: None, shuffles=100)
    own = [[e["outcome"] for e in json.loads((evaluate(c, "sparse", 8, tmp_path / f"own{i}") and
                                              (tmp_path / f"own{i}" / "episodes.json")).read_text())]
           for i, c in enumerate(checkpoints)]
    assert result["outcomes"] == own  # the same goals, the same deterministic episodes as `zenav eval` alone
    with (tmp_path / "across" / "goals.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8
    for g, row in enumerate(rows):
        column = [own[p][g] for p in range(3)]
        assert int(row["policies"]) == 3
        assert [int(row[o]) for o in ("success", "collision", "timeout")] == [column.count(o) for o in ("success", "collision", "timeout")]
        assert row["route"] in ("straight", "detour")
    with (tmp_path / "across" / "policies.csv").open() as fh:
        per_policy = list(csv.DictReader(fh))
    assert [int(p["success"]) for p in per_policy] == [o.count("success") for o in own]
    assert result["always_reached"] == sum(all(own[p][g] == "success" for p in range(3)) for g in range(8))
    assert (tmp_path / "across" / "goals.png").stat().st_size > 5000


def test_refusals_one_checkpoint_other_goals_and_video(checkpoints, tmp_path, capsys):
    with pytest.raises(EvalError, match="at least two checkpoints"):
        evaluate_across(checkpoints[:1], "sparse", 8, tmp_path / "a")
    room = tmp_path / "room.yaml"  # a map that ships no goals: they are sampled with the env's clearances
    room.write_text("bounds: [0, 0, 6, 6]\ncircles: [{center: [3, 3], radius: 0.4}]\n")
    other = _checkpoint(tmp_path / "other.pt", 3, goal_clearance=0.6)
    with pytest.raises(EvalError, match="other start or goals"):
        evaluate_across([checkpoints[0], other], str(room), 6, tmp_path / "b", log=lambda line: None)
    argv = ["eval", "--map", "sparse", "--episodes", "4", "--out", str(tmp_path / "c")]
    assert main([*argv, "--checkpoint", str(checkpoints[0]), "--checkpoint", str(checkpoints[1]), "--video", "1"]) == 2
    assert "single --checkpoint" in capsys.readouterr().err
    assert main([*argv, "--checkpoint", str(checkpoints[0]), "--checkpoint", str(checkpoints[1])]) == 0
    printed = capsys.readouterr().out
    assert "[2/2]" in printed and "sparse: 2 policies, 4 goals" in printed and "goals.csv, policies.csv" in printed

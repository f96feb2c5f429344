"""`zenav export`: ONNX Runtime equals the torch policy, policy.json says what the policy expects,
TorchScript loads, and the drive side runs without torch."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from zenav.common.sim import EnvConfig
from zenav.deploy.cli import main
from zenav.deploy.robot.export import config_digest, torch_greedy
from zenav.deploy.robot.runtime import ExportedPolicy, PolicyFileError
from zenav.learner.algorithms import make_algorithm
from zenav.learner.checkpoint import save_checkpoint
from zenav.learner.config import algo_config

COMMITTED = Path(__file__).parent / "data" / "robot_policy"


@pytest.fixture(scope="module", params=["sac", "td3"])
def exported(request, tmp_path_factory):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    algorithm = make_algorithm(algo_config(request.param, "small", bf16=False))  # the small profile: [128, 128]
    root = tmp_path_factory.mktemp(request.param)
    config = {"env": dataclasses.asdict(EnvConfig(robot_radius=0.2))}
    save_checkpoint(root / "latest.pt", algorithm=algorithm, counters={"version": 7, "env_steps": 4321}, config=config)
    assert main(["export", "--checkpoint", str(root), "--out", str(root / "export")]) == 0
    return root, config


def observations(n: int, seed: int = 0) -> np.ndarray:
    """n observations over the whole observation box (sectors and distance in [0, 1], the rest in [-1, 1])."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1.0, 1.0, (n, 25)).astype(np.float32)
    obs[:, :22] = np.abs(obs[:, :22])
    obs[:, 23] = np.abs(obs[:, 23])
    return obs


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated")
def test_onnx_runtime_equals_torch_on_10000_observations(exported):
    root, _ = exported
    run_torch, _ = torch_greedy(root / "latest.pt")
    policy = ExportedPolicy.load(root / "export")
    obs = observations(10_000)
    diff = np.abs(policy.act(obs) - run_torch(obs)).max()
    assert diff <= 1e-5
    scripted = torch.jit.load(str(root / "export" / "policy.torchscript.pt"))
    with torch.inference_mode():
        assert np.abs(scripted(torch.from_numpy(obs)).numpy() - run_torch(obs)).max() <= 1e-6


def test_the_actor_checkpoint_holds_the_actor_alone_and_acts_like_latest(exported):
    from zenav.actors.evaluate import load_policy
    from zenav.common.policy_file import read_checkpoint

    root, _ = exported
    small = root / "export" / "policy.pt"
    assert set(read_checkpoint(small)) <= {"policy", "algo", "counters", "config"}  # no critics, optimisers, replay
    assert small.stat().st_size < (root / "latest.pt").stat().st_size / 2
    full, full_config = load_policy(root / "latest.pt")
    alone, alone_config = load_policy(small)
    obs = observations(500, seed=3)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(alone.act(obs, "greedy", rng), full.act(obs, "greedy", rng))
    assert alone_config["counters"]["env_steps"] == full_config["counters"]["env_steps"] == 4321
    assert json.loads((root / "export" / "policy.json").read_text())["files"]["checkpoint"] == "policy.pt"


def test_policy_json_describes_the_policy(exported):
    root, config = exported
    meta = json.loads((root / "export" / "policy.json").read_text())
    assert meta["files"] == {"onnx": "policy.onnx", "torchscript": "policy.torchscript.pt", "checkpoint": "policy.pt"}
    lidar = meta["observation"]["lidar"]
    assert (lidar["num_sectors"], lidar["num_beams"], lidar["fov_deg"], lidar["range_max"]) == (21, 63, 180.0, 5.0)
    assert meta["observation"]["goal_distance"]["scale"] == 10.0
    assert meta["observation"]["goal_bearing"]["scale"] == pytest.approx(math.pi)
    assert (meta["action"]["v_max"], meta["action"]["w_max"]) == (1.0, pytest.approx(math.pi / 2))
    dynamics = meta["robot"].pop("dynamics")
    assert meta["robot"] == {"radius": 0.2, "goal_tolerance": 0.3, "control_period_s": 0.1,
                             "kinematics": "unicycle, constant (v, w) over each control period"}
    assert dynamics["accel_limits"] is False and dynamics["lin_accel"] == pytest.approx(0.3)  # the model it trained with
    assert meta["training"]["config_sha256"] == config_digest(config)
    assert (meta["training"]["policy_version"], meta["training"]["env_steps"]) == (7, 4321)
    assert meta["input"]["shape"] == ["batch", 25] and meta["output"]["shape"] == ["batch", 2]
    spec = ExportedPolicy.load(root / "export").spec
    assert (spec.robot_radius, spec.v_max, spec.obs_dim) == (0.2, 1.0, 25)


def test_the_committed_policy_loads_and_acts():
    policy = ExportedPolicy.load(COMMITTED)
    actions = policy.act(observations(100))
    assert actions.shape == (100, 2) and actions.dtype == np.float32 and np.all(np.abs(actions) <= 1.0)
    v, w = policy.to_velocity(np.array([1.0, -1.0]))
    assert (v, w) == (1.0, pytest.approx(-math.pi / 2))
    assert policy.to_velocity(np.array([-1.0, 0.0])) == (0.0, 0.0)
    assert (COMMITTED / "policy.onnx").stat().st_size < 1_000_000


def test_bad_export_directories_are_clear_errors(tmp_path):
    with pytest.raises(PolicyFileError, match="no such file"):
        ExportedPolicy.load(tmp_path)
    (tmp_path / "policy.json").write_text('{"format": "other"}')
    with pytest.raises(PolicyFileError, match="not a zenav-policy"):
        ExportedPolicy.load(tmp_path)
    meta = json.loads((COMMITTED / "policy.json").read_text())
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="policy.onnx: no such file"):
        ExportedPolicy.load(tmp_path)


def test_the_drive_side_needs_no_torch():
    code = ("import sys; import zenav.deploy.cli, zenav.deploy.robot.drive, zenav.deploy.robot.sim_robot; "
            "from zenav.deploy.robot.runtime import ExportedPolicy; "
            f"ExportedPolicy.load({str(COMMITTED)!r}).act([0.5] * 25); "
            "assert 'torch' not in sys.modules, 'torch was imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_sim_robot_can_simulate_the_robot_an_export_was_trained_with(exported):
    from zenav.deploy.robot.sim_robot import SimRobotConfig, env_config

    root, _ = exported
    env = env_config(SimRobotConfig(policy=str(root / "export")))
    assert (env.robot_radius, env.num_beams, env.fov_deg, env.range_max, env.dt) == (0.2, 63, 180.0, 5.0, 0.1)
    assert env_config(SimRobotConfig()).robot_radius == 0.25  # without one: the training defaults


def test_export_of_something_that_is_not_a_checkpoint_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "latest.pt").write_bytes(b"not a checkpoint")
    assert main(["export", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err


def test_the_downloadable_policy_gives_its_committed_evaluation(tmp_path):
    """docs/results/policies/sac-dense: policy.pt evaluated again on `rooms` (64.1%: the test map that tells
    policies apart best) drives to the same outcomes
    as its committed episodes.csv (goal by goal; one flip is allowed for float differences between CPUs),
    and the ONNX file acts like the torch actor."""
    import csv

    from zenav.actors.evaluate import evaluate, load_policy

    folder = Path(__file__).resolve().parents[1] / "docs" / "results" / "policies" / "sac-dense"
    with (folder / "eval" / "rooms" / "episodes.csv").open() as fh:
        committed = [row["outcome"] for row in csv.DictReader(fh)]
    summary = evaluate(folder / "policy.pt", "rooms", len(committed), tmp_path / "rooms", seed=0)
    with (tmp_path / "rooms" / "episodes.csv").open() as fh:
        again = [row["outcome"] for row in csv.DictReader(fh)]
    assert len(again) == len(committed) == 64
    assert sum(a != b for a, b in zip(again, committed)) <= 1
    assert abs(summary["counts"]["success"] - committed.count("success")) <= 1
    policy, _ = load_policy(folder / "policy.pt")
    obs = observations(2000, seed=5)
    onnx_actions = ExportedPolicy.load(folder).act(obs)
    assert np.abs(onnx_actions - policy.act(obs, "greedy", np.random.default_rng(0))).max() <= 1e-5

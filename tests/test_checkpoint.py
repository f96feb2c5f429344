"""Checkpoints: round trip, atomic write under a simulated crash, refusal of diverged or mismatched state."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from zenav.common.types import TransitionBatch, WeightsMessage
from zenav.learner import checkpoint as ckpt
from zenav.learner.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint
from zenav.learner.replay import ReplayBuffer


@dataclasses.dataclass
class FakeConfig:
    algo: str = "sac"
    hidden: tuple[int, ...] = (4,)
    batch_size: int = 8
    device: str = "cpu"


class FakeAlgorithm:
    """The Algorithm contract's state half: a linear layer, an optimiser step counter, a config."""

    def __init__(self, name: str = "sac", **config) -> None:
        self.name = name
        self.config = FakeConfig(algo=name, **config)
        torch.manual_seed(0)
        self.net = torch.nn.Linear(3, self.config.hidden[0])
        self.num_updates = 0

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "num_updates": self.num_updates, "config": dataclasses.asdict(self.config)}

    def weights_message(self, version: int, delivered: bool = False) -> WeightsMessage:
        state = {k: v.detach().numpy().copy() for k, v in self.net.state_dict().items()}
        return WeightsMessage(version, state, {"algo": self.name, "obs_dim": 3, "act_dim": 2, "hidden": list(self.config.hidden)})

    def load_state_dict(self, state: dict) -> None:
        if state["config"]["hidden"] != self.config.hidden:
            raise ValueError("hidden sizes differ")
        self.net.load_state_dict(state["net"])
        self.num_updates = state["num_updates"]


def filled_replay() -> ReplayBuffer:
    replay = ReplayBuffer(16, 3, 2, seed=5)
    n = 20
    replay.add(
        TransitionBatch(
            obs=np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32),
            actions=np.zeros((n, 2), np.float32),
            rewards=np.arange(n, dtype=np.float32),
            next_obs=np.ones((n, 3), np.float32),
            terminations=np.zeros(n, bool),
            truncations=np.zeros(n, bool),
        )
    )
    return replay


def test_round_trip_restores_algorithm_replay_counters_and_rng(tmp_path: Path):
    algo = FakeAlgorithm()
    with torch.no_grad():
        algo.net.weight.fill_(0.25)
    algo.num_updates = 7
    replay = filled_replay()
    np.random.seed(11)
    path = save_checkpoint(tmp_path / "latest.pt", algorithm=algo, counters={"updates": 7}, config={"run": "x"}, replay=replay)
    expected_np = np.random.rand()

    loaded = load_checkpoint(path)
    assert loaded["algo"] == "sac" and loaded["config"] == {"run": "x"}
    fresh, fresh_replay = FakeAlgorithm(), ReplayBuffer(16, 3, 2, seed=0)
    counters = restore(loaded, fresh, fresh_replay)
    assert counters == {"updates": 7}
    assert fresh.num_updates == 7 and torch.equal(fresh.net.weight, algo.net.weight)
    assert np.random.rand() == expected_np  # global numpy RNG restored
    np.testing.assert_array_equal(fresh_replay.sample(8).rewards, replay.sample(8).rewards)
    assert not list(tmp_path.glob("*.tmp"))  # no temp file left behind


def test_crash_during_replace_keeps_old_checkpoint(tmp_path: Path, monkeypatch):
    path = tmp_path / "latest.pt"
    algo = FakeAlgorithm()
    save_checkpoint(path, algorithm=algo, counters={"updates": 1}, config={})
    before = path.read_bytes()

    def crash(src, dst):
        raise OSError("simulated crash")

    monkeypatch.setattr(ckpt.os, "replace", crash)
    algo.num_updates = 2
    with pytest.raises(CheckpointError, match="simulated crash; the previous checkpoint is kept"):
        save_checkpoint(path, algorithm=algo, counters={"updates": 2}, config={})
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert load_checkpoint(path)["counters"] == {"updates": 1}
    assert sorted(os.listdir(tmp_path)) == ["latest.pt"]  # temp file cleaned up


def test_diverged_state_never_overwrites_latest(tmp_path: Path):
    path = tmp_path / "latest.pt"
    algo = FakeAlgorithm()
    save_checkpoint(path, algorithm=algo, counters={"updates": 1}, config={})
    with torch.no_grad():
        algo.net.bias[0] = float("nan")
    with pytest.raises(CheckpointError, match="non-finite.*net.bias"):
        save_checkpoint(path, algorithm=algo, counters={"updates": 2}, config={})
    assert load_checkpoint(path)["counters"] == {"updates": 1}


def test_mismatched_algo_is_refused_naming_both(tmp_path: Path):
    path = save_checkpoint(tmp_path / "latest.pt", algorithm=FakeAlgorithm("td3"), counters={}, config={})
    with pytest.raises(CheckpointError, match=r"'td3'.*'sac'"):
        restore(load_checkpoint(path), FakeAlgorithm("sac"))


def test_mismatched_config_is_refused_naming_both(tmp_path: Path):
    path = save_checkpoint(tmp_path / "latest.pt", algorithm=FakeAlgorithm(batch_size=8), counters={}, config={})
    with pytest.raises(CheckpointError, match=r"batch_size: checkpoint 8 vs now 16"):
        restore(load_checkpoint(path), FakeAlgorithm(batch_size=16))
    # the device is where it runs, not what it learned: resuming on another device is fine
    restore(load_checkpoint(path), FakeAlgorithm(batch_size=8, device="cuda"))


def test_missing_and_corrupt_files_give_clear_errors(tmp_path: Path):
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "nope.pt")
    good = save_checkpoint(tmp_path / "latest.pt", algorithm=FakeAlgorithm(), counters={}, config={})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(truncated)
    other = tmp_path / "other.pt"
    torch.save({"hello": 1}, other)
    with pytest.raises(CheckpointError, match="not a zenav learner checkpoint"):
        load_checkpoint(other)


def test_loading_a_crafted_checkpoint_runs_no_code(tmp_path: Path) -> None:
    """A pickle that would call os.system on load is refused: checkpoints load with weights_only=True."""
    import subprocess
    import sys

    from zenav.actors.evaluate import EvalError, load_policy

    evil, marker = tmp_path / "latest.pt", tmp_path / "pwned"
    script = ("import os, sys, torch\n"
              "class Evil:\n"
              "    def __reduce__(self):\n"
              "        return (os.system, ('touch ' + sys.argv[2],))\n"
              "torch.save({'format_version': 1, 'algo': 'sac', 'algorithm': {}, 'policy': Evil()}, sys.argv[1])\n")
    subprocess.run([sys.executable, "-c", script, str(evil), str(marker)], check=True, timeout=120)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(evil)
    with pytest.raises(EvalError, match="not a readable checkpoint"):
        load_policy(evil)
    assert not marker.exists()

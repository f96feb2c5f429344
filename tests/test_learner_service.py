"""The learner service with fakes for the transport: accounting, weight versions, ratio gating, divergence, resume.

Plus the metrics logger, and one short run with the real small-profile SAC.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from zenav.common.types import EpisodeSummary, ReplaySample, SenderRestart, StopReason, TransitionBatch, WeightsMessage
from zenav.learner.algorithms import BadBatchError, DivergenceError
from zenav.learner.checkpoint import load_checkpoint
from zenav.learner.metrics_log import MetricsLogger, read_metrics
from zenav.learner.replay import ReplayBuffer
from zenav.learner.service import Learner, LearnerServiceConfig

OBS, ACT, BATCH = 3, 2, 4


@dataclasses.dataclass
class FakeAlgoConfig:
    algo: str = "fake"
    batch_size: int = BATCH
    learning_starts: int = 0


class FakeAlgorithm:
    """Counts updates; raises DivergenceError at update `diverge_at`, BadBatchError at those in `bad_at`."""

    name = "fake"

    def __init__(self, config: FakeAlgoConfig | None = None, diverge_at: int | None = None, bad_at: tuple[int, ...] = ()):
        self.config = config or FakeAlgoConfig()
        self.num_updates = 0
        self.calls = 0
        self.param = torch.zeros(2)
        self.diverge_at, self.bad_at = diverge_at, bad_at
        self.sample_shapes: set[tuple[int, ...]] = set()

    def update(self, batch: ReplaySample) -> dict[str, float]:
        self.calls += 1
        self.sample_shapes.add(batch.obs.shape)
        if self.calls in self.bad_at:
            raise BadBatchError("non-finite input")
        if self.calls == self.diverge_at:
            raise DivergenceError("qf1_loss is nan")
        self.num_updates += 1
        self.param += 1
        return {"qf1_loss": 1.0 / self.num_updates}

    def weights_message(self, version: int, delivered: bool = False) -> WeightsMessage:
        return WeightsMessage(version, {"param": self.param.numpy().copy()}, {"algo": self.name})

    def greedy_action(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), ACT), np.float32)

    def state_dict(self) -> dict:
        return {"param": self.param.clone(), "num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        self.param = state["param"].clone()
        self.num_updates = state["num_updates"]


class FakeStream:
    def __init__(self) -> None:
        self.items: list = []

    def push(self, sender: str, version: int, payload) -> None:
        self.items.append((sender, version, payload))

    def drain(self, max_items: int | None = None):
        n = len(self.items) if max_items is None else max_items
        out, self.items = self.items[:n], self.items[n:]
        return out

    def close(self) -> None:
        pass


class FakeWeights:
    def __init__(self) -> None:
        self.messages: list[WeightsMessage] = []

    def publish(self, msg: WeightsMessage) -> None:
        self.messages.append(msg)

    def close(self) -> None:
        pass


class FakeCredits:
    def __init__(self) -> None:
        self.published: list[dict[str, int]] = []

    def publish_credits(self, credits: dict[str, int]) -> None:
        self.published.append(dict(credits))

    def close(self) -> None:
        pass


def batch(n: int, nan_rows: tuple[int, ...] = (), obs_dim: int = OBS) -> TransitionBatch:
    obs = np.random.default_rng(n).normal(size=(n, obs_dim)).astype(np.float32)
    rewards = np.ones(n, np.float32)
    rewards[list(nan_rows)] = np.nan
    return TransitionBatch(obs, np.zeros((n, ACT), np.float32), rewards, obs.copy(), np.zeros(n, bool), np.zeros(n, bool))


def make_learner(tmp_path: Path, algorithm=None, capacity: int = 1000, logger=None, **service) -> tuple[Learner, FakeStream, FakeWeights, FakeCredits]:
    defaults = dict(min_replay_size=8, samples_per_insert_tolerance=2, max_updates_per_step=1000, weights_every=3,
                    checkpoint_every_s=0, log_every=1000, log_every_s=1e9)
    cfg = LearnerServiceConfig(**{**defaults, **service})
    algorithm = algorithm or FakeAlgorithm()
    stream, weights, credits = FakeStream(), FakeWeights(), FakeCredits()
    learner = Learner(algorithm.config, cfg, algorithm, ReplayBuffer(capacity, OBS, ACT), stream, weights, credits, logger, tmp_path)
    return learner, stream, weights, credits


def test_every_transition_is_accounted_for(tmp_path: Path):
    learner, stream, _, _ = make_learner(tmp_path)
    stream.push("a", 0, batch(10, nan_rows=(2, 5)))
    stream.push("b", 0, batch(7))
    stream.push("a", 0, batch(3, obs_dim=OBS + 1))  # malformed: wrong obs width
    stream.push("b", 0, [EpisodeSummary(1.0, 5, "success", 2.0, {"r_vel": 0.5}, 0)])
    stream.push("c", 0, batch(4, nan_rows=(0, 1, 2, 3)))
    learner.step()
    status = json.loads(json.dumps(learner.status()))  # JSON-able
    senders = status["senders"]
    for stats in senders.values():
        assert stats["received"] == stats["inserted"] + stats["dropped"]
    assert senders["a"] == {**senders["a"], "received": 13, "inserted": 8, "dropped": 5, "batches": 2, "rejected_batches": 1}
    assert senders["b"]["inserted"] == 7 and senders["b"]["episodes"] == 1
    assert senders["c"]["dropped"] == 4
    assert len(learner.replay) == learner.replay.inserted == 15
    assert status["env_steps"] == 24
    assert status["rejected_rows"] == 9 and status["rejected_batches"] == 1
    assert status["recent_success_rate"] == 1.0


def test_weight_versions_start_at_zero_and_increase(tmp_path: Path):
    learner, stream, weights, _ = make_learner(tmp_path, weights_every=3)
    learner.step()
    assert [m.version for m in weights.messages] == [0]  # actors can begin before any update
    for _ in range(10):
        stream.push("a", 0, batch(4))
        learner.step()
    versions = [m.version for m in weights.messages]
    assert versions == list(range(len(versions)))
    assert versions[-1] == learner.updates // 3 == learner.version
    # each version carries the weights after version * weights_every updates
    assert [float(m.state["param"][0]) for m in weights.messages] == [3.0 * v for v in versions]


def test_updates_gated_by_the_ratio(tmp_path: Path):
    # batch 4, one update per transition: samples_per_insert 4, window [32 - 8, 32 + 8] samples
    learner, stream, _, credits = make_learner(tmp_path, min_replay_size=8, samples_per_insert_tolerance=2)
    stream.push("a", 0, batch(7))
    learner.step()
    assert learner.updates == 0  # below the minimum replay size
    stream.push("a", 0, batch(1))
    learner.step()
    assert learner.updates == 2  # diff 32 -> 28 -> 24; a third would go below 24
    assert credits.published[-1] == {"a": 12}  # allowance floor((40 + 8) / 4) - 8 = 4
    learner.step()
    assert learner.updates == 2  # no new data, no update
    stream.push("a", 0, batch(1))
    learner.step()
    assert learner.updates == 3
    for _ in range(50):
        stream.push("a", 0, batch(5))
        learner.step()
    # one update per transition after the first 8, within the tolerance of 2
    assert abs(learner.updates - (learner.replay.inserted - 8)) <= 2
    assert learner.algorithm.sample_shapes == {(BATCH, OBS)}


def test_a_non_finite_loss_skips_that_update_and_training_goes_on(tmp_path: Path):
    algorithm = FakeAlgorithm(diverge_at=7)
    learner, stream, _, _ = make_learner(tmp_path, algorithm=algorithm, max_updates=12)
    for _ in range(10):
        stream.push("a", 0, batch(4))
    status = learner.run(threading.Event())
    assert status["stop_reason"] == "max_updates" and status["updates"] == 12
    assert status["divergence"]["skipped_updates"] == 1 and status["divergence"]["rollbacks"] == 0
    assert algorithm.calls == 13


class AlwaysDiverging(FakeAlgorithm):
    """Diverges on every update from call `start` on; good again once rolled back `cured_after` times."""

    def __init__(self, start: int, cured_after: int | None = None) -> None:
        super().__init__()
        self.start, self.cured_after, self.loads = start, cured_after, 0

    def update(self, batch: ReplaySample) -> dict[str, float]:
        self.calls += 1
        if self.calls >= self.start and (self.cured_after is None or self.loads < self.cured_after):
            self.param += float("nan")  # the weights are poisoned too: only a rollback helps
            raise DivergenceError("qf1_loss is nan")
        self.num_updates += 1
        self.param += 1
        return {"qf1_loss": 1.0}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.loads += 1


def test_repeated_divergence_rolls_back_to_the_last_good_state(tmp_path: Path):
    algorithm = AlwaysDiverging(start=6, cured_after=1)
    learner, stream, weights, _ = make_learner(tmp_path, algorithm=algorithm, max_updates=10, good_state_every=4,
                                               divergence_skip_limit=3)
    for _ in range(10):
        stream.push("a", 0, batch(4))
    status = learner.run(threading.Event())
    assert status["stop_reason"] == "max_updates" and status["updates"] == 10
    assert status["divergence"] == {**status["divergence"], "skipped_updates": 3, "rollbacks": 1}
    assert algorithm.loads == 1 and torch.isfinite(algorithm.param).all()
    # the state of update 4, then updates 6 to 10 (update 5's effect went with the rollback; the counter keeps it)
    assert float(algorithm.param[0]) == 4 + 5
    assert all(np.isfinite(m.state["param"]).all() for m in weights.messages)


def test_divergence_that_rollbacks_cannot_cure_stops_run_and_keeps_last_good_checkpoint(tmp_path: Path):
    algorithm = AlwaysDiverging(start=7)
    learner, stream, _, _ = make_learner(tmp_path, algorithm=algorithm, checkpoint_every_updates=5,
                                         divergence_skip_limit=2, max_rollbacks=2)
    for _ in range(5):
        stream.push("a", 0, batch(4))
    with pytest.raises(DivergenceError, match=r"diverged at update 7 after 2 rollbacks.*latest\.pt"):
        learner.run(threading.Event())
    saved = load_checkpoint(tmp_path / "latest.pt")
    assert saved["counters"]["updates"] == 5  # not overwritten by a final checkpoint
    assert learner.status()["stop_reason"].startswith("diverged")
    assert learner.rollbacks == 2 and learner.diverged_updates == 6


def test_bad_batches_are_counted_and_skipped(tmp_path: Path):
    learner, stream, _, _ = make_learner(tmp_path, algorithm=FakeAlgorithm(bad_at=(2,)))
    stream.push("a", 0, batch(10))
    learner.step()
    assert learner.bad_batches == 1
    assert learner.updates == learner.algorithm.num_updates == learner.algorithm.calls - 1


def test_run_stops_on_budget_writes_final_checkpoint_and_resumes(tmp_path: Path):
    learner, stream, _, _ = make_learner(tmp_path, max_updates=20, save_replay=True, weights_every=5)
    for _ in range(20):
        stream.push("a", 2, batch(4))
    status = learner.run(threading.Event())
    assert status["updates"] == 20 and "max_updates" in status["stop_reason"]
    assert status["senders"]["a"]["policy_lag"] == 4 - 2
    counters = load_checkpoint(tmp_path / "latest.pt")["counters"]
    assert (counters["updates"], counters["version"]) == (20, 4)

    resumed, _, weights, _ = make_learner(tmp_path, max_updates=20, save_replay=True, weights_every=5)
    assert resumed.resume()
    assert (resumed.updates, resumed.version, resumed.algorithm.num_updates) == (20, 4, 20)
    assert len(resumed.replay) == len(learner.replay)
    assert resumed.limiter.state_dict() == learner.limiter.state_dict()
    resumed.run(threading.Event())  # budget already spent: stops at once
    assert [m.version for m in weights.messages] == [4]  # the restored version, republished for actors


def test_credits_after_resume_count_from_this_process(tmp_path: Path):
    learner, stream, _, _ = make_learner(tmp_path, max_updates=5)
    for _ in range(10):
        stream.push("a", 0, batch(4))
    learner.run(threading.Event())
    resumed, stream, _, credits = make_learner(tmp_path)
    assert resumed.resume() and resumed.senders["a"].received == 40  # history kept for status
    stream.push("a", 0, batch(4))
    resumed.step()
    # a restarted actor counts its sent transitions from 0: its credit must not start at 40 + share
    assert credits.published[-1]["a"] == 4 + resumed.limiter.insert_allowance()


def test_a_restarted_actor_gets_credits_for_its_own_transitions_only(tmp_path: Path):
    learner, stream, _, credits = make_learner(tmp_path, samples_per_insert_tolerance=100)  # the fakes stay within their credits
    for _ in range(5):
        stream.push("a", 0, batch(4))
        stream.push("b", 0, batch(4))
        learner.step()
    assert credits.published[-1]["a"] == 20 + math.ceil(learner.limiter.insert_allowance() / 2)
    stream.push("a", 3, SenderRestart("host", 4242))  # actor "a" was killed and came back as a new process
    stream.push("a", 3, batch(2))
    learner.step()
    share = max(math.ceil(learner.limiter.insert_allowance() / 2), 1)
    # the new process has sent 2; the dead one's 20 are not its credit (it would overshoot the ratio by 20)
    assert credits.published[-1] == {"a": 2 + share, "b": 20 + share}
    a = learner.senders["a"]
    assert (a.received, a.inserted, a.credit_resets) == (22, 22, 1)  # the accounting keeps the whole history
    assert learner.rejected_batches == 0


def test_resume_without_checkpoint_returns_false(tmp_path: Path):
    learner, *_ = make_learner(tmp_path)
    assert learner.resume() is False


def test_stop_event_ends_run(tmp_path: Path):
    learner, *_ = make_learner(tmp_path)
    stop = threading.Event()
    timer = threading.Timer(0.05, stop.set)
    timer.start()
    status = learner.run(stop)
    assert status["stop_reason"] == "stop requested"
    assert learner.steps < 1000  # waited while idle instead of spinning
    assert (tmp_path / "latest.pt").exists()


def test_metrics_logger_writes_jsonl_and_tensorboard(tmp_path: Path):
    with MetricsLogger(tmp_path) as logger:
        logger.log(10, **{"train/loss": 0.5, "train/alpha": float("nan"), "bad": "text"})
        logger.log(20, **{"train/loss": float("inf")})
    records = read_metrics(tmp_path)
    assert [r["step"] for r in records] == [10, 20]
    assert records[0]["train/loss"] == 0.5 and records[0]["train/alpha"] is None and "bad" not in records[0]
    assert records[1]["train/loss"] is None
    assert list(tmp_path.glob("events.out.tfevents.*"))
    logger.log(30, x=1.0)  # after close: ignored, never raises


def test_learner_logs_training_and_episode_metrics(tmp_path: Path):
    logger = MetricsLogger(tmp_path, tensorboard=False)
    learner, stream, _, _ = make_learner(tmp_path, logger=logger, log_every=1)
    episodes = [EpisodeSummary(10.0, 20, outcome, 3.0, {"r_map": 1.0}, 0) for outcome in ("success",) * 3 + ("collision",)]
    stream.push("a", 0, episodes)
    stream.push("a", 0, batch(12))
    learner.step()
    logger.close()
    last = read_metrics(tmp_path)[-1]
    assert last["step"] == 12
    assert last["episode/success_rate"] == 0.75 and last["episode/collision_rate"] == 0.25
    assert last["episode/r_map"] == 1.0 and last["train/qf1_loss"] > 0


def test_real_small_sac_trains_and_checkpoints(tmp_path: Path):
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.config import algo_config

    cfg = algo_config("sac", "small", hidden=(32, 32), batch_size=16, learning_starts=32, n_step=1)  # one-step rows into a plain ReplayBuffer
    algorithm = make_algorithm(cfg, obs_dim=OBS, act_dim=ACT)
    stream, weights = FakeStream(), FakeWeights()
    service = LearnerServiceConfig(max_updates=10, weights_every=5, checkpoint_every_s=0, log_every_s=1e9)
    learner = Learner(cfg, service, algorithm, ReplayBuffer(1000, OBS, ACT), stream, weights, None, None, tmp_path)
    for _ in range(6):
        stream.push("a", 0, batch(16))
    status = learner.run(threading.Event())
    assert status["updates"] == 10 and algorithm.num_updates == 10
    assert [m.version for m in weights.messages] == [0, 1, 2]

    again = Learner(cfg, service, make_algorithm(cfg, obs_dim=OBS, act_dim=ACT), ReplayBuffer(1000, OBS, ACT),
                    FakeStream(), FakeWeights(), None, None, tmp_path)
    assert again.resume() and again.algorithm.num_updates == 10
    obs = np.zeros((2, OBS), np.float32)
    np.testing.assert_allclose(again.algorithm.greedy_action(obs), algorithm.greedy_action(obs))


def test_a_time_budget_ends_the_run_and_says_so_in_round_seconds(tmp_path: Path):
    now = [100.0]
    cfg = LearnerServiceConfig(max_seconds=89.99988, checkpoint_every_s=0, log_every_s=1e9)  # a launcher's start-up taken off
    learner = Learner(FakeAlgorithm().config, cfg, FakeAlgorithm(), ReplayBuffer(100, OBS, ACT), FakeStream(), FakeWeights(),
                      None, None, tmp_path, clock=lambda: now[0])
    learner.start()
    now[0] += 89.9
    assert learner.budget_reached() is None
    now[0] += 0.1
    assert learner.budget_reached() == (StopReason.MAX_SECONDS, "max_seconds 90 reached")


def test_a_step_budget_is_exact_even_with_many_frames_in_flight(tmp_path: Path):
    learner, stream, _, _ = make_learner(tmp_path, max_env_steps=50)
    for k in range(20):  # 20 frames of 16 = 320 transitions queued before the learner looks
        stream.push(f"a{k % 2}", 0, batch(16))
    learner.step()
    assert learner.env_steps == 50 and len(learner.replay) == 50
    assert learner.budget_reached() == (StopReason.MAX_ENV_STEPS, "max_env_steps 50 reached")
    status = learner.status()
    assert status["env_steps"] == 50 and status["beyond_budget"] == 270
    for stats in status["senders"].values():
        assert stats["received"] == stats["inserted"] + stats["dropped"]
    stream.push("a0", 0, batch(16))
    learner.step()
    assert learner.env_steps == 50 and learner.beyond_budget == 286


def test_service_bounds_are_checked():
    for bad in ({"max_updates": -1}, {"max_updates": 0}, {"max_env_steps": 0}, {"max_seconds": 0.0},
                {"checkpoint_every_s": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LearnerServiceConfig(**bad)


def test_credits_never_invite_actors_past_the_step_budget(tmp_path: Path):
    learner, stream, _, credits = make_learner(tmp_path, max_env_steps=40, samples_per_insert_tolerance=1000)
    stream.push("a", 0, batch(16))
    stream.push("b", 0, batch(4))
    learner.step()
    assert credits.published, "credits were published"
    last = credits.published[-1]
    assert last == {"a": 16 + 10, "b": 4 + 10}  # the 20 transitions left, shared by the two actors
    unlimited, stream2, _, credits2 = make_learner(tmp_path / "u", samples_per_insert_tolerance=1000)
    stream2.push("a", 0, batch(16))
    unlimited.step()
    assert credits2.published[-1]["a"] > 16 + 20  # without a budget the ratio alone decides


def test_a_checkpoint_labels_the_weights_it_holds_with_their_own_version(tmp_path: Path):
    learner, stream, weights, _ = make_learner(tmp_path, weights_every=3, max_updates=4)
    for _ in range(10):
        stream.push("a", 0, batch(4))
    learner.run(threading.Event())  # 4 updates: version 1 went out at update 3, then one more update
    entry = load_checkpoint(tmp_path / "latest.pt")["policy"]
    assert learner.algorithm.num_updates == 4 and float(entry["state"]["param"][0]) == 4.0  # the last update's weights
    assert entry["version"] == 2 == learner.version  # ... under a version of their own, not version 1's label
    assert [m.version for m in weights.messages][-1] == 2 and float(weights.messages[-1].state["param"][0]) == 4.0
    learner.checkpoint()  # nothing new since: no new version
    assert learner.version == 2 and load_checkpoint(tmp_path / "latest.pt")["policy"]["version"] == 2


def test_policy_snapshots_follow_the_run_clock_and_load_like_a_checkpoint(tmp_path: Path):
    from zenav.actors.evaluate import load_policy
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.config import algo_config

    now = [100.0]
    cfg = algo_config("sac", "small", hidden=(32, 32), batch_size=16, learning_starts=16, n_step=1)  # one-step rows into a plain ReplayBuffer
    algorithm = make_algorithm(cfg, obs_dim=OBS, act_dim=ACT)
    service = LearnerServiceConfig(snapshot_every_s=10, weights_every=1000, checkpoint_every_s=0, log_every_s=1e9,
                                   samples_per_insert=16)
    stream = FakeStream()
    learner = Learner(cfg, service, algorithm, ReplayBuffer(1000, OBS, ACT), stream, FakeWeights(), None, None,
                      tmp_path, clock=lambda: now[0])
    learner.start()
    for _ in range(8):  # 4 s per step: snapshots are due at 10, 20 and 30 s into the run, once each
        now[0] += 4.0
        stream.push("a", 0, batch(16))
        learner.step()
    names = sorted(p.name.split("-")[0] for p in (tmp_path / "snapshots").glob("*.pt"))
    assert names == ["s000012", "s000020", "s000032"]
    last = sorted((tmp_path / "snapshots").glob("s000032-u*.pt"))[0]
    assert last.name == f"s000032-u{learner.updates:09d}.pt"
    policy, config = load_policy(last)
    assert config["counters"]["run_seconds"] == 32.0 and config["counters"]["updates"] == learner.updates > 0
    obs = np.random.default_rng(0).uniform(0, 1, (4, OBS)).astype(np.float32)
    np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), algorithm.greedy_action(obs), atol=1e-6)
    assert policy.version == learner.version  # the snapshot's weights carry a version of their own


def test_under_policy_averaging_snapshots_checkpoints_and_the_curve_get_the_average_and_actors_the_online_actor(tmp_path: Path):
    from zenav.actors.evaluate import load_policy
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.config import algo_config

    now = [100.0]
    cfg = algo_config("sac", "small", hidden=(32, 32), batch_size=16, learning_starts=16, policy_average=0.2, n_step=1)  # one-step rows into a plain ReplayBuffer
    algorithm = make_algorithm(cfg, obs_dim=OBS, act_dim=ACT)
    service = LearnerServiceConfig(snapshot_every_s=10, weights_every=2, checkpoint_every_s=0, log_every_s=1e9,
                                   samples_per_insert=16)
    stream, weights = FakeStream(), FakeWeights()
    learner = Learner(cfg, service, algorithm, ReplayBuffer(1000, OBS, ACT), stream, weights, None, None,
                      tmp_path, clock=lambda: now[0])
    learner.start()
    for _ in range(4):
        now[0] += 4.0
        stream.push("a", 0, batch(16))
        learner.step()
    learner.checkpoint()
    snapshot = learner.snapshot()
    online = {k: v.numpy() for k, v in algorithm.actor.state_dict().items()}
    average = {k: v.numpy() for k, v in algorithm.actor_average.state_dict().items()}
    assert not all(np.array_equal(online[k], average[k]) for k in online)
    sent = weights.messages[-1]  # the actors explore with the online actor
    assert all(np.array_equal(sent.state[k], online[k]) for k in online)
    assert all(np.array_equal(learner.delivered.state[k], average[k]) for k in average)  # the learning curve's policy
    obs = np.random.default_rng(0).uniform(0, 1, (4, OBS)).astype(np.float32)
    with torch.inference_mode():
        averaged_action = algorithm.actor_average.greedy(torch.from_numpy(obs)).numpy()
    for path in (tmp_path / "latest.pt", snapshot):
        policy, _ = load_policy(path)
        np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), averaged_action, atol=1e-6)

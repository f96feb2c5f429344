"""n-step returns (AlgoConfig.n_step): the actor's windows, the wire's optional discounts, the replay's
column, the learner's checks and the algorithms' gamma^m targets."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch

from zenav.actors.actor import Actor, ActorConfig, NStepReturns
from zenav.common import codec
from zenav.common.config import ConfigError
from zenav.common.sim import EnvConfig
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample, TransitionBatch, WeightsMessage
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config
from zenav.learner.replay import ReplayBuffer, make_replay
from zenav.learner.service import Learner, LearnerServiceConfig
from learner_fakes import Publisher, Stream

RUN = "nstep"


def step_inputs(k: int, t: int, obs_dim: int = 2):
    """Observations that name their robot and step (obs[k] = [k, t]) and one action per robot."""
    obs = np.array([[robot, t] for robot in range(k)], np.float32).reshape(k, obs_dim)
    return obs, np.full((k, 1), t, np.float32)


def feed(window: NStepReturns, rewards: list[list[float]], terminated=(), truncated=()):
    """Step K robots through `rewards[t][k]`; robot k ends at step t if (t, k) is in terminated/truncated.
    Returns the rows of every step, concatenated, as a dict of columns."""
    k = len(rewards[0])
    out: list[tuple] = []
    for t, step_rewards in enumerate(rewards):
        obs, actions = step_inputs(k, t)
        next_obs, _ = step_inputs(k, t + 1)
        term = np.array([(t, robot) in terminated for robot in range(k)])
        trunc = np.array([(t, robot) in truncated for robot in range(k)])
        out.append(window.add(obs, actions, np.asarray(step_rewards, np.float32), next_obs, term, trunc))
    names = ("obs", "actions", "rewards", "next_obs", "terminations", "truncations", "discounts")
    return {name: np.concatenate([rows[i] for rows in out]) for i, name in enumerate(names)}


def test_three_step_returns_by_hand() -> None:
    rows = feed(NStepReturns(3, 0.5), [[1.0], [2.0], [3.0], [4.0], [5.0]])
    # rows start at t = 0, 1, 2; t = 3 and 4 wait for their third step
    np.testing.assert_allclose(rows["rewards"], [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3 + 0.25 * 4, 3 + 0.5 * 4 + 0.25 * 5])
    np.testing.assert_array_equal(rows["obs"][:, 1], [0, 1, 2])
    np.testing.assert_array_equal(rows["actions"][:, 0], [0, 1, 2])
    np.testing.assert_array_equal(rows["next_obs"][:, 1], [3, 4, 5])  # o_(t+3)
    np.testing.assert_allclose(rows["discounts"], [0.125] * 3)
    assert not rows["terminations"].any() and not rows["truncations"].any()


def test_termination_inside_the_window_flushes_short_rows_without_bootstrap() -> None:
    # robot 0 terminates at t = 1 (two steps in); robot 1 goes on; n = 3, gamma 0.5
    rows = feed(NStepReturns(3, 0.5), [[1.0, 10.0], [2.0, 20.0], [7.0, 30.0]], terminated={(1, 0)})
    robot = rows["obs"][:, 0]
    ended = robot == 0
    np.testing.assert_array_equal(rows["obs"][ended, 1], [0, 1])  # both of robot 0's pending rows, oldest first
    np.testing.assert_allclose(rows["rewards"][ended], [1 + 0.5 * 2, 2])  # m = 2, then m = 1
    np.testing.assert_allclose(rows["discounts"][ended], [0.25, 0.5])
    np.testing.assert_array_equal(rows["next_obs"][ended, 1], [2, 2])  # the episode's last observation
    assert rows["terminations"][ended].all() and not rows["truncations"][ended].any()
    # robot 1 is unaffected: one full 3-step row; robot 0's new episode (t = 2) is still pending
    np.testing.assert_allclose(rows["rewards"][~ended], [10 + 0.5 * 20 + 0.25 * 30])
    np.testing.assert_allclose(rows["discounts"][~ended], [0.125])


def test_truncation_inside_the_window_bootstraps_from_the_final_observation() -> None:
    window = NStepReturns(4, 0.9)
    rows = feed(window, [[1.0], [1.0], [1.0]], truncated={(2, 0)})
    np.testing.assert_allclose(rows["rewards"], [1 + 0.9 + 0.81, 1 + 0.9, 1], rtol=1e-6)
    np.testing.assert_allclose(rows["discounts"], [0.9**3, 0.9**2, 0.9], rtol=1e-6)
    np.testing.assert_array_equal(rows["next_obs"][:, 1], [3, 3, 3])
    assert rows["truncations"].all() and not rows["terminations"].any()
    assert window.count.tolist() == [0]


def test_drain_cuts_pending_rows_short_with_their_own_discounts() -> None:
    window = NStepReturns(3, 0.5)
    feed(window, [[1.0], [2.0]])  # two steps pending
    obs, actions, rewards, next_obs, term, trunc, discounts = window.drain(np.array([[0.0, 99.0]], np.float32))
    np.testing.assert_allclose(rewards, [2.0, 2.0])  # 1 + 0.5 * 2, and 2
    np.testing.assert_allclose(discounts, [0.25, 0.5])
    np.testing.assert_array_equal(next_obs[:, 1], [99, 99])
    assert not term.any() and not trunc.any() and window.count.tolist() == [0]


# ---------------------------------------------------------------- the actor


class ListSink:
    def __init__(self) -> None:
        self.batches: list[TransitionBatch] = []

    def wait_for_credit(self, timeout: float | None = None) -> bool:
        return True

    def publish_transitions(self, batch: TransitionBatch, policy_version: int) -> None:
        self.batches.append(batch)

    def publish_episodes(self, episodes) -> None:
        pass

    def close(self) -> None:
        pass


class OneWeights:
    def __init__(self, msg: WeightsMessage) -> None:
        self.msg = msg

    def fetch(self, timeout: float) -> WeightsMessage:
        return self.msg

    def latest(self) -> None:
        return None

    def close(self) -> None:
        pass


def run_actor(meta_changes: dict, steps: int, drop: tuple[str, ...] = ()) -> list[TransitionBatch]:
    """`steps` steps of a 3-robot actor on warm-up weights (version 0: seeded uniform actions, so every run
    sees the same trajectories) whose meta is changed as given; returns what it published."""
    msg = make_algorithm(algo_config("sac", "small", hidden=(8, 8))).weights_message(0)
    meta = {key: value for key, value in {**msg.meta, **meta_changes}.items() if key not in drop}
    sink = ListSink()
    actor = Actor(ActorConfig(num_envs=3, seed=4, steps_per_publish=2,
                              env=EnvConfig(slam_enabled=False, reward="sparse", max_steps=5)),
                  sink, OneWeights(msg._replace(meta=meta)))
    actor.start()
    for _ in range(steps):
        actor.step()
    actor.flush()
    actor.close()
    return sink.batches


def columns(batches: list[TransitionBatch]) -> dict[str, np.ndarray]:
    return {name: np.concatenate([getattr(b, name) for b in batches]) for name in TransitionBatch._fields[:6]}


def test_n1_rows_are_todays_one_step_rows() -> None:
    old = run_actor({}, 8, drop=("n_step", "gamma"))  # a learner from before n-step returns
    new = run_actor({"n_step": 1, "gamma": 0.9}, 8)
    assert len(old) == len(new) == 4
    for a, b in zip(old, new):
        assert a.discounts is None and b.discounts is None  # the frames an older learner reads
        for x, y in zip(a[:6], b[:6]):
            np.testing.assert_array_equal(x, y)
    # and NStepReturns itself at n = 1 would give those same rows, discount gamma
    one = columns(new)
    window = NStepReturns(1, 0.9)
    rows = window.add(one["obs"][:3], one["actions"][:3], one["rewards"][:3], one["next_obs"][:3],
                      one["terminations"][:3], one["truncations"][:3])
    for got, name in zip(rows, ("obs", "actions", "rewards", "next_obs", "terminations", "truncations")):
        np.testing.assert_array_equal(got, one[name][:3])
    np.testing.assert_allclose(rows[6], [0.9] * 3)


def reference_n_step(one: dict[str, np.ndarray], k: int, n: int, gamma: float) -> list[tuple]:
    """Brute force over one-step rows (step-major, K robots each): every row whose window closed."""
    steps = len(one["rewards"]) // k
    out = []
    for robot in range(k):
        seq = [robot + t * k for t in range(steps)]
        for i, start in enumerate(seq):
            ret, m = 0.0, 0
            for j in seq[i:i + n]:
                ret += gamma**m * float(one["rewards"][j])
                m += 1
                if one["terminations"][j] or one["truncations"][j]:
                    break
            end = seq[i + m - 1] if i + m - 1 < len(seq) else None
            closed = end is not None and (m == n or one["terminations"][end] or one["truncations"][end])
            if closed:
                out.append((robot, tuple(one["obs"][start]), round(ret, 4), tuple(one["next_obs"][end]),
                            bool(one["terminations"][end]), bool(one["truncations"][end]), round(gamma**m, 5)))
    return out


def test_actor_n_step_rows_match_a_brute_force_reference() -> None:
    one = columns(run_actor({"n_step": 1}, 14))
    batches = run_actor({"n_step": 3, "gamma": 0.9}, 14)
    assert all(b.discounts is not None for b in batches)
    got = []
    for b in batches:
        for i in range(b.size):
            robot = next(r for r in range(3) if any(np.array_equal(b.obs[i], one["obs"][r + 3 * t]) for t in range(14)))
            got.append((robot, tuple(b.obs[i]), round(float(b.rewards[i]), 4), tuple(b.next_obs[i]),
                        bool(b.terminations[i]), bool(b.truncations[i]), round(float(b.discounts[i]), 5)))
    want = reference_n_step(one, 3, 3, 0.9)
    assert len(want) >= 30
    assert one["truncations"].sum() >= 3  # max_steps 5: episodes end inside windows
    assert sorted(got) == sorted(want)


def test_bad_n_step_meta_is_refused() -> None:
    from zenav.actors.policy import Policy
    msg = make_algorithm(algo_config("sac", "small", hidden=(8, 8))).weights_message(3)
    for meta in ({"n_step": 0}, {"n_step": 10_000}, {"n_step": 2.5}, {"gamma": 1.5}, {"gamma": "x"}):
        with pytest.raises(ValueError, match="n_step|gamma"):
            Policy.from_weights(msg._replace(meta={**msg.meta, **meta}))


# ---------------------------------------------------------------- wire, replay, learner


def n_step_batch(n: int, discounts=None, rewards=None) -> TransitionBatch:
    rng = np.random.default_rng(n)
    return TransitionBatch(rng.random((n, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
                           np.ones(n, np.float32) if rewards is None else np.asarray(rewards, np.float32),
                           rng.random((n, OBS_DIM), dtype=np.float32), np.zeros(n, bool), np.zeros(n, bool),
                           None if discounts is None else np.asarray(discounts, np.float32))


def test_codec_round_trip_with_and_without_discounts() -> None:
    batch = n_step_batch(4, discounts=[0.9, 0.81, 0.729, 1.0])
    got = codec.decode(codec.encode_transitions(RUN, "a0", 0, 1, batch), RUN).payload
    assert got.discounts.dtype == np.float32
    for x, y in zip(got, batch):
        np.testing.assert_array_equal(x, y)
    plain = codec.decode(codec.encode_transitions(RUN, "a0", 1, 1, batch._replace(discounts=None)), RUN).payload
    assert plain.discounts is None  # frames without the field are one-step rows (an older actor)


@pytest.mark.parametrize("discounts, problem", [(np.ones(3, np.float32), codec.WRONG_DIMS),
                                                (np.ones(4, np.float64), codec.WRONG_DTYPE),
                                                (np.array([1, np.nan, 1, 1], np.float32), codec.NOT_FINITE)])
def test_codec_refuses_malformed_discounts(discounts, problem) -> None:
    frame = codec.encode_transitions(RUN, "a0", 0, 1, n_step_batch(4))
    raw = msgpack.unpackb(frame, raw=False)
    raw["body"]["discounts"] = {"dtype": discounts.dtype.name, "shape": list(discounts.shape), "data": discounts.tobytes()}
    with pytest.raises(codec.FrameError) as err:
        codec.decode(msgpack.packb(raw, use_bin_type=True), RUN)
    assert err.value.problem == problem


def test_replay_discount_column_and_old_states() -> None:
    buf = ReplayBuffer(8, OBS_DIM, ACT_DIM, seed=1, gamma=0.99)
    buf.add(n_step_batch(3, discounts=[0.5, 0.25, 0.125]))
    buf.add(n_step_batch(2))  # one-step rows (an older actor): discount gamma
    np.testing.assert_allclose(buf.discounts[:5], [0.5, 0.25, 0.125, 0.99, 0.99], rtol=1e-6)
    state = buf.state_dict()
    again = ReplayBuffer(8, OBS_DIM, ACT_DIM, gamma=0.99)
    again.load_state_dict(state)
    np.testing.assert_array_equal(again.discounts, buf.discounts)
    old = {key: value for key, value in state.items() if key != "discounts"}  # a checkpoint from before n-step
    again.load_state_dict(old)
    np.testing.assert_allclose(again.discounts[:5], [0.99] * 5, rtol=1e-6)
    with pytest.raises(ValueError, match="one-step"):
        ReplayBuffer(8, OBS_DIM, ACT_DIM).load_state_dict(state)
    with pytest.raises(ValueError, match="one-step"):
        ReplayBuffer(8, OBS_DIM, ACT_DIM).add(n_step_batch(2, discounts=[0.5, 0.5]))
    assert buf.sample(4).discounts.shape == (4,)
    plain = ReplayBuffer(8, OBS_DIM, ACT_DIM)
    plain.add(n_step_batch(2))
    assert plain.sample(4).discounts is None  # no column: the algorithm's own gamma, as before n-step


def test_make_replay_keeps_no_column_at_n1() -> None:
    assert make_replay(algo_config("sac", "small", n_step=1), OBS_DIM, ACT_DIM).gamma is None
    assert make_replay(algo_config("sac", "small", n_step=3, gamma=0.9), OBS_DIM, ACT_DIM).gamma == 0.9


def test_learner_accepts_honest_n_step_rows_and_drops_bad_discounts(tmp_path: Path) -> None:
    cfg = algo_config("sac", "small", hidden=(8, 8), n_step=3, batch_size=4, learning_starts=4)
    service = LearnerServiceConfig(max_abs_reward=10.0, checkpoint_every_s=0, min_replay_size=1000)
    honest = n_step_batch(4, discounts=[0.729, 0.81, 0.9, 1.0], rewards=[25.0, -25.0, 3.0, 0.0])  # > 10, < 3 x 10
    bad = n_step_batch(5, discounts=[0.0, -0.5, 1.5, 0.9, 1.0], rewards=[1, 1, 1, 31, 1])  # 31 > 3 x 10
    learner = Learner(cfg, service, make_algorithm(cfg), make_replay(cfg, OBS_DIM, ACT_DIM),
                      Stream([("a", 0, honest), ("a", 0, bad)]), Publisher(), None, None, tmp_path)
    learner.step()
    assert learner.senders["a"].inserted == 5 and learner.senders["a"].out_of_range == 4
    np.testing.assert_allclose(learner.replay.discounts[:5], [0.729, 0.81, 0.9, 1.0, 1.0], rtol=1e-6)
    with pytest.raises(ValueError, match="discount column"):
        Learner(cfg, service, make_algorithm(cfg), ReplayBuffer(2000, OBS_DIM, ACT_DIM), Stream([]), Publisher(),
                None, None, tmp_path)


def test_weights_meta_tells_actors_n_and_gamma() -> None:
    meta = make_algorithm(algo_config("td3", "small", hidden=(8, 8), n_step=3, gamma=0.95)).weights_message(0).meta
    assert (meta["n_step"], meta["gamma"]) == (3, 0.95)


@pytest.mark.parametrize("bad", [{"n_step": 0}, {"n_step": 101}, {"n_step": 3, "gamma": 0.0}])
def test_n_step_config_validation(bad) -> None:
    with pytest.raises(ConfigError, match="n_step"):
        algo_config("sac", "small", **bad)


# ---------------------------------------------------------------- the targets


def sample(seed: int, size: int = 6, discounts=None) -> ReplaySample:
    rng = np.random.default_rng(seed)
    terms = np.zeros(size, np.float32)
    terms[1] = 1.0  # one terminated row: no bootstrap whatever its discount
    return ReplaySample(rng.random((size, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (size, ACT_DIM)).astype(np.float32),
                        rng.normal(size=size).astype(np.float32), rng.random((size, OBS_DIM), dtype=np.float32), terms,
                        None if discounts is None else np.asarray(discounts, np.float32))


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_target_uses_each_rows_discount(algo: str, monkeypatch) -> None:
    algorithm = make_algorithm(algo_config(algo, "small", hidden=(8, 8), gamma=0.99, n_step=3))
    seen = {}
    original = algorithm._target

    def spy(rewards, terminations, discounts, next_value):
        seen.update(rewards=rewards.numpy(), terms=terminations.numpy(), next_value=next_value.numpy())
        seen["target"] = original(rewards, terminations, discounts, next_value).numpy()
        return torch.from_numpy(seen["target"])

    monkeypatch.setattr(algorithm, "_target", spy)
    discounts = [0.99**3, 0.99**3, 0.99**2, 0.99, 0.5, 1.0]
    algorithm.update(sample(0, discounts=discounts))
    want = seen["rewards"] + np.asarray(discounts, np.float32) * (1 - seen["terms"]) * seen["next_value"]
    np.testing.assert_allclose(seen["target"], want, rtol=1e-6)
    assert seen["target"][1] == seen["rewards"][1]  # terminated: no bootstrap


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_constant_discount_equals_that_gamma(algo: str) -> None:
    """Rows all of discount 0.81 learn exactly as a one-step learner with gamma 0.81."""
    n_step = make_algorithm(algo_config(algo, "small", hidden=(8, 8), gamma=0.9, n_step=2))
    one_step = make_algorithm(algo_config(algo, "small", hidden=(8, 8), gamma=np.float32(0.81).item()))
    for seed in range(3):
        a = n_step.update(sample(seed, discounts=np.full(6, 0.81)))
        b = one_step.update(sample(seed))
        assert a == b
    for x, y in zip(n_step.qf.parameters(), one_step.qf.parameters()):
        assert torch.equal(x, y)


def test_one_step_discounts_equal_the_old_target_exactly() -> None:
    """A discount column holding gamma gives bit-for-bit the target of no column (today's one-step path)."""
    with_column, without = (make_algorithm(algo_config("sac", "small", hidden=(8, 8))) for _ in range(2))
    for seed in range(3):
        assert with_column.update(sample(seed, discounts=np.full(6, 0.99))) == without.update(sample(seed))


# ---------------------------------------------------------------- checkpoints


def test_checkpoint_carries_the_discount_column_and_old_ones_load(tmp_path: Path) -> None:
    from zenav.learner.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint

    cfg = algo_config("sac", "small", hidden=(8, 8), n_step=3, gamma=0.9, buffer_size=16, prioritized=True)
    replay = make_replay(cfg, OBS_DIM, ACT_DIM)
    replay.add(n_step_batch(5, discounts=[0.729, 0.729, 0.81, 0.9, 0.729]))
    path = save_checkpoint(tmp_path / "latest.pt", algorithm=make_algorithm(cfg), counters={}, config={}, replay=replay)
    again = make_replay(cfg, OBS_DIM, ACT_DIM)
    restore(load_checkpoint(path), make_algorithm(cfg), again)
    np.testing.assert_array_equal(again.discounts, replay.discounts)
    np.testing.assert_array_equal(again.tree.tree, replay.tree.tree)

    # a checkpoint written before these settings existed: its config lacks them, its replay has no discounts
    old_cfg = algo_config("sac", "small", hidden=(8, 8), buffer_size=16, prioritized=False, n_step=1)  # what an old learner ran
    old_replay = make_replay(old_cfg, OBS_DIM, ACT_DIM)
    old_replay.add(n_step_batch(3))
    old = load_checkpoint(save_checkpoint(tmp_path / "old.pt", algorithm=make_algorithm(old_cfg), counters={},
                                          config={}, replay=old_replay))
    for key in ("n_step", "prioritized", "per_alpha", "per_beta", "per_beta_updates", "per_eps"):
        old["algo_config"].pop(key)
        old["algorithm"]["config"].pop(key)
    restore(old, make_algorithm(old_cfg), make_replay(old_cfg, OBS_DIM, ACT_DIM))
    with pytest.raises(CheckpointError, match="n_step: checkpoint 1 vs now 3"):  # resuming with n_step on is a new config
        restore(old, make_algorithm(dataclasses.replace(old_cfg, n_step=3)))


def test_a_resumed_run_keeps_the_n_step_it_learned_with_after_the_default_changed(tmp_path: Path) -> None:
    """A small-SAC run checkpointed with one-step targets (the default before 3-step returns) resumes with them."""
    from zenav.learner.checkpoint import CheckpointError, check_compatible, load_checkpoint, resumed_algo_settings, save_checkpoint

    then = algo_config("sac", "small", hidden=(8, 8), buffer_size=16, n_step=1)
    saved = load_checkpoint(save_checkpoint(tmp_path / "latest.pt", algorithm=make_algorithm(then), counters={}, config={}))
    with pytest.raises(CheckpointError, match="n_step: checkpoint 1 vs now 3"):  # today's default would be refused
        check_compatible(saved, make_algorithm(algo_config("sac", "small", hidden=(8, 8), buffer_size=16)))
    pinned = resumed_algo_settings(saved)
    assert pinned["n_step"] == 1 and not {"algo", "profile", "seed", "threads", "device", "bf16"} & set(pinned)
    check_compatible(saved, make_algorithm(algo_config("sac", "small", **pinned)))  # no error: the same settings

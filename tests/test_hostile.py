"""The hostile-frame matrix of docs/THREATS.md: one test per attack a peer on the data plane can make.

Each test sends what an attacker would (frames built with the codec, or raw bytes) into the same
transport code a run uses (transport/base.py is shared by both transports, so the in-process hub
exercises it; Zenoh on loopback where the path differs) and asserts two things: the process
survived or the frame was refused, and nothing reached replay, the policy or the credit gate
that should not have.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import time
from typing import Any

import msgpack
import numpy as np
import pytest

from zenav.actors.actor import Actor, ActorConfig
from zenav.actors.policy import Policy
from zenav.common import codec
from zenav.common.sim import EnvConfig
from zenav.common.types import ACT_DIM, OBS_DIM, TransitionBatch, WeightsMessage
from zenav.deploy.transport.base import LEARNER_ID
from zenav.deploy.transport.inproc import InprocHub
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config

pytestmark = pytest.mark.timeout(120)
RUN = "hostile"
HIDDEN = (16, 16)


def tiny_algorithm(algo: str = "td3") -> Any:
    return make_algorithm(dataclasses.replace(algo_config(algo, "small"), hidden=HIDDEN, batch_size=32,  # one-step rows, as the frames here
                                              learning_starts=64, bf16=False, device="cpu", n_step=1))


def as_process(frame: bytes, pid: int | None = None, host: str | None = None, **fields: Any) -> bytes:
    """The frame re-stamped as another process (or with other top-level fields): what a forger sends."""
    raw = msgpack.unpackb(frame, raw=False)
    if pid is not None:
        raw["pid"] = pid
    if host is not None:
        raw["host"] = host
    raw.update(fields)
    return msgpack.packb(raw, use_bin_type=True)


def in_range_batch(n: int, seed: int = 0) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    return TransitionBatch(rng.random((n, OBS_DIM), dtype=np.float32), rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
                           rng.uniform(-1, 1, n).astype(np.float32), rng.random((n, OBS_DIM), dtype=np.float32),
                           np.zeros(n, bool), np.zeros(n, bool))


# ---------------------------------------------------------------- weights (actor side)


@pytest.fixture
def actor_and_learner():
    hub = InprocHub(RUN, auth=None)
    algorithm = tiny_algorithm()
    _, weights_pub, _ = hub.learner_side()
    weights_pub.publish(algorithm.weights_message(160))
    sink, source = hub.actor_side("a0")
    actor = Actor(ActorConfig(actor_id="a0", num_envs=1, env=EnvConfig(slam_enabled=False, reward="sparse")), sink, source)
    actor.start()
    assert actor.version == 160
    yield hub, actor, algorithm, weights_pub
    actor.close()


def forge_weights(hub: InprocHub, msg: WeightsMessage, seq: int, **fields: Any) -> None:
    """Put a weights frame on the weights key as any peer could (the learner's identity by default)."""
    hub._set_weights(as_process(codec.encode_weights(RUN, LEARNER_ID, seq, msg), **fields))


def test_forged_weights_frame_is_logged_and_ignored(actor_and_learner) -> None:
    hub, actor, algorithm, weights_pub = actor_and_learner
    weights = actor.policy.state
    before = {k: v.copy() for k, v in weights.items()}
    wrong = {name: np.zeros((3, 3), np.float32) for name in algorithm.weights_message(161).state}
    forge_weights(hub, WeightsMessage(161, wrong, algorithm.weights_message(161).meta), seq=1)
    actor.step()  # the actor survives: no exception, one env step done
    assert actor.version == 160 and actor.policy.state is weights
    assert all(np.array_equal(before[k], v) for k, v in weights.items())
    assert sum(actor.weights_refused.values()) == 1
    weights_pub._seq = 2
    weights_pub.publish(algorithm.weights_message(162))  # the real learner's next weights still load
    actor.step()
    assert actor.version == 162


def test_oversized_hidden_sizes_are_refused_before_anything_is_allocated(actor_and_learner) -> None:
    hub, actor, algorithm, _ = actor_and_learner
    weights = actor.policy.state
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    meta = {**algorithm.weights_message(161).meta, "hidden": [16384, 16384]}  # ~1.1 GB of float32 if built
    forge_weights(hub, WeightsMessage(161, algorithm.weights_message(161).state, meta), seq=1)
    actor.step()
    peak_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert actor.version == 160 and actor.policy.state is weights and actor.policy.hidden == HIDDEN
    assert (peak_after - peak_before) < 200 * 1024  # not the 1.37 GB the unchecked rebuild allocated
    assert any("hidden" in reason for reason in actor.weights_refused)
    with pytest.raises(ValueError, match="limits|parameters"):
        Policy.check(WeightsMessage(1, {}, meta))
    with pytest.raises(ValueError, match="obs_dim"):  # dims that do not fit this actor's env
        Policy.check(WeightsMessage(1, {}, {**meta, "hidden": [16], "obs_dim": OBS_DIM + 1}), actor.limits)
    assert actor.limits.obs_dim == OBS_DIM and actor.limits.act_dim == ACT_DIM


def test_version_999999_from_the_same_learner_is_refused(actor_and_learner) -> None:
    hub, actor, algorithm, _ = actor_and_learner
    zero = algorithm.weights_message(999_999)
    zero = zero._replace(state={k: np.zeros_like(v) for k, v in zero.state.items()})
    forge_weights(hub, zero, seq=1)
    actor.step()
    assert actor.version == 160  # not loaded: policy lag stays sane
    assert actor.weights.refused.get("version_jump") == 1
    assert not all(float(np.abs(p).sum()) == 0 for p in actor.policy.state.values())
    forge_weights(hub, algorithm.weights_message(150), seq=2)  # older from the same learner: refused too
    actor.step()
    assert actor.version == 160 and actor.weights.refused.get("older") == 1


def test_a_new_learner_identity_may_restart_numbering_once_the_old_one_is_silent(actor_and_learner) -> None:
    hub, actor, algorithm, _ = actor_and_learner
    forge_weights(hub, algorithm.weights_message(3), seq=0, pid=os.getpid() + 1)  # a "restarted learner" at once
    actor.step()
    assert actor.version == 160 and actor.weights.refused.get("takeover") == 1  # the live learner keeps the actor
    actor.weights.takeover_s = 0.05  # a real restart takes seconds; here the old learner fell silent
    time.sleep(0.1)
    forge_weights(hub, algorithm.weights_message(3), seq=1, pid=os.getpid() + 1)
    actor.step()
    assert actor.version == 3


# ---------------------------------------------------------------- transitions (learner side)


@dataclasses.dataclass
class CheapConfig:
    algo: str = "cheap"
    batch_size: int = 32
    learning_starts: int = 64


class CheapAlgorithm:
    """An update that costs nothing, for tests about ingest and credits (the real ones are too slow on shared cores)."""

    name = "cheap"

    def __init__(self) -> None:
        self.config = CheapConfig()
        self.num_updates = 0

    def update(self, batch: Any) -> dict[str, float]:
        self.num_updates += 1
        return {"loss": float(np.abs(batch.obs).mean())}

    def weights_message(self, version: int, delivered: bool = False) -> WeightsMessage:
        return WeightsMessage(version, {"w": np.zeros(1, np.float32)}, {"algo": self.name})

    def state_dict(self) -> dict:
        return {"num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        self.num_updates = state["num_updates"]


def tiny_learner(hub: InprocHub, env: bool = True, algorithm: Any = None, clock: Any = time.monotonic,
                 run_dir: Any = None, **service: Any) -> Any:
    """A learner on the hub's learner side; only `run()` writes a checkpoint, so a test that runs it passes `run_dir`."""

    from zenav.learner.replay import ReplayBuffer
    from zenav.learner.service import Learner, LearnerServiceConfig

    algorithm = algorithm or tiny_algorithm()
    stream, weights, credits = hub.learner_side()
    cfg = LearnerServiceConfig(**{"checkpoint_every_s": 0, "log_every_s": 1e9, "samples_per_insert_tolerance": 16, **service})
    run_config = {"env": dataclasses.asdict(EnvConfig())} if env else {}
    return Learner(algorithm.config, cfg, algorithm, ReplayBuffer(100_000, OBS_DIM, ACT_DIM), stream, weights, credits,
                   None, run_dir or "run-dir-unused-by-step", clock=clock, run_config=run_config)


def drain_all(learner: Any, hub: InprocHub, steps: int = 200) -> None:
    """Step the learner until everything queued went through it (and once more, so its credits go out)."""
    for _ in range(steps):
        learner.step()
        if hub._frames.empty():
            return


def rows_from(learner: Any, sender: str) -> int:
    stats = learner.senders.get(sender)
    return 0 if stats is None else stats.inserted


def test_a_50_mb_frame_of_244_994_rows_is_refused_before_decode() -> None:
    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, algorithm=CheapAlgorithm())
    frame = codec.encode_transitions(RUN, "evil", 0, 0, in_range_batch(244_994))
    assert len(frame) > 50_000_000
    hub.put_raw("evil", frame)
    rows_frame = codec.encode_transitions(RUN, "evil2", 0, 0, in_range_batch(20_000))  # 4.3 MB: under the byte cap, over the row cap
    assert len(rows_frame) < learner.stream.max_frame_bytes
    hub.put_raw("evil2", rows_frame)
    drain_all(learner, hub)
    assert len(learner.replay) == 0 and learner.env_steps == 0
    counters = learner.stream.counters()
    assert counters["evil"]["frames_bad"] == {codec.OVERSIZED: 1} and counters["evil2"]["frames_bad"] == {codec.OVERSIZED: 1}


def test_3e38_rows_are_refused_and_the_learner_keeps_training() -> None:
    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, samples_per_insert_tolerance=2000, max_updates=100)  # the real TD3: finite losses throughout
    sink, _ = hub.actor_side("a0")
    poison = in_range_batch(4_000)
    poison = poison._replace(obs=np.full_like(poison.obs, 3e38), rewards=np.full_like(poison.rewards, 3e38))
    hub.put_raw("evil", codec.encode_transitions(RUN, "evil", 0, 0, poison))
    published = 0
    for _ in range(2000):
        if published == 16:
            break
        if sink.wait_for_credit(timeout=0):  # an honest actor: within its credits
            sink.publish_transitions(in_range_batch(64, seed=published), 0)
            published += 1
        drain_all(learner, hub)
    evil = learner.senders["evil"]
    assert rows_from(learner, "evil") == 0 and evil.out_of_range + evil.over_share == 4_000
    assert not (learner.replay.obs[: len(learner.replay)] > 1.01).any()
    assert len(learner.replay) == 16 * 64 and learner.updates > 0
    status = learner.status()
    assert status["out_of_range_rows"] == evil.out_of_range > 0 and status["divergence"]["skipped_updates"] == 0


def test_impersonation_with_repeated_and_jumped_sequence_numbers_is_refused() -> None:
    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, algorithm=CheapAlgorithm())
    sink, _ = hub.actor_side("a0")
    for i in range(3):
        sink.publish_transitions(in_range_batch(8, seed=i), 0)
    drain_all(learner, hub)
    forged = in_range_batch(8, seed=99)
    hub.put_raw("a0", codec.encode_transitions(RUN, "a0", 1, 0, forged))  # seq 1 again: a replay, not a restart
    hub.put_raw("a0", codec.encode_transitions(RUN, "a0", 1_000_000, 0, forged))  # far ahead
    drain_all(learner, hub)
    sink.publish_transitions(in_range_batch(8, seed=3), 0)  # the real actor's seq 3 still goes in
    drain_all(learner, hub)
    counters = learner.stream.counters()["a0"]
    assert counters["frames_bad"] == {codec.DUPLICATE: 1, codec.SEQ_JUMP: 1}
    assert counters["restarts"] == 0 and counters["frames_ok"] == 4
    assert rows_from(learner, "a0") == 32 and len(learner.replay) == 32
    assert not any(np.array_equal(learner.replay.obs[i], forged.obs[0]) for i in range(len(learner.replay)))


def test_100_000_distinct_sender_keys_keep_memory_and_status_bounded() -> None:
    import json

    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, algorithm=CheapAlgorithm())
    sink, _ = hub.actor_side("a0", initial_credit=None)
    sink.publish_transitions(in_range_batch(64), 0)
    drain_all(learner, hub)
    one_row = in_range_batch(1)
    frames = [codec.encode_transitions(RUN, f"evil-{i}", 0, 0, one_row) for i in range(100_000)]
    for start in range(0, len(frames), 2000):
        for i in range(start, start + 2000):
            hub.put_raw(f"evil-{i}", frames[i])
        drain_all(learner, hub, steps=100)
    stream_view = learner.stream.refused()
    assert stream_view["tracked_senders"] <= 1024 and stream_view["frames"][codec.TOO_MANY_SENDERS] >= 100_000 - 1024
    status = learner.status()
    assert len(status["senders"]) <= learner.cfg.new_senders_burst + 1 + 1  # the burst, a0, a token regained meanwhile
    evil_rows = sum(s.inserted for name, s in learner.senders.items() if name.startswith("evil-"))
    assert evil_rows <= learner.cfg.new_senders_burst + 2
    assert len(json.dumps(status)) < 200_000 and len(json.dumps(learner.stream.counters())) < 1_000_000
    assert len(learner._credit_received) <= learner.cfg.max_senders and len(learner.credit_publisher._credits) <= 100
    sink.publish_transitions(in_range_batch(64, seed=1), 0)  # the real actor still gets in
    drain_all(learner, hub)
    assert rows_from(learner, "a0") == 128


def test_silent_senders_are_forgotten_and_a_returning_one_keeps_its_credit_count() -> None:
    hub = InprocHub(RUN, auth=None)
    now = [0.0]
    learner = tiny_learner(hub, algorithm=CheapAlgorithm(), sender_timeout_s=10.0, clock=lambda: now[0])
    sink, _ = hub.actor_side("a0", initial_credit=None)
    for i in range(3):
        sink.publish_transitions(in_range_batch(16, seed=i), 0)
        drain_all(learner, hub)
    assert sink.sent == 48 and learner._credit_received["a0"] == 48
    now[0] = 11.0
    learner.step()
    assert "a0" not in learner.senders and learner.status()["evicted"]["senders"] == 1
    assert learner.status()["evicted"]["inserted"] == 48
    sink.publish_transitions(in_range_batch(16, seed=9), 0)  # back: its frame says it sent 48 under this learner
    drain_all(learner, hub)
    assert learner._credit_received["a0"] == 64 and learner.senders["a0"].inserted == 16


def test_one_sender_ignoring_its_credits_gets_no_more_than_its_share() -> None:
    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, algorithm=CheapAlgorithm(), samples_per_insert_tolerance=4)
    honest, _ = hub.actor_side("a0", initial_credit=1)
    greedy = 0
    for step in range(60):
        if honest.wait_for_credit(timeout=0):
            honest.publish_transitions(in_range_batch(16, seed=step), 0)
        for _ in range(10):  # the flooder sends ten frames per learner step, whatever its credits say
            hub.put_raw("flood", codec.encode_transitions(RUN, "flood", greedy, 0, in_range_batch(16, seed=1000 + greedy)))
            greedy += 1
        drain_all(learner, hub)
    flood, a0 = learner.senders["flood"], learner.senders["a0"]
    assert flood.received == greedy * 16 and flood.over_share > 0.5 * flood.received
    slack = learner.cfg.newcomer_rows + learner.cfg.credit_overshoot_rows
    assert flood.inserted <= a0.inserted + slack  # the flooder's share, not the buffer
    assert a0.over_share == 0 and a0.inserted == a0.received  # the honest actor loses nothing


# ---------------------------------------------------------------- credits (actor side)


def credits_frame(allowances: dict[str, int], seq: int = 0, **fields: Any) -> bytes:
    return as_process(codec.encode_credits(RUN, LEARNER_ID, seq, allowances), **fields)


def test_a_forged_credits_frame_cannot_lift_flow_control_for_good() -> None:
    hub = InprocHub(RUN, auth=None)
    _, _, credits = hub.learner_side()
    sink, _ = hub.actor_side("a0", initial_credit=1)
    credits.publish_credits({"a0": 64})
    sink.publish_transitions(in_range_batch(64), 0)
    assert not sink.wait_for_credit(timeout=0)  # held by the real learner
    # a made-up learner process naming a huge allowance: refused while the real learner is alive
    sink.on_credits_frame(credits_frame({"a0": 10**12}, pid=os.getpid() + 7))
    assert sink.credit.allowed == 64 and sink.sent == 64 and not sink.wait_for_credit(timeout=0)
    assert sink.credits_refused == {"takeover": 1}
    # the real learner's own identity with a huge allowance: capped at sent + max_ahead ...
    sink.on_credits_frame(credits_frame({"a0": 10**12}, seq=50))
    assert sink.credit.allowed == 64 + sink.credit.max_ahead
    # ... and the real learner's next frame puts flow control back
    credits.publish_credits({"a0": 64})
    assert sink.credit.allowed == 64 and not sink.wait_for_credit(timeout=0)
    # a sustained forgery: the actor runs ahead on forged allowances (the learner drops those rows, uncounted) ...
    for seq in range(51, 61):
        sink.on_credits_frame(credits_frame({"a0": 10**12}, seq=seq))
        sink.publish_transitions(in_range_batch(64), 0)
        sink.credit.consume(10_000)  # as if it had sent 10 000 more
    assert sink.sent > 64 + 10 * 10_000
    # ... and once it stops, the real learner governs again: held at its allowance, released by the next
    credits.publish_credits({"a0": 64})
    assert sink.sent == 64 and sink.credit.resyncs == 1 and not sink.wait_for_credit(timeout=0)
    credits.publish_credits({"a0": 128})
    assert sink.wait_for_credit(timeout=0)


def test_a_replayed_credits_frame_of_a_replaced_learner_is_refused() -> None:
    hub = InprocHub(RUN, auth=None)
    sink, _ = hub.actor_side("a0", initial_credit=1)
    sink.credit.takeover_s = 0.05
    old = credits_frame({"a0": 5_000}, pid=1111)
    sink.on_credits_frame(old)
    sink.publish_transitions(in_range_batch(64), 0)
    time.sleep(0.1)  # the old learner died; a new one takes over and rebases
    sink.on_credits_frame(credits_frame({"a0": 10}, pid=2222))
    assert sink.sent == 0 and sink.credit.allowed == 10
    time.sleep(0.1)
    sink.on_credits_frame(old)  # a captured frame of the dead learner, replayed
    assert sink.credit.allowed == 10 and sink.credits_refused == {"takeover": 1}


# ---------------------------------------------------------------- authentication (HMAC with a run key)

KEY = codec.FrameAuth(b"0123456789abcdef-run-key")
OTHER = codec.FrameAuth(b"another-run-key-of-16+")


def test_frames_without_or_with_a_wrong_tag_are_refused_before_decode() -> None:
    hub = InprocHub(RUN, auth=KEY)
    learner = tiny_learner(hub, algorithm=CheapAlgorithm())
    sink, source = hub.actor_side("a0")
    sink.publish_transitions(in_range_batch(8), 0)  # signed: accepted
    plain = codec.encode_transitions(RUN, "evil", 0, 0, in_range_batch(8))
    hub.put_raw("evil", plain)
    hub.put_raw("evil", OTHER.seal(codec.encode_transitions(RUN, "evil", 1, 0, in_range_batch(8))))
    tampered = bytearray(KEY.seal(codec.encode_transitions(RUN, "evil", 2, 0, in_range_batch(8))))
    tampered[-5] ^= 0x01
    hub.put_raw("evil", bytes(tampered))
    drain_all(learner, hub)
    assert rows_from(learner, "a0") == 8 and "evil" not in learner.senders
    assert learner.stream.counters()["evil"]["frames_bad"] == {codec.UNAUTHENTICATED: 1, codec.BAD_TAG: 2}
    # weights and credits: an unsigned forgery is refused by the actor's ends too
    assert source.fetch(timeout=1.0) is not None  # the learner's signed version 0
    hub._set_weights(codec.encode_weights(RUN, LEARNER_ID, 5, tiny_algorithm().weights_message(1)))
    assert source.latest() is None and source.refused == {codec.UNAUTHENTICATED: 1}
    sink.on_credits_frame(codec.encode_credits(RUN, LEARNER_ID, 9, {"a0": 10**9}))
    sink.on_credits_frame(OTHER.seal(codec.encode_credits(RUN, LEARNER_ID, 9, {"a0": 10**9})))
    assert sink.credits_refused == {codec.UNAUTHENTICATED: 1, codec.BAD_TAG: 1} and sink.credit.allowed != 10**9


def test_the_run_key_comes_from_the_environment_or_a_file(tmp_path, monkeypatch) -> None:
    from zenav.deploy.transport.base import resolve_auth

    monkeypatch.delenv(codec.KEY_ENV, raising=False)
    monkeypatch.delenv(codec.KEY_FILE_ENV, raising=False)
    assert resolve_auth("env") is None  # no key configured: authentication off, frames as before
    frame = codec.encode_credits(RUN, LEARNER_ID, 0, {"a0": 1})
    assert codec.unseal(frame, None) == frame and bytes(codec.unseal(KEY.seal(frame), None)) == frame
    monkeypatch.setenv(codec.KEY_ENV, "0123456789abcdef-run-key")
    assert bytes(resolve_auth("env").open(KEY.seal(frame))) == frame
    path = tmp_path / "run.key"
    path.write_bytes(b"another-run-key-of-16+\n")
    monkeypatch.setenv(codec.KEY_FILE_ENV, str(path))  # the file wins over the variable
    assert bytes(resolve_auth("env").open(OTHER.seal(frame))) == frame
    with pytest.raises(codec.FrameError) as err:
        resolve_auth("env").open(KEY.seal(frame))
    assert err.value.problem == codec.BAD_TAG
    with pytest.raises(ValueError, match="at least"):
        codec.FrameAuth(b"short")


def test_hmac_over_zenoh_on_loopback() -> None:
    """The Zenoh path: the learner's stream and the actor's ends take the key by constructor."""
    zenoh = pytest.importorskip("zenoh")
    import socket

    from zenav.common import keys
    from zenav.deploy.transport.zenoh import (ZenohCreditPublisher, ZenohTransitionSink, ZenohTransitionStream,
                                              ZenohWeightPublisher, ZenohWeightSource, make_config)

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    with zenoh.open(make_config("peer", listen=[endpoint])) as learner_session, \
            zenoh.open(make_config("peer", connect=[endpoint])) as actor_session:
        stream = ZenohTransitionStream(learner_session, RUN, auth=KEY)
        weights = ZenohWeightPublisher(learner_session, RUN, auth=KEY)
        credits = ZenohCreditPublisher(learner_session, RUN, auth=KEY)
        sink = ZenohTransitionSink(actor_session, RUN, "a0", auth=KEY)
        source = ZenohWeightSource(actor_session, RUN, retry_interval=0.1, auth=KEY)
        weights.publish(tiny_algorithm().weights_message(0))
        assert source.fetch(timeout=10.0) is not None
        deadline = time.monotonic() + 10
        items: list = []
        while time.monotonic() < deadline and not items:
            sink.publish_transitions(in_range_batch(4), 0)
            actor_session.put(keys.transitions(RUN, "evil"), codec.encode_transitions(RUN, "evil", 0, 0, in_range_batch(4)))
            items += stream.drain(timeout=0.5)
        time.sleep(0.3)
        items += stream.drain()
        assert items and all(sender == "a0" for sender, _, _ in items)
        assert wait_until(lambda: stream.counters().get("evil", {}).get("frames_bad", {}).get(codec.UNAUTHENTICATED, 0) >= 1)
        credits.publish_credits({"a0": 12_345})
        assert wait_until(lambda: sink.credit.allowed == 12_345)
        for part in (sink, source, stream, weights, credits):
            part.close()


def wait_until(predicate: Any, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


# ---------------------------------------------------------------- divergence


def test_a_real_sac_learner_fed_3e38_rows_past_the_range_check_survives(tmp_path) -> None:
    """What the 3e38 attack did before the range check: SAC's loss goes non-finite. Now the update
    is skipped (rolled back if it repeats) and the learner reaches its budget instead of exiting."""
    hub = InprocHub(RUN, auth=None)
    learner = tiny_learner(hub, env=False, algorithm=tiny_algorithm("sac"), max_abs_reward=1e39,
                           samples_per_insert_tolerance=10_000, max_updates=150, newcomer_rows=10**6, run_dir=tmp_path)
    good = in_range_batch(4_000)
    poison = in_range_batch(40)
    poison = poison._replace(obs=np.full_like(poison.obs, 3e38), next_obs=np.full_like(poison.obs, 3e38))
    learner._ingest("a0", 0, good)
    learner._ingest("evil", 0, poison)
    assert len(learner.replay) == 4_040  # no env bounds in this learner: the poison is in replay
    status = learner.run()
    assert status["stop_reason"] == "max_updates" and status["updates"] == 150
    assert status["divergence"]["skipped_updates"] > 0
    assert all(np.isfinite(t.detach().numpy()).all() for t in learner.algorithm.actor.state_dict().values())

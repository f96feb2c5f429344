"""The wire codec: round trips of each kind, and property tests that decode only ever raises FrameError."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zenav.common import codec
from zenav.common.codec import FrameError, decode
from zenav.common.types import ACT_DIM, OBS_DIM, EpisodeSummary, TransitionBatch, WeightsMessage

RUN = "run-a"
PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def make_batch(n: int = 16, seed: int = 0) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    return TransitionBatch(
        obs=rng.random((n, OBS_DIM), dtype=np.float32),
        actions=rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(size=n).astype(np.float32),
        next_obs=rng.random((n, OBS_DIM), dtype=np.float32),
        terminations=rng.random(n) < 0.2,
        truncations=rng.random(n) < 0.2,
    )


EPISODES = [
    EpisodeSummary(150.5, 320, "success", 12.25, {"r_vel": 40.0, "r_map": 3.5}, 7),
    EpisodeSummary(-100.0, 12, "collision", 0.5, {}, 8),
]
WEIGHTS = WeightsMessage(
    version=9,
    state={"fc1.weight": np.arange(800 * OBS_DIM, dtype=np.float32).reshape(800, OBS_DIM),
           "fc1.bias": np.zeros(800, np.float32), "steps": np.array(5, np.int64)},
    meta={"algo": "td3", "hidden": [800, 600]},
)


def frames() -> dict[str, bytes]:
    return {
        "transitions": codec.encode_transitions(RUN, "a0", 3, 5, make_batch()),
        "episodes": codec.encode_episodes(RUN, "a0", 1, EPISODES),
        "weights": codec.encode_weights(RUN, "learner", 2, WEIGHTS),
        "credits": codec.encode_credits(RUN, "learner", 0, {"a0": 1000, "a1": 0}),
        "heartbeat": codec.encode_heartbeat(RUN, "a0", 4, "actor", env_steps_per_s=1234.5),
    }


def tamper(data: bytes, change) -> bytes:
    """Re-pack a valid frame after `change(map)` edits it in place."""
    raw = msgpack.unpackb(data, raw=False)
    change(raw)
    return msgpack.packb(raw, use_bin_type=True)


# ---------------------------------------------------------------- round trips


def test_transitions_round_trip() -> None:
    batch = make_batch(32, seed=3)
    frame = decode(codec.encode_transitions(RUN, "a0", 7, 11, batch, extra={"note": "x"}, env_steps_per_s=99.0), RUN)
    assert (frame.kind, frame.run, frame.sender, frame.seq, frame.policy_version) == ("transitions", RUN, "a0", 7, 11)
    assert isinstance(frame.payload, TransitionBatch) and frame.payload.size == 32
    assert batch.discounts is None and frame.payload.discounts is None  # a one-step frame decodes as one
    for got, want in zip(frame.payload[:6], batch[:6]):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
    assert frame.meta["extra"] == {"note": "x"} and frame.meta["env_steps_per_s"] == 99.0
    assert frame.meta["pid"] > 0 and frame.meta["host"] and frame.meta["time"] > 0


def test_transitions_are_cast_to_canonical_dtypes() -> None:
    base = make_batch(4)  # (TransitionBatch._replace is unusable: its __len__ override breaks NamedTuple._make)
    batch = TransitionBatch(base.obs.astype(np.float64), base.actions, np.ones(4, np.float64), base.next_obs,
                            np.array([0, 1, 0, 0]), base.truncations)
    frame = decode(codec.encode_transitions(RUN, "a0", 0, 0, batch), RUN)
    assert frame.payload.rewards.dtype == np.float32 and frame.payload.terminations.dtype == np.bool_
    assert frame.payload.terminations.tolist() == [False, True, False, False]


def test_episodes_round_trip() -> None:
    frame = decode(codec.encode_episodes(RUN, "a0", 1, EPISODES), RUN)
    assert frame.payload == EPISODES and frame.policy_version == 8


def test_weights_round_trip_and_writable() -> None:
    data = codec.encode_weights(RUN, "learner", 2, WEIGHTS)
    frame = decode(data, RUN)
    assert frame.payload.version == 9 == frame.policy_version and frame.payload.meta == WEIGHTS.meta
    for name, arr in WEIGHTS.state.items():
        np.testing.assert_array_equal(frame.payload.state[name], arr)
        assert frame.payload.state[name].dtype == arr.dtype and frame.payload.state[name].flags.writeable


def test_paper_sized_weights_frame_is_about_2mb() -> None:
    state = {"l0": np.zeros((800, OBS_DIM), np.float32), "l1": np.zeros((600, 800), np.float32),
             "l2": np.zeros((ACT_DIM * 2, 600), np.float32)}
    data = codec.encode_weights(RUN, "learner", 0, WeightsMessage(1, state, {}))
    assert 1.9e6 < len(data) < 2.1e6
    assert decode(data, RUN).payload.state["l1"].shape == (600, 800)


def test_credits_and_heartbeat_round_trip() -> None:
    assert decode(frames()["credits"], RUN).payload == {"a0": 1000, "a1": 0}
    beat = decode(frames()["heartbeat"], RUN)
    assert beat.payload == {"role": "actor"} and beat.meta["env_steps_per_s"] == 1234.5


def test_encode_rejects_negative_seq_and_unknown_dtype() -> None:
    with pytest.raises(ValueError):
        codec.encode_credits(RUN, "l", -1, {})
    with pytest.raises(ValueError, match="dtype"):
        codec.encode_weights(RUN, "l", 0, WeightsMessage(0, {"x": np.zeros(2, np.complex64)}, {}))


# ---------------------------------------------------------------- specific problems


def _set_body_array(name: str, **fields):
    def change(raw):
        raw["body"][name].update(fields)
    return change


@pytest.mark.parametrize("change, problem", [
    (lambda raw: raw.update(v=2), codec.SCHEMA),
    (lambda raw: raw.update(run="other"), codec.WRONG_RUN),
    (lambda raw: raw.update(kind="nonsense"), codec.UNKNOWN_KIND),
    (lambda raw: raw.update(seq=-1), codec.BAD_SEQ),
    (lambda raw: raw.update(seq=True), codec.BAD_FIELD),
    (lambda raw: raw.pop("sender"), codec.MISSING_FIELD),
    (lambda raw: raw.update(policy_version=-5), codec.BAD_FIELD),
    (lambda raw: raw.update(time=float("nan")), codec.NOT_FINITE),
    (_set_body_array("obs", dtype="complex128"), codec.UNKNOWN_DTYPE),
    (_set_body_array("obs", dtype="object"), codec.UNKNOWN_DTYPE),
    (_set_body_array("obs", dtype="float64"), codec.SHAPE_MISMATCH),
    (_set_body_array("rewards", dtype="int32"), codec.WRONG_DTYPE),
    (_set_body_array("obs", shape=[16, OBS_DIM + 1]), codec.SHAPE_MISMATCH),
    (_set_body_array("obs", shape=[-16, OBS_DIM]), codec.SHAPE_MISMATCH),
    (_set_body_array("obs", shape=[16 * OBS_DIM]), codec.WRONG_DIMS),
    (_set_body_array("obs", shape=[OBS_DIM, 16]), codec.WRONG_DIMS),
    (_set_body_array("actions", shape=[32, 1]), codec.WRONG_DIMS),
    (_set_body_array("obs", data=b"\x00" * 7), codec.SHAPE_MISMATCH),
    (_set_body_array("rewards", shape=[8], data=b"\x00" * 32), codec.WRONG_DIMS),
    (_set_body_array("rewards", data=np.full(16, np.nan, np.float32).tobytes()), codec.NOT_FINITE),
    (_set_body_array("obs", data=np.full((16, OBS_DIM), np.inf, np.float32).tobytes()), codec.NOT_FINITE),
    (_set_body_array("terminations", data=b"\x02" * 16), codec.BAD_FIELD),
    (lambda raw: raw["body"].pop("next_obs"), codec.MISSING_FIELD),
    (lambda raw: raw.update(body=[1, 2]), codec.BAD_FIELD),
])
def test_bad_transition_frames(change, problem: str) -> None:
    with pytest.raises(FrameError) as info:
        decode(tamper(frames()["transitions"], change), RUN)
    assert info.value.problem == problem, info.value


@pytest.mark.parametrize("kind, change", [
    ("episodes", lambda raw: raw["body"][0].update(outcome="exploded")),
    ("episodes", lambda raw: raw["body"][0].update(episode_return=float("inf"))),
    ("episodes", lambda raw: raw["body"][0]["reward_terms"].update(r_map="big")),
    ("episodes", lambda raw: raw["body"][1].update(length=-3)),
    ("weights", lambda raw: raw["body"]["state"]["fc1.bias"].update(data=np.full(800, np.nan, np.float32).tobytes())),
    ("weights", lambda raw: raw["body"].update(version=3)),
    ("credits", lambda raw: raw["body"].update(a0=-1)),
    ("credits", lambda raw: raw["body"].update(a0=1.5)),
    ("heartbeat", lambda raw: raw.update(body={})),
])
def test_bad_frames_of_other_kinds(kind: str, change) -> None:
    with pytest.raises(FrameError):
        decode(tamper(frames()[kind], change), RUN)


def test_non_map_and_garbage() -> None:
    for data in (b"", b"\xc1", msgpack.packb([1, 2, 3]), msgpack.packb(7), b"\x93\x01\x02"):
        with pytest.raises(FrameError):
            decode(data, RUN)


def test_frame_error_carries_problem_and_detail() -> None:
    with pytest.raises(FrameError) as info:
        decode(tamper(frames()["credits"], lambda raw: raw.update(run="zzz")), RUN)
    assert info.value.problem == codec.WRONG_RUN and "zzz" in info.value.detail and "zzz" in str(info.value)


# ---------------------------------------------------------------- properties: only FrameError escapes


def decode_or_frame_error(data: bytes, run: str = RUN) -> codec.Frame | None:
    try:
        return decode(data, run)
    except FrameError as err:
        assert err.problem in codec.PROBLEMS
        return None


@PROPERTY
@given(st.binary(max_size=2048))
def test_random_bytes(data: bytes) -> None:
    decode_or_frame_error(data)


@PROPERTY
@given(st.sampled_from(sorted(frames())), st.data())
def test_truncations(kind: str, data) -> None:
    full = frames()[kind]
    cut = data.draw(st.integers(0, len(full) - 1))
    assert decode_or_frame_error(full[:cut]) is None


@PROPERTY
@given(st.sampled_from(["transitions", "episodes", "credits", "heartbeat"]), st.data())
def test_bit_flips(kind: str, data) -> None:
    frame = bytearray(frames()[kind])
    for _ in range(data.draw(st.integers(1, 8))):
        position = data.draw(st.integers(0, len(frame) - 1))
        frame[position] ^= 1 << data.draw(st.integers(0, 7))
    result = decode_or_frame_error(bytes(frame))
    if result is not None:  # a flip that still decodes must still satisfy every invariant
        assert result.run == RUN and result.seq >= 0
        if isinstance(result.payload, TransitionBatch):
            n = result.payload.size
            assert result.payload.obs.shape == (n, OBS_DIM) and result.payload.actions.shape == (n, ACT_DIM)
            assert all(np.isfinite(arr).all() for arr in result.payload[:4])


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=8) | st.binary(max_size=64),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@PROPERTY
@given(st.sampled_from(sorted(frames())), st.sampled_from(["v", "kind", "run", "sender", "seq", "policy_version",
                                                             "time", "host", "pid", "env_steps_per_s", "extra", "body"]),
       msgpack_values)
def test_replaced_fields(kind: str, name: str, value) -> None:
    data = tamper(frames()[kind], lambda raw: raw.update({name: value}))
    decode_or_frame_error(data)


@PROPERTY
@given(st.sampled_from(["obs", "actions", "rewards", "terminations"]),
       st.sampled_from(["dtype", "shape", "data"]), msgpack_values)
def test_replaced_array_fields(array: str, name: str, value) -> None:
    decode_or_frame_error(tamper(frames()["transitions"], _set_body_array(array, **{name: value})))


@PROPERTY
@given(st.lists(st.integers(0, 40), min_size=0, max_size=4), st.sampled_from(sorted(codec.DTYPES)))
def test_random_shapes_and_dtypes(shape: list[int], dtype: str) -> None:
    nbytes = math.prod(shape) * np.dtype(dtype).itemsize
    data = tamper(frames()["transitions"], _set_body_array("obs", dtype=dtype, shape=shape, data=b"\x00" * nbytes))
    result = decode_or_frame_error(data)
    if result is not None:
        assert dtype == "float32" and shape == [16, OBS_DIM]


@PROPERTY
@given(st.text(min_size=1, max_size=10))
def test_wrong_run_is_refused(run: str) -> None:
    result = decode_or_frame_error(frames()["transitions"], run)
    assert (result is not None) == (run == RUN)

"""The wire codec: frames <-> batches, with validation. Never imports zenoh (docs/DESIGN.md, "Frames").

A frame is one msgpack map:

    {"v": SCHEMA_VERSION, "kind": "transitions" | "episodes" | "weights" | "credits" | "heartbeat",
     "run": str, "sender": str, "seq": int >= 0 (per sender, per kind), "policy_version": int >= -1,
     "time": float (sender's wall clock, seconds), "host": str, "pid": int,
     "env_steps_per_s": float | None, "extra": {str: any}, "body": kind-specific}

and every numpy array is {"dtype": name, "shape": [ints], "data": raw little-endian bytes}.
`decode` checks all of it and raises `FrameError(problem, detail)` on anything wrong, and nothing
else: a bad frame is counted and dropped by the transport, it never reaches the replay buffer.

Decoded arrays are read-only views over the received bytes (zero copy) except weights, which are
copied once so they can go straight into torch.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import socket
import time
from pathlib import Path
from collections.abc import Mapping
from typing import Any, NamedTuple

import msgpack
import numpy as np

from zenav.common.types import ACT_DIM, OBS_DIM, OUTCOMES, EpisodeSummary, TransitionBatch, WeightsMessage

SCHEMA_VERSION = 1
"""Bumped whenever the frame layout changes; a frame with another version is refused."""

KINDS = ("transitions", "episodes", "weights", "credits", "heartbeat")

DTYPES: dict[str, np.dtype] = {
    name: np.dtype(name).newbyteorder("<")
    for name in ("float16", "float32", "float64", "bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64")
}
"""The only dtypes a frame may carry, always little-endian on the wire."""
_WIRE_NAMES = {wire: name for name, wire in DTYPES.items()}
_WIRE_OF: dict[np.dtype, np.dtype] = {}
"""dtype -> its wire dtype, filled as dtypes are met (numpy's dtype.name costs microseconds per call)."""

MAX_NDIM = 8
MAX_SEQ = 2**63 - 1
NO_POLICY = -1
"""policy_version of experience produced before any weights arrived (random warm-up)."""

# Kinds of problem a FrameError names; the transports count bad frames by these.
NOT_MSGPACK = "not_msgpack"
NOT_A_MAP = "not_a_map"
MISSING_FIELD = "missing_field"
BAD_FIELD = "bad_field"
SCHEMA = "schema_version"
WRONG_RUN = "wrong_run"
UNKNOWN_KIND = "unknown_kind"
BAD_SEQ = "bad_seq"
UNKNOWN_DTYPE = "unknown_dtype"
WRONG_DTYPE = "wrong_dtype"
SHAPE_MISMATCH = "shape_mismatch"
WRONG_DIMS = "wrong_dims"
NOT_FINITE = "not_finite"
MALFORMED = "malformed"
# Raised by transports, not by decode: a valid frame in the wrong place.
SENDER_MISMATCH = "sender_mismatch"
WRONG_KIND = "wrong_kind"
OVERSIZED = "oversized"
"""A frame over the receiver's byte or row cap (refused before its body is decoded)."""
UNAUTHENTICATED = "unauthenticated"
"""A frame without an authentication tag where the receiver has a run key."""
BAD_TAG = "bad_tag"
"""A frame whose HMAC tag does not match the receiver's run key (forged, altered or another run's key)."""
DUPLICATE = "duplicate"
"""A sequence number this sender process already used for this kind (a replay or a repeat)."""
SEQ_JUMP = "seq_jump"
"""A sequence number too far ahead of the sender's last one (an impersonation or a corrupt counter)."""
TOO_MANY_SENDERS = "too_many_senders"
"""A new sender id while the receiver already tracks as many as it keeps (status and memory stay bounded)."""
PROBLEMS = (
    NOT_MSGPACK, NOT_A_MAP, MISSING_FIELD, BAD_FIELD, SCHEMA, WRONG_RUN, UNKNOWN_KIND, BAD_SEQ,
    UNKNOWN_DTYPE, WRONG_DTYPE, SHAPE_MISMATCH, WRONG_DIMS, NOT_FINITE, MALFORMED, SENDER_MISMATCH, WRONG_KIND,
    OVERSIZED, UNAUTHENTICATED, BAD_TAG, DUPLICATE, SEQ_JUMP, TOO_MANY_SENDERS,
)


class FrameError(Exception):
    """A frame that failed validation: `problem` is one of PROBLEMS, `detail` says what exactly."""

    def __init__(self, problem: str, detail: str) -> None:
        super().__init__(f"{problem}: {detail}")
        self.problem = problem
        self.detail = detail


class Frame(NamedTuple):
    """A decoded, validated frame."""

    kind: str
    run: str
    sender: str
    seq: int
    policy_version: int
    payload: TransitionBatch | list[EpisodeSummary] | WeightsMessage | dict[str, int] | dict[str, Any]
    meta: dict[str, Any]  # time, host, pid, env_steps_per_s, extra


_HOST = socket.gethostname()


# ---------------------------------------------------------------- encoding


def _array(arr: np.ndarray, dtype: np.dtype | None = None) -> dict[str, Any]:
    """An array as {dtype, shape, data}; contiguous arrays are packed from their buffer without a copy."""
    arr = np.asarray(arr)
    given = np.dtype(dtype) if dtype is not None else arr.dtype
    wire = _WIRE_OF.get(given)
    if wire is None:
        wire = DTYPES.get(given.name)
        if wire is None:
            raise ValueError(f"dtype {arr.dtype} is not one the codec carries ({', '.join(DTYPES)})")
        _WIRE_OF[given] = wire
    arr = np.ascontiguousarray(arr, dtype=wire)
    return {"dtype": _WIRE_NAMES[wire], "shape": list(arr.shape), "data": memoryview(arr).cast("B")}


def _frame(kind: str, run: str, sender: str, seq: int, policy_version: int, body: Any,
           extra: dict[str, Any] | None, env_steps_per_s: float | None) -> bytes:
    if seq < 0:
        raise ValueError(f"seq must be >= 0, got {seq}")
    return msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "kind": kind,
            "run": run,
            "sender": sender,
            "seq": int(seq),
            "policy_version": int(policy_version),
            "time": time.time(),
            "host": _HOST,
            "pid": os.getpid(),
            "env_steps_per_s": None if env_steps_per_s is None else float(env_steps_per_s),
            "extra": dict(extra or {}),
            "body": body,
        },
        use_bin_type=True,
    )


def encode_transitions(run: str, sender: str, seq: int, policy_version: int, batch: TransitionBatch,
                       extra: dict[str, Any] | None = None, env_steps_per_s: float | None = None) -> bytes:
    """A transitions frame; arrays are cast to their canonical dtypes (float32, bool)."""
    body = {
        "obs": _array(batch.obs, DTYPES["float32"]),
        "actions": _array(batch.actions, DTYPES["float32"]),
        "rewards": _array(batch.rewards, DTYPES["float32"]),
        "next_obs": _array(batch.next_obs, DTYPES["float32"]),
        "terminations": _array(batch.terminations, DTYPES["bool"]),
        "truncations": _array(batch.truncations, DTYPES["bool"]),
    }
    if batch.discounts is not None:  # n-step rows only: a one-step frame stays what older learners read
        body["discounts"] = _array(batch.discounts, DTYPES["float32"])
    return _frame("transitions", run, sender, seq, policy_version, body, extra, env_steps_per_s)


def encode_episodes(run: str, sender: str, seq: int, episodes: list[EpisodeSummary],
                    extra: dict[str, Any] | None = None, env_steps_per_s: float | None = None) -> bytes:
    """An episodes frame; its policy_version is the newest of the episodes' (NO_POLICY if none)."""
    body = [
        {
            "episode_return": float(ep.episode_return),
            "length": int(ep.length),
            "outcome": str(ep.outcome),
            "path_length": float(ep.path_length),
            "reward_terms": {str(k): float(v) for k, v in ep.reward_terms.items()},
            "policy_version": int(ep.policy_version),
        }
        for ep in episodes
    ]
    version = max((int(ep.policy_version) for ep in episodes), default=NO_POLICY)
    return _frame("episodes", run, sender, seq, version, body, extra, env_steps_per_s)


def encode_weights(run: str, sender: str, seq: int, msg: WeightsMessage, extra: dict[str, Any] | None = None) -> bytes:
    """A weights frame (about 2 MB for the paper network); tensors are packed from their buffers."""
    body = {
        "version": int(msg.version),
        "state": {str(name): _array(arr) for name, arr in msg.state.items()},
        "meta": dict(msg.meta),
    }
    return _frame("weights", run, sender, seq, msg.version, body, extra, None)


def encode_credits(run: str, sender: str, seq: int, credits: dict[str, int], extra: dict[str, Any] | None = None) -> bytes:
    """A credits frame: {actor_id: cumulative transitions allowed}."""
    body = {str(actor): int(allowed) for actor, allowed in credits.items()}
    return _frame("credits", run, sender, seq, NO_POLICY, body, extra, None)


def encode_heartbeat(run: str, sender: str, seq: int, role: str, policy_version: int = NO_POLICY,
                     extra: dict[str, Any] | None = None, env_steps_per_s: float | None = None) -> bytes:
    """A heartbeat frame: {"role": role}; host, pid, time and env_steps_per_s ride in every frame."""
    return _frame("heartbeat", run, sender, seq, policy_version, {"role": str(role)}, extra, env_steps_per_s)


# ---------------------------------------------------------------- decoding


def decode(data: bytes | bytearray | memoryview, expected_run: str, max_rows: int | None = None) -> Frame:
    """Validate and decode one frame; raise FrameError (and nothing else) on any bad input.

    `max_rows` caps a transitions or episodes frame's rows; a bigger one is refused (OVERSIZED)
    from the shapes it declares, before any of its arrays is looked at.
    """
    try:
        return _decode(data, expected_run, max_rows)
    except FrameError:
        raise
    except Exception as err:  # a decode bug or an input we did not foresee: still only a FrameError
        raise FrameError(MALFORMED, f"{type(err).__name__}: {err}") from None


def _decode(data: Any, expected_run: str, max_rows: int | None = None) -> Frame:
    try:
        raw = msgpack.unpackb(data, raw=False, use_list=True, strict_map_key=True)
    except Exception as err:
        raise FrameError(NOT_MSGPACK, f"{type(err).__name__}: {err}") from None
    if not isinstance(raw, dict):
        raise FrameError(NOT_A_MAP, f"top level is {type(raw).__name__}")
    version = _field(raw, "v", int)
    if version != SCHEMA_VERSION:
        raise FrameError(SCHEMA, f"schema version {version}, this build reads {SCHEMA_VERSION}")
    kind = _field(raw, "kind", str)
    if kind not in KINDS:
        raise FrameError(UNKNOWN_KIND, f"kind {kind!r}")
    run = _field(raw, "run", str)
    if run != expected_run:
        raise FrameError(WRONG_RUN, f"frame for run {run!r}, expected {expected_run!r}")
    sender = _field(raw, "sender", str)
    if not sender:
        raise FrameError(BAD_FIELD, "empty sender")
    seq = _field(raw, "seq", int)
    if not 0 <= seq <= MAX_SEQ:
        raise FrameError(BAD_SEQ, f"seq {seq}")
    policy_version = _field(raw, "policy_version", int)
    if policy_version < NO_POLICY:
        raise FrameError(BAD_FIELD, f"policy_version {policy_version}")
    sent_at = _field(raw, "time", (int, float))
    host = _field(raw, "host", str)
    pid = _field(raw, "pid", int)
    rate = _field(raw, "env_steps_per_s", (int, float, type(None)))
    extra = _field(raw, "extra", dict)
    if rate is not None:
        _finite_scalar(rate, "env_steps_per_s")
    _finite_scalar(sent_at, "time")
    body = raw.get("body", _MISSING)
    if body is _MISSING:
        raise FrameError(MISSING_FIELD, "body")
    if max_rows is not None and kind in ("transitions", "episodes"):
        rows = _declared_rows(kind, body)
        if rows > max_rows:
            raise FrameError(OVERSIZED, f"{kind} frame of {rows} rows, this receiver takes at most {max_rows}")
    payload = _BODY[kind](body)
    if kind == "weights" and payload.version != policy_version:
        raise FrameError(BAD_FIELD, f"weights version {payload.version} != frame policy_version {policy_version}")
    meta = {"time": float(sent_at), "host": host, "pid": pid, "env_steps_per_s": rate, "extra": extra}
    return Frame(kind, run, sender, seq, policy_version, payload, meta)


_MISSING = object()


def _declared_rows(kind: str, body: Any) -> int:
    """The rows a transitions frame's reward array declares (or the episodes in an episodes frame);
    0 where the body is malformed (the body's own check names that)."""
    if kind == "episodes":
        return len(body) if isinstance(body, list) else 0
    try:
        shape = body["rewards"]["shape"]
        return int(shape[0]) if isinstance(shape, list) and shape and isinstance(shape[0], int) else 0
    except (TypeError, KeyError):
        return 0


def _field(raw: Mapping[str, Any], name: str, types: type | tuple[type, ...]) -> Any:
    value = raw.get(name, _MISSING)
    if value is _MISSING:
        raise FrameError(MISSING_FIELD, name)
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise FrameError(BAD_FIELD, f"{name} is a bool")
    if not isinstance(value, types):
        raise FrameError(BAD_FIELD, f"{name} is {type(value).__name__}")
    return value


def _finite_scalar(value: float, name: str) -> None:
    if not math.isfinite(value):
        raise FrameError(NOT_FINITE, f"{name} = {value}")


def _decode_array(raw: Any, name: str, copy: bool = False) -> np.ndarray:
    if not isinstance(raw, dict):
        raise FrameError(BAD_FIELD, f"array {name} is {type(raw).__name__}")
    dtype_name = _field(raw, "dtype", str)
    dtype = DTYPES.get(dtype_name)
    if dtype is None:
        raise FrameError(UNKNOWN_DTYPE, f"{name}: dtype {dtype_name!r}")
    shape = _field(raw, "shape", list)
    if len(shape) > MAX_NDIM or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise FrameError(SHAPE_MISMATCH, f"{name}: shape {shape!r}")
    data = _field(raw, "data", bytes)
    count = math.prod(shape)
    if count * dtype.itemsize != len(data):
        raise FrameError(SHAPE_MISMATCH, f"{name}: shape {shape} of {dtype_name} needs {count * dtype.itemsize} bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype, count=count).reshape(shape)
    if dtype.kind == "f" and not np.isfinite(arr).all():
        raise FrameError(NOT_FINITE, f"{name} holds NaN or inf")
    if dtype.kind == "b" and count and arr.view(np.uint8).max() > 1:
        raise FrameError(BAD_FIELD, f"{name}: bool bytes other than 0/1")
    return arr.copy() if copy else arr


_TRANSITION_FIELDS = {
    # name: (dtype, trailing dims)
    "obs": ("float32", (OBS_DIM,)),
    "actions": ("float32", (ACT_DIM,)),
    "rewards": ("float32", ()),
    "next_obs": ("float32", (OBS_DIM,)),
    "terminations": ("bool", ()),
    "truncations": ("bool", ()),
}
_OPTIONAL_TRANSITION_FIELDS = {
    "discounts": ("float32", ()),  # gamma^m of n-step rows; absent: one-step rows (an older or n_step=1 actor)
}


def _transition_array(raw: Any, name: str, dtype_name: str, tail: tuple[int, ...]) -> np.ndarray:
    arr = _decode_array(raw, name)
    if arr.dtype != DTYPES[dtype_name]:  # a wire dtype: little-endian, so equal exactly when the names are
        raise FrameError(WRONG_DTYPE, f"{name} is {arr.dtype.name}, expected {dtype_name}")
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        raise FrameError(WRONG_DIMS, f"{name} has shape {arr.shape}, expected (N, {', '.join(map(str, tail))})".replace(", )", ")"))
    return arr


def _transitions_body(body: Any) -> TransitionBatch:
    if not isinstance(body, dict):
        raise FrameError(BAD_FIELD, f"transitions body is {type(body).__name__}")
    arrays: dict[str, np.ndarray] = {}
    for name, spec in _TRANSITION_FIELDS.items():
        if name not in body:
            raise FrameError(MISSING_FIELD, f"body.{name}")
        arrays[name] = _transition_array(body[name], name, *spec)
    for name, spec in _OPTIONAL_TRANSITION_FIELDS.items():
        if name in body:
            arrays[name] = _transition_array(body[name], name, *spec)
    lengths = {name: arr.shape[0] for name, arr in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise FrameError(WRONG_DIMS, f"arrays of different lengths {lengths}")
    if lengths["rewards"] == 0:
        raise FrameError(WRONG_DIMS, "empty batch")
    return TransitionBatch(**arrays)


def _episodes_body(body: Any) -> list[EpisodeSummary]:
    if not isinstance(body, list):
        raise FrameError(BAD_FIELD, f"episodes body is {type(body).__name__}")
    episodes = []
    for i, ep in enumerate(body):
        if not isinstance(ep, dict):
            raise FrameError(BAD_FIELD, f"episode {i} is {type(ep).__name__}")
        episode_return = _field(ep, "episode_return", (int, float))
        length = _field(ep, "length", int)
        outcome = _field(ep, "outcome", str)
        path_length = _field(ep, "path_length", (int, float))
        terms = _field(ep, "reward_terms", dict)
        version = _field(ep, "policy_version", int)
        for name, value in (("episode_return", episode_return), ("path_length", path_length)):
            _finite_scalar(value, f"episode {i} {name}")
        if length < 0 or path_length < 0 or version < NO_POLICY:
            raise FrameError(BAD_FIELD, f"episode {i}: length {length}, path_length {path_length}, policy_version {version}")
        if outcome not in OUTCOMES:
            raise FrameError(BAD_FIELD, f"episode {i}: outcome {outcome!r}")
        for term, value in terms.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise FrameError(BAD_FIELD, f"episode {i}: reward term {term!r} is {type(value).__name__}")
            _finite_scalar(value, f"episode {i} reward term {term!r}")
        episodes.append(EpisodeSummary(float(episode_return), length, outcome, float(path_length),
                                       {k: float(v) for k, v in terms.items()}, version))
    return episodes


def _weights_body(body: Any) -> WeightsMessage:
    if not isinstance(body, dict):
        raise FrameError(BAD_FIELD, f"weights body is {type(body).__name__}")
    version = _field(body, "version", int)
    state_raw = _field(body, "state", dict)
    meta = _field(body, "meta", dict)
    state = {name: _decode_array(arr, f"state.{name}", copy=True) for name, arr in state_raw.items()}
    return WeightsMessage(version, state, meta)


def _credits_body(body: Any) -> dict[str, int]:
    if not isinstance(body, dict):
        raise FrameError(BAD_FIELD, f"credits body is {type(body).__name__}")
    for actor, allowed in body.items():
        if isinstance(allowed, bool) or not isinstance(allowed, int) or allowed < 0:
            raise FrameError(BAD_FIELD, f"credit for {actor!r} is {allowed!r}")
    return dict(body)


def _heartbeat_body(body: Any) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise FrameError(BAD_FIELD, f"heartbeat body is {type(body).__name__}")
    _field(body, "role", str)
    return dict(body)


_BODY = {
    "transitions": _transitions_body,
    "episodes": _episodes_body,
    "weights": _weights_body,
    "credits": _credits_body,
    "heartbeat": _heartbeat_body,
}



# ---------------------------------------------------------------- authentication

AUTH_MAGIC = b"\xc1ZA1"
"""Starts an authenticated frame. 0xc1 is the one byte msgpack never uses, so a sealed frame can
never be read as a plain one (and a plain frame never starts like a sealed one)."""
TAG_BYTES = 32
"""HMAC-SHA256 tag length."""
MIN_KEY_BYTES = 16
KEY_ENV = "ZENAV_RUN_KEY"
"""Environment variable holding the run key itself (its UTF-8 bytes)."""
KEY_FILE_ENV = "ZENAV_RUN_KEY_FILE"
"""Environment variable naming a file that holds the run key (its bytes, surrounding whitespace stripped)."""


class FrameAuth:
    """Application-level authentication with a run key: `seal` prefixes a frame with AUTH_MAGIC and
    HMAC-SHA256(key, frame); `open` checks the tag in constant time before anything is decoded
    and returns the frame, or raises FrameError(UNAUTHENTICATED | BAD_TAG).

    Everyone holding the key can produce valid frames of every kind: the key keeps out peers that
    only reach the network, not an authenticated process (docs/THREATS.md).
    """

    def __init__(self, key: bytes) -> None:
        key = bytes(key)
        if len(key) < MIN_KEY_BYTES:
            raise ValueError(f"a run key must be at least {MIN_KEY_BYTES} bytes, got {len(key)}")
        self._key = key

    @classmethod
    def from_file(cls, path: str | Path) -> FrameAuth:
        try:
            key = Path(path).read_bytes().strip()
        except OSError as err:
            raise ValueError(f"cannot read the run key file {path}: {err}") from None
        return cls(key)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> FrameAuth | None:
        """The key of ZENAV_RUN_KEY_FILE (a path) or ZENAV_RUN_KEY (the key); None when neither is set."""
        environ = os.environ if environ is None else environ
        if environ.get(KEY_FILE_ENV):
            return cls.from_file(environ[KEY_FILE_ENV])
        if environ.get(KEY_ENV):
            return cls(environ[KEY_ENV].encode())
        return None

    def _tag(self, frame: bytes | memoryview) -> bytes:
        return hmac.new(self._key, frame, hashlib.sha256).digest()

    def seal(self, frame: bytes) -> bytes:
        return AUTH_MAGIC + self._tag(frame) + frame

    def open(self, data: bytes | bytearray | memoryview) -> memoryview:
        view = memoryview(data)
        head = len(AUTH_MAGIC)
        if len(view) < head + TAG_BYTES or bytes(view[:head]) != AUTH_MAGIC:
            raise FrameError(UNAUTHENTICATED, "frame carries no authentication tag")
        tag, frame = bytes(view[head:head + TAG_BYTES]), view[head + TAG_BYTES:]
        if not hmac.compare_digest(tag, self._tag(frame)):
            raise FrameError(BAD_TAG, "authentication tag does not match the run key")
        return frame


def unseal(data: bytes | bytearray | memoryview, auth: FrameAuth | None) -> bytes | memoryview:
    """The frame inside `data`: checked with `auth` when a key is configured; without one, a sealed
    frame's tag is stripped unchecked (authentication is off) and a plain frame passes as is."""
    if auth is not None:
        return auth.open(data)
    view = memoryview(data)
    if bytes(view[:len(AUTH_MAGIC)]) == AUTH_MAGIC:
        return view[len(AUTH_MAGIC) + TAG_BYTES:]
    return data


def seal(frame: bytes, auth: FrameAuth | None) -> bytes:
    return frame if auth is None else auth.seal(frame)

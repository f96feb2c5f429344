"""Learner checkpoints: one `torch.save`d dict, written atomically, never with a diverged state.

A checkpoint holds `algorithm.state_dict()` (networks, targets, optimisers, alpha, counters,
torch RNG, its config), the learner's counters, the run config, the numpy / python / torch global
RNG states and, optionally, the replay buffer's filled rows. It is written to a temporary file in
the same directory, fsynced, then moved over the target with `os.replace`, so a crash mid-write
leaves the previous checkpoint intact; a state with a non-finite tensor is refused, so `latest.pt`
is always the last good one.

Checkpoints are read with `weights_only=True` (zenav.common.policy_file.read_checkpoint): tensors,
plain data and numpy arrays only, so loading a crafted file cannot run code.
"""

from __future__ import annotations

import dataclasses
import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zenav.common.policy_file import POLICY_KEY, PolicyFileError, policy_entry, read_checkpoint
from zenav.learner.replay import ReplayBuffer

FORMAT_VERSION = 1
LATEST = "latest.pt"
"""The file name a learner keeps its last good checkpoint under, inside its run directory."""
RUNTIME_ONLY = ("device", "threads", "bf16", "split_update", "compile")
"""AlgoConfig fields that may differ on resume: they change where and how fast, not what is learned
(split_update's policy step lags the critics' by a step or a few; its default follows the machine's cores,
and its states load into a learner of either kind)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be written, read or applied (missing, corrupt, mismatched, diverged)."""


def _config_dict(config: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return dataclasses.asdict(config)
    return dict(config)


def _non_finite_tensors(obj: Any, prefix: str = "") -> list[str]:
    """Names of floating tensors / arrays in a nested state that hold NaN or inf."""
    bad: list[str] = []
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point() and not bool(torch.isfinite(obj).all()):
            bad.append(prefix or "<tensor>")
    elif isinstance(obj, np.ndarray):
        if np.issubdtype(obj.dtype, np.floating) and not np.isfinite(obj).all():
            bad.append(prefix or "<array>")
    elif isinstance(obj, dict):
        for key, value in obj.items():
            bad.extend(_non_finite_tensors(value, f"{prefix}.{key}" if prefix else str(key)))
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            bad.extend(_non_finite_tensors(value, f"{prefix}[{i}]"))
    elif isinstance(obj, float) and not np.isfinite(obj):
        bad.append(prefix or "<float>")
    return bad


def save_checkpoint(
    path: str | Path,
    *,
    algorithm: Any,
    counters: dict[str, Any],
    config: dict[str, Any],
    replay: ReplayBuffer | None = None,
) -> Path:
    """Write a checkpoint to `path` atomically; CheckpointError (old file untouched) if the state is not finite."""
    path = Path(path)
    algo_state = algorithm.state_dict()
    bad = _non_finite_tensors(algo_state)
    if bad:
        raise CheckpointError(
            f"refusing to write {path}: the algorithm state has non-finite values in {', '.join(bad[:5])}"
            f"{' ...' if len(bad) > 5 else ''}; the previous checkpoint is kept"
        )
    checkpoint = {
        "format_version": FORMAT_VERSION,
        "algo": algorithm.name,
        "algo_config": _config_dict(algorithm.config),
        "algorithm": algo_state,
        "counters": dict(counters),
        "config": dict(config),
        "rng": {
            "numpy": np.random.get_state(),
            "python": random.getstate(),
            "torch": torch.get_rng_state(),
        },
        "replay": replay.state_dict() if replay is not None else None,
        # the actor network alone, as actors receive it: evaluation rebuilds the policy from this
        # without importing the learner (the format: zenav.common.policy_file)
        POLICY_KEY: policy_entry(algorithm.weights_message(int(counters.get("version", 0)), delivered=True)),
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:  # a read-only or missing directory, no permission
        raise CheckpointError(f"cannot write {path}: {err}; the previous checkpoint is kept") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(checkpoint, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
    except BaseException as err:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        if isinstance(err, (OSError, RuntimeError)):  # torch reports a full disk (ENOSPC) as a RuntimeError
            raise CheckpointError(f"cannot write {path}: {err}; the previous checkpoint is kept") from None
        raise
    _fsync_dir(path.parent)
    return path


def _fsync_dir(directory: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint; CheckpointError naming the file if it is missing, truncated or not ours."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        checkpoint = read_checkpoint(path)
    except PolicyFileError as err:
        raise CheckpointError(str(err)) from None
    if "algorithm" not in checkpoint or "algo" not in checkpoint:
        raise CheckpointError(f"{path} is not a zenav learner checkpoint (no 'algo'/'algorithm' entries)")
    if checkpoint.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {checkpoint.get('format_version')}, this code reads {FORMAT_VERSION}"
        )
    return checkpoint


def check_compatible(checkpoint: dict[str, Any], algorithm: Any, ignore: tuple[str, ...] = RUNTIME_ONLY) -> None:
    """CheckpointError naming both values if the checkpoint's algo or algorithm config differs."""
    if checkpoint["algo"] != algorithm.name:
        raise CheckpointError(
            f"checkpoint is for algo {checkpoint['algo']!r} but this learner runs {algorithm.name!r}"
        )
    current = _config_dict(algorithm.config)
    # a checkpoint from before a setting existed ran with what the code did then (n_step 1, uniform replay...)
    before = {key: value for key, value in BEFORE_SETTINGS_EXISTED.items() if key in current}
    saved = {**_field_defaults(algorithm.config), **before, **checkpoint.get("algo_config", {})}
    differing = [
        f"{key}: checkpoint {saved.get(key)!r} vs now {current.get(key)!r}"
        for key in sorted(set(saved) | set(current))
        if key not in ignore and _normalise(saved.get(key)) != _normalise(current.get(key))
    ]
    if differing:
        raise CheckpointError("checkpoint config does not match this learner's: " + "; ".join(differing))


def resumed_algo_settings(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """The [algo] settings a resumed run keeps from its checkpoint: everything it learned with, so a default
    changed since (the small SAC's n_step, say) does not refuse the resume; not algo, profile and seed (the
    run's own fields) nor the runtime-only ones, which a resumed run may change."""
    saved = {**BEFORE_SETTINGS_EXISTED, **checkpoint.get("algo_config", {})}
    return {key: value for key, value in saved.items() if key not in (*RUNTIME_ONLY, "algo", "profile", "seed")}


BEFORE_SETTINGS_EXISTED: dict[str, Any] = {
    "n_step": 1, "prioritized": False, "per_alpha": 0.6, "per_beta": 0.4, "per_beta_updates": 100_000, "per_eps": 1e-6,
}
"""What a learner did before these AlgoConfig settings existed: a checkpoint without them ran that way (a
field's declared default may be None, filled per profile, so it cannot stand in for the old behaviour)."""


def _field_defaults(config: Any) -> dict[str, Any]:
    if not dataclasses.is_dataclass(config):
        return {}
    return {f.name: f.default for f in dataclasses.fields(config) if f.default is not dataclasses.MISSING}


def _normalise(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def restore(checkpoint: dict[str, Any], algorithm: Any, replay: ReplayBuffer | None = None) -> dict[str, Any]:
    """Apply a loaded checkpoint to `algorithm` (and `replay`, if both have one); returns its counters.

    Refuses (CheckpointError) when the algo or config differs; restores the global RNGs too.
    """
    check_compatible(checkpoint, algorithm)
    try:
        algorithm.load_state_dict(checkpoint["algorithm"])
    except ValueError as err:
        raise CheckpointError(f"checkpoint does not fit this {algorithm.name} learner: {err}") from None
    if replay is not None and checkpoint.get("replay") is not None:
        try:
            replay.load_state_dict(checkpoint["replay"])
        except ValueError as err:
            raise CheckpointError(f"checkpoint replay does not fit this buffer: {err}") from None
    rng = checkpoint.get("rng") or {}
    if "numpy" in rng:
        np.random.set_state(rng["numpy"])
    if "python" in rng:
        random.setstate(rng["python"])
    if "torch" in rng:
        torch.set_rng_state(rng["torch"])
    return dict(checkpoint.get("counters", {}))

"""What a training run returns across a process boundary: a typed result instead of a dict parsed by string.

Every layout (the in-process run, the supervised processes, a standalone learner) ends by writing
`final_status.json` with `write_final_status` and hands back a `RunResult` read from it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav.common.types import StopReason

log = logging.getLogger(__name__)

FINAL_STATUS = "final_status.json"
EXIT_INTERRUPTED = 130
"""What `zenav train` exits with after Ctrl-C/SIGTERM (128 + SIGINT), so a script can tell it from a finished budget."""


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    stop_reason: StopReason | None
    stop_detail: str = ""
    env_steps: int = 0
    updates: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    """A signal (Ctrl-C, SIGTERM) stopped the run, not its budget."""
    learner_exitcode: int | None = None
    """The learner process's exit code (None: in-process, no separate process)."""
    eval_success_rate: float | None = None
    eval_best: dict[str, Any] | None = None
    """The best evaluation on the eval map (env_steps, success_rate) and where its policy is kept (path)."""
    failure: str | None = None
    """Why the supervisor failed the run (a crash-looping learner or actor), None otherwise."""
    status: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    """Everything final_status.json holds (counters per actor, replay, evaluation history...)."""

    @classmethod
    def from_status(cls, status: dict[str, Any]) -> RunResult:
        reason = status.get("stop_reason")
        try:
            stop_reason = None if reason is None else StopReason(reason)
        except ValueError:
            raise ValueError(f"unknown stop reason {reason!r} (expected one of {[r.value for r in StopReason]})") from None
        return cls(
            run_dir=Path(str(status.get("run_dir", "."))), stop_reason=stop_reason,
            stop_detail=str(status.get("stop_detail") or ""), env_steps=int(status.get("env_steps") or 0),
            updates=int(status.get("updates") or 0), wall_s=float(status.get("wall_s") or 0.0),
            interrupted=bool(status.get("interrupted")) or stop_reason is StopReason.INTERRUPTED,
            learner_exitcode=status.get("learner_exitcode"), eval_success_rate=status.get("eval_success_rate"),
            eval_best=status.get("eval_best"),
            failure=status.get("failure"), status=dict(status),
        )

    @property
    def learner_failed(self) -> bool:
        return self.learner_exitcode not in (None, 0) or self.failure is not None

    @property
    def budget_met(self) -> bool:
        """The run trained to its budget (not stopped by a signal, a failure or a divergence)."""
        return self.stop_reason is not None and self.stop_reason.budget_met and not self.learner_failed

    @property
    def exit_code(self) -> int:
        if self.learner_failed:
            return 1
        return EXIT_INTERRUPTED if self.interrupted else 0


def write_final_status(run_dir: Path, status: dict[str, Any]) -> Path | None:
    """The run's final status as JSON in run_dir (the only writer of final_status.json), written
    atomically; a failed write (a full disk, a read-only directory) is logged and returns None:
    it never turns a finished run into a failed one."""
    path = Path(run_dir) / FINAL_STATUS
    tmp = path.with_name(f".{FINAL_STATUS}.tmp")
    try:
        tmp.write_text(json.dumps(status, indent=1, default=str))
        tmp.replace(path)
    except OSError as err:
        log.error("could not write %s: %s", path, err)
        return None
    return path


def read_final_status(run_dir: Path) -> dict[str, Any] | None:
    path = Path(run_dir) / FINAL_STATUS
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as err:
        log.warning("%s: unreadable (%s)", path, err)
        return None

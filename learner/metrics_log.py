"""Training metrics to TensorBoard event files and to `metrics.jsonl` (one JSON object per line).

`metrics.jsonl` is what `zenav report` and humans read: `{"step": ..., "time": ..., "tag": value}`
per `log` call, with non-finite values written as null (JSON has no NaN). A metric that cannot be
logged is dropped with a warning: logging never stops training.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

JSONL = "metrics.jsonl"


class MetricsLogger:
    """Call order: `log(step, **scalars)` any number of times, then `close()` once (or use `with`)."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / JSONL
        self._jsonl = self.path.open("a", encoding="utf-8", buffering=1)  # line-buffered: a crash loses at most a line
        self._writer = None
        self._lock = threading.Lock()  # the learner loop and the evaluation thread both log
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(log_dir=str(self.run_dir))
            except Exception as err:  # tensorboard missing or broken: keep the JSONL log
                log.warning("TensorBoard logging off: %s", err)

    def log(self, step: int, **scalars: Any) -> None:
        """Log scalars at `step`; tags may contain '/' (e.g. `train/qf1_loss`). Thread-safe."""
        with self._lock:
            self._log(step, scalars)

    def _log(self, step: int, scalars: dict[str, Any]) -> None:
        if self._jsonl.closed:
            return
        record: dict[str, Any] = {"step": int(step), "time": time.time()}
        for tag, value in scalars.items():
            try:
                number = float(value)
            except (TypeError, ValueError):
                log.warning("metric %s=%r is not a number; dropped", tag, value)
                continue
            record[tag] = number if math.isfinite(number) else None
            if self._writer is not None:
                try:
                    self._writer.add_scalar(tag, number, int(step))
                except Exception as err:
                    log.warning("TensorBoard could not log %s: %s", tag, err)
        self._jsonl.write(json.dumps(record, allow_nan=False) + "\n")

    def flush(self) -> None:
        if not self._jsonl.closed:
            self._jsonl.flush()
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        with self._lock:
            if not self._jsonl.closed:
                self._jsonl.close()
            if self._writer is not None:
                self._writer.close()
                self._writer = None

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The records of a `metrics.jsonl` (or of the one inside a run directory), skipping a torn last line."""
    path = Path(path)
    if path.is_dir():
        path = path / JSONL
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records

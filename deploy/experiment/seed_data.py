"""The compact, committable data of a seeded experiment: one small folder per training run.

`zenav experiment` writes a run's folder as soon as that config is evaluated (so a stopped grid
loses at most the config in flight), and `zenav report --from-data DATA --out DIR` rebuilds the
across-seeds report (experiment/seed_report.py) from these files alone: no checkpoints, no run or
evaluation directories. The layout:

    <data>/maps.json                      the test maps' difficulty (common/map_stats.map_difficulty)
    <data>/<algo>-<reward>-s<seed>/
        summary.json                      config, seed, budget, counters, per-map rates, file list
        metrics.jsonl.gz                  the run's metrics.jsonl as written by the learner, gzipped
        eval-<map>.csv.gz                 one row per evaluation episode (EPISODE_COLUMNS)

The per-episode CSV keeps the scalar metrics of `episodes.json` (`common.metrics.episode_metrics`)
and the goal; the trajectories and per-term rewards are dropped (they are what makes episodes.json
large; the trajectory figures of report.py need the evaluation directories). Row i is goal i of
the map's fixed goal list (evaluation seed 0 for every run), so rows pair up across runs.

Every file is written only when its content changes (gzip with mtime 0), atomically.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

EPISODE_COLUMNS = ("episode", "goal_x", "goal_y", "outcome", "steps", "time", "path_length", "lin_jerk", "ang_jerk",
                   "return")  # fmt: skip
"""Columns of eval-<map>.csv.gz; the numbers are written with full float precision."""
SUMMARY = "summary.json"
METRICS = "metrics.jsonl.gz"
MAPS = "maps.json"
CURVE_KEY = "eval/success_rate"
"""The metrics.jsonl key of the greedy success rate on the learning-curve (validation) map."""
DATA_VERSION = 1


class DataError(RuntimeError):
    """A data folder the report cannot use; the message names the file."""


def _write_if_changed(path: Path, data: bytes) -> bool:
    if path.is_file() and path.read_bytes() == data:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # two experiments may share one data folder
    tmp.write_bytes(data)
    tmp.replace(path)
    return True


def _json_bytes(value: Any) -> bytes:
    return (json.dumps(value, indent=1, sort_keys=True, allow_nan=False, default=str) + "\n").encode()


def episodes_csv(episodes: list[dict[str, Any]]) -> bytes:
    """The episodes.json records as EPISODE_COLUMNS CSV text (uncompressed)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(EPISODE_COLUMNS)
    for index, e in enumerate(episodes):
        goal = e.get("goal") or [None, None]
        writer.writerow([index, goal[0], goal[1], e["outcome"], e["steps"], e["time"], e["path_length"], e["lin_jerk"],
                         e["ang_jerk"], e["return"]])  # fmt: skip
    return buffer.getvalue().encode()


def write_run_data(data_dir: Path, name: str, summary: dict[str, Any], episodes_by_map: dict[str, list[dict[str, Any]]],
                   metrics_jsonl: Path | None) -> list[str]:
    """Write (or refresh) one run's folder; returns the names of the files that changed."""
    run = Path(data_dir) / name
    changed = []
    files = []
    if metrics_jsonl is not None and metrics_jsonl.is_file():
        files.append(METRICS)
        if _write_if_changed(run / METRICS, gzip.compress(metrics_jsonl.read_bytes(), mtime=0)):
            changed.append(METRICS)
    for map_name, episodes in episodes_by_map.items():
        file = f"eval-{map_name}.csv.gz"
        files.append(file)
        if _write_if_changed(run / file, gzip.compress(episodes_csv(episodes), mtime=0)):
            changed.append(file)
    summary = {**summary, "data_version": DATA_VERSION, "files": files,
               "episodes_note": "eval-<map>.csv.gz: scalar metrics per episode; trajectories dropped"}  # fmt: skip
    if _write_if_changed(run / SUMMARY, _json_bytes(summary)):
        changed.append(SUMMARY)
    return changed


def write_maps(data_dir: Path, maps: list[str]) -> None:
    """<data>/maps.json: map_difficulty of each test map (geometry only; computed here once)."""
    from zenav.common.map_stats import map_difficulty
    from zenav.common.maps import load_map

    path = Path(data_dir) / MAPS
    known = json.loads(path.read_text()) if path.is_file() else {}
    if all(m in known for m in maps):
        return
    for m in maps:
        if m not in known:
            known[m] = map_difficulty(load_map(m))
    _write_if_changed(path, _json_bytes(known))


# ------------------------------------------------------------------------------------------ reading


@dataclass
class RunData:
    """One training run as the data folder holds it."""

    name: str
    algo: str
    reward: str
    seed: int
    summary: dict[str, Any]
    evals: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Test map -> its episodes in goal order (EPISODE_COLUMNS, numbers as floats/ints)."""
    curve: list[tuple[float, float]] = field(default_factory=list)
    """(env step, greedy success rate on the learning-curve map) from metrics.jsonl's CURVE_KEY rows."""


def _read_episodes(path: Path) -> list[dict[str, Any]]:
    try:
        text = gzip.decompress(path.read_bytes()).decode()
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: not a readable gzip file ({err})") from None
    rows = list(csv.DictReader(io.StringIO(text)))
    out = []
    for index, row in enumerate(rows):
        try:
            record = {"episode": int(row["episode"]), "outcome": row["outcome"], "steps": int(row["steps"])}
            for key in ("time", "path_length", "lin_jerk", "ang_jerk", "return"):
                record[key] = float(row[key])
            record["goal"] = None if row["goal_x"] in ("", None) else [float(row["goal_x"]), float(row["goal_y"])]
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{path}: row {index} is not a valid episode ({err})") from None
        out.append(record)
    return out


def read_curve(path: Path, key: str = CURVE_KEY) -> list[tuple[float, float]]:
    """(step, value) of every metrics.jsonl(.gz) row holding a finite `key`; unreadable lines are skipped."""
    raw = path.read_bytes()
    text = (gzip.decompress(raw) if path.suffix == ".gz" else raw).decode(errors="replace")
    curve = []
    for line in text.splitlines():
        try:
            record = json.loads(line)
            step, value = float(record["step"]), record.get(key)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            curve.append((step, float(value)))
    return curve


def load_data(data_dir: Path) -> list[RunData]:
    """Every run folder under `data_dir` (a folder with summary.json); raises DataError when there is none."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DataError(f"{data_dir}: not a directory")
    runs = []
    for folder in sorted(p for p in data_dir.iterdir() if (p / SUMMARY).is_file()):
        try:
            summary = json.loads((folder / SUMMARY).read_text())
            algo, reward, seed = str(summary["algo"]), str(summary["reward"]), int(summary["seed"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise DataError(f"{folder / SUMMARY}: not a run summary ({err})") from None
        run = RunData(name=folder.name, algo=algo, reward=reward, seed=seed, summary=summary)
        for path in sorted(folder.glob("eval-*.csv.gz")):
            run.evals[path.name[len("eval-"):-len(".csv.gz")]] = _read_episodes(path)
        if (folder / METRICS).is_file():
            run.curve = read_curve(folder / METRICS)
        runs.append(run)
    if not runs:
        raise DataError(f"{data_dir}: holds no run folder (<algo>-<reward>-s<seed>/{SUMMARY})")
    return runs


def load_maps(data_dir: Path) -> dict[str, dict[str, Any]]:
    path = Path(data_dir) / MAPS
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: not valid JSON ({err})") from None

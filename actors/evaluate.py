"""Evaluation (paper §4.2, §5.2): the greedy policy from a checkpoint on a map's fixed start and goals.

All episodes run at once in one `NavBatch` (K = number of episodes), so 64 episodes take
seconds. Each robot keeps its own trajectory until it reaches its goal, collides or times out;
finished robots are frozen. Writes `episodes.json` (every metric and the whole trajectory, so any
tool can recompute them), `episodes.csv`, `summary.json` and `meta.json`.

Each episode's `route` says whether its goal needs a way round obstacles: "straight" when the
segment from the start to the goal is clear for the robot's disc on the map's static geometry
(`map_stats.straight_line_clear`), else "detour"; `summary.json`'s `by_route` counts the outcomes
of each, so where a policy fails (driving at a goal, or finding a way round) reads off the file.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import time
from pathlib import Path
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

from zenav.common.config import from_dict
from zenav.common.map_stats import straight_line_clear
from zenav.common.maps import MapError, NavMap, load_map, sample_eval_protocol
from zenav.common.metrics import episode_metrics, outcome_counts, summarise
from zenav.common.policy_file import PolicyFileError, policy_from_checkpoint, read_checkpoint
from zenav.actors.policy import Policy
from zenav.common.sim import EnvConfig, NavBatch

log = logging.getLogger("zenav.eval")

CSV_FIELDS = ("episode", "goal_x", "goal_y", "outcome", "steps", "time", "path_length", "lin_jerk", "ang_jerk", "return",
              "route")
ROUTES = ("straight", "detour")


class EvalError(ValueError):
    """An evaluation that cannot run as asked: the message says why."""


def load_policy(checkpoint_path: str | Path) -> tuple[Policy, dict[str, Any]]:
    """The greedy policy stored in a learner checkpoint (or its run directory), and the checkpoint's run config."""
    path = Path(checkpoint_path)
    if path.is_dir():
        path = path / "latest.pt"
    try:
        ckpt = read_checkpoint(path)
        msg = policy_from_checkpoint(ckpt, str(path))
        policy = Policy.from_weights(msg)
    except PolicyFileError as err:
        raise EvalError(str(err)) from None
    config = dict(ckpt.get("config") or {})
    config["algo"] = ckpt.get("algo", msg.meta.get("algo"))
    config["counters"] = ckpt.get("counters", {})
    return policy, config


def eval_env_config(run_config: dict[str, Any], map_name: str, overrides: dict[str, Any] | None = None) -> EnvConfig:
    """The training env settings with the evaluation map and any `overrides` (EnvConfig keys, dotted for
    [env.slam] / [env.rewards]: {"robot_radius": 0.105, "slam.resolution": 0.05}); checked like a TOML file."""
    trained = dict(run_config.get("env") or {})
    env = from_dict(EnvConfig, trained, "checkpoint env config")
    if overrides:
        merged = dataclasses.asdict(env)
        for key, value in overrides.items():
            table, *rest = str(key).split(".")
            if rest:
                if not isinstance(merged.get(table), dict) or len(rest) != 1:
                    raise EvalError(f"--env {key}: no such env setting; nested ones are slam.KEY and rewards.KEY")
                merged[table] = {**merged[table], rest[0]: value}
            else:
                merged[table] = value
        try:
            env = from_dict(EnvConfig, merged, "--env")
            env.validate()
        except ValueError as err:
            raise EvalError(str(err)) from None
    return dataclasses.replace(env, map=str(map_name))


def env_differences(trained: EnvConfig, evaluated: EnvConfig) -> list[str]:
    """`name: training -> evaluation` for every env setting (but the map) that differs, nested ones dotted."""

    def flat(cfg: EnvConfig) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in dataclasses.asdict(cfg).items():
            if isinstance(value, dict):
                out.update({f"{key}.{k}": v for k, v in value.items()})
            else:
                out[key] = value
        return out

    a, b = flat(trained), flat(evaluated)
    return [f"{k}: {a[k]!r} -> {b[k]!r}" for k in a if k != "map" and a[k] != b[k]]


def parse_env_overrides(pairs: list[tuple[str, str]]) -> dict[str, Any]:
    """KEY=VALUE pairs from the command line; each VALUE is read as a TOML value (0.105, true, "x"), else as text."""
    import tomllib

    out: dict[str, Any] = {}
    for key, text in pairs:
        try:
            out[key] = tomllib.loads(f"value = {text}")["value"]
        except tomllib.TOMLDecodeError:
            out[key] = text
    return out


def protocol(nav_map: NavMap, episodes: int, seed: int, cfg: EnvConfig) -> tuple[tuple[float, float, float], np.ndarray, str]:
    """The map's start and first `episodes` goals, or a seeded sample for a map that ships none."""
    if nav_map.start is not None and nav_map.goals is not None:
        if episodes > len(nav_map.goals):
            raise EvalError(f"map {nav_map.name} ships {len(nav_map.goals)} goals; asked for {episodes} episodes")
        start, goals, origin = nav_map.start, nav_map.goals[:episodes], "shipped with the map"
    else:
        start, goals = sample_eval_protocol(nav_map, episodes, seed, cfg.start_clearance, cfg.goal_clearance,
                                            cfg.goal_min_distance)
        origin = f"sampled with seed {seed}"
    xs, ys = np.array([start[0]]), np.array([start[1]])
    if not nav_map.is_clear(xs, ys, cfg.robot_radius)[0]:
        raise EvalError(f"map {nav_map.source}: the start {start[:2]} is not in free space for a {cfg.robot_radius} m robot")
    bad = ~nav_map.is_clear(goals[:, 0], goals[:, 1], 0.0)
    if bad.any():
        raise EvalError(f"map {nav_map.source}: goal {goals[bad][0].tolist()} is not in free space (the goal list does not match the map)")
    return start, goals, origin


class DriveStep(NamedTuple):
    """One step of `drive`: t = -1 is the state after the reset, before any action."""

    t: int
    batch: NavBatch
    reward: np.ndarray | None  # (K,), None at t = -1
    data: dict[str, np.ndarray] | None  # the batch's step data, None at t = -1
    running: np.ndarray  # (K,) bool: robots still driving before this step
    ended: np.ndarray  # (K,) bool: robots that reached their goal or collided in this step


def drive(policy: Policy, cfg: EnvConfig, nav_map: NavMap, start, goals: np.ndarray, seed: int) -> Iterator[DriveStep]:
    """The evaluation loop, one step at a time: len(goals) robots from `start` to each goal with the
    greedy policy, finished robots standing still, until every robot reached its goal, collided or
    ran out of steps. `run_episodes` and the video both drive their episodes with it."""
    n = len(goals)
    if n == 0:
        raise EvalError(f"no goals to drive to on map {nav_map.name}: an evaluation needs at least one goal")
    obs_dim = cfg.num_sectors + 4
    if policy.obs_dim != obs_dim:
        raise EvalError(f"the checkpoint's policy takes {policy.obs_dim} observations; this env gives {obs_dim} "
                        f"({cfg.num_sectors} sectors + 4): another observation layout")
    batch = NavBatch(cfg, n, nav_map)
    rng = np.random.default_rng(seed)
    batch.reset(np.arange(n), rng, starts=np.tile(np.asarray(start, float), (n, 1)), goals=goals)
    running = np.ones(n, dtype=bool)
    yield DriveStep(-1, batch, None, None, running.copy(), np.zeros(n, dtype=bool))
    for t in range(cfg.max_steps):
        actions = policy.act(batch.observations(), "greedy", rng)
        actions[~running] = np.array([-1.0, 0.0], np.float32)  # finished robots stand still
        reward, data = batch.step(actions, rng)
        ended = running & (data["reached"] | data["collided"])
        yield DriveStep(t, batch, reward, data, running.copy(), ended)
        running &= ~ended
        if not running.any():
            break


def run_episodes(policy: Policy, cfg: EnvConfig, nav_map: NavMap, start, goals: np.ndarray, seed: int) -> list[dict[str, Any]]:
    """Drive len(goals) robots from `start` to each goal with the greedy policy; one record per episode."""
    n = len(goals)
    poses, commands, rewards, terms = [], [], [], []
    outcome = np.array([""] * n, dtype=object)
    length = np.zeros(n, dtype=np.int64)
    running = np.ones(n, dtype=bool)
    movers: list[np.ndarray] = []  # the moving obstacles' positions per recorded pose (none on a static map)
    for step in drive(policy, cfg, nav_map, start, goals, seed):
        batch = step.batch
        poses.append(batch.pose.copy())
        if batch.movers is not None:
            movers.append(batch.movers.pos.copy())
        if step.data is None:
            continue
        commands.append(np.column_stack([batch.v, batch.w]))
        rewards.append(step.reward)
        terms.append({name: step.data[name] for name in batch.reward_terms})
        outcome[step.ended & step.data["reached"]] = "success"
        outcome[step.ended & ~step.data["reached"]] = "collision"
        length[step.ended] = step.t + 1
        running = step.running & ~step.ended
    outcome[running] = "timeout"
    length[running] = len(commands)
    pose_arr, cmd_arr, rew_arr = np.stack(poses), np.stack(commands), np.stack(rewards)
    records = []
    for i in range(n):
        steps = int(length[i])
        traj = {"x": pose_arr[: steps + 1, i, 0], "y": pose_arr[: steps + 1, i, 1], "theta": pose_arr[: steps + 1, i, 2],
                "v": cmd_arr[:steps, i, 0], "w": cmd_arr[:steps, i, 1]}
        term_sums = {name: float(sum(step[name][i] for step in terms[:steps])) for name in batch.reward_terms}
        rec = episode_metrics(traj, cfg.dt, str(outcome[i]), rewards=rew_arr[:steps, i], reward_terms=term_sums,
                              goal=goals[i], start=start)
        rec["episode"] = i
        if movers:  # each mover's x and y per recorded pose, and their radius
            track = np.stack(movers)[: steps + 1, i]  # (steps + 1, M, 2)
            rec["movers"] = {"radius": batch.mover_spec.radius, "x": track[:, :, 0].T, "y": track[:, :, 1].T}
        records.append(rec)
    return records


def goal_routes(nav_map: NavMap, start, goals: np.ndarray, robot_radius: float) -> list[str]:
    """Per goal, "straight" if the segment from `start` is clear for a disc of `robot_radius` on the
    map's static geometry (moving obstacles aside), else "detour"."""
    clear = straight_line_clear(nav_map, (float(start[0]), float(start[1])), goals, robot_radius)
    return [ROUTES[0] if ok else ROUTES[1] for ok in clear]


def route_breakdown(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per route: its episodes, the count of each outcome and the success rate (None without episodes)."""
    out = {}
    for route in ROUTES:
        episodes = [r for r in records if r["route"] == route]
        counts = outcome_counts(episodes)
        out[route] = {"episodes": len(episodes), "counts": counts,
                      "success_rate": counts["success"] / len(episodes) if episodes else None}
    return out


def prepare(checkpoint: str | Path, map_name: str, episodes: int, seed: int = 0, env_overrides: dict[str, Any] | None = None):
    """Everything an evaluation needs: (policy, run config, env config, map, start, goals, where the goals came from).

    With `env_overrides`, the env differs from training's: a warning names every difference.
    """
    policy, run_config = load_policy(checkpoint)
    cfg = eval_env_config(run_config, map_name, env_overrides)
    if env_overrides:
        differences = env_differences(eval_env_config(run_config, map_name), cfg)
        if differences:
            log.warning("evaluating with env settings that differ from training: %s", "; ".join(differences))
    try:
        nav_map = load_map(map_name)
    except MapError as err:
        raise EvalError(str(err)) from None
    start, goals, origin = protocol(nav_map, episodes, seed, cfg)
    return policy, run_config, cfg, nav_map, start, goals, origin


def evaluate(checkpoint: str | Path, map_name: str, episodes: int, out: str | Path, seed: int = 0,
             env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """`zenav eval`: run, write episodes.json/.csv, summary.json and meta.json; returns the summary.

    `env_overrides` (`zenav eval --env KEY=VALUE`) replace training's env settings; meta.json lists them.
    """
    if episodes < 1:
        raise EvalError(f"--episodes must be >= 1, got {episodes}")
    policy, run_config, cfg, nav_map, start, goals, origin = prepare(checkpoint, map_name, episodes, seed, env_overrides)
    t0 = time.perf_counter()
    records = run_episodes(policy, cfg, nav_map, start, goals, seed)
    wall = time.perf_counter() - t0
    for record, route in zip(records, goal_routes(nav_map, start, goals, cfg.robot_radius), strict=True):
        record["route"] = route
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(records)
    summary["by_route"] = route_breakdown(records)
    summary["wall_s"] = wall
    meta = {
        "algo": run_config.get("algo"), "reward": cfg.reward, "map": str(map_name), "checkpoint": str(checkpoint),
        "episodes": len(records), "seed": seed, "goals": origin, "start": list(start),
        "policy_version": policy.version, "train_steps": run_config.get("counters", {}).get("env_steps"),
        "env": dataclasses.asdict(cfg),
        "env_overrides": dict(env_overrides or {}),
    }
    _write_json(out / "episodes.json", records)
    _write_json(out / "summary.json", summary)
    _write_json(out / "meta.json", meta)
    with (out / "episodes.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_FIELDS)
        for r in records:
            writer.writerow([r["episode"], r["goal"][0], r["goal"][1], r["outcome"], r["steps"], r["time"],
                             r["path_length"], r["lin_jerk"], r["ang_jerk"], r["return"], r["route"]])
    return summary


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False, default=_jsonable))
    tmp.replace(path)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")

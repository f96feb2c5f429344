"""Which goals fail across many policies: `zenav eval` given several `--checkpoint`s.

Every checkpoint drives the same start and goals of one map (the `zenav eval` protocol; a
checkpoint whose settings would give other goals is refused). Per goal, the count of policies that
reached it, collided or timed out; per policy, its success. Written to `--out`:

- `goals.csv`: one row per goal (its position, route, and the counts over the policies);
- `policies.csv`: one row per checkpoint (success, collisions, timeouts);
- `across.json`: both, the outcome of every (policy, goal), and how concentrated the failures are;
- `goals.png`: the map with each goal coloured by the share of policies that reached it, beside the
  histogram of goals by that share.

How concentrated: the share of all failures that fall on the worst tenth of the goals (the goals
most often failed), against the same share when each policy's failures are put on goals drawn at
random (each policy keeps its own number of failures; `shuffles` draws from a seeded generator).
A plateau made of a few goals that every policy fails (geometry the policies have not learnt) reads
as a share far above the random one; policies that each fail different goals (churn) read as a
share near it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from zenav.actors.evaluate import EvalError, goal_routes, prepare, run_episodes

OUTCOMES = ("success", "collision", "timeout")


def concentration(failed: np.ndarray, shuffles: int = 2000, seed: int = 0) -> dict[str, Any]:
    """How concentrated the failures of a (policies, goals) boolean matrix are on the worst tenth of goals.

    Returns the observed share, the share under random placement (median and 95th percentile over
    `shuffles` draws, each policy's failure count kept) and the fraction of draws at or above the
    observed share (a one-sided p-value; at least 1 / (shuffles + 1))."""
    policies, goals = failed.shape
    top = max(1, math.ceil(goals / 10))
    total = int(failed.sum())
    if total == 0:
        return {"worst_goals": top, "failures": 0, "share": None, "random_median": None, "random_95": None, "p": None}

    def share(per_goal: np.ndarray) -> np.ndarray:  # (..., goals) failure counts -> share on the `top` worst
        return np.sort(per_goal, axis=-1)[..., ::-1][..., :top].sum(axis=-1) / total

    observed = float(share(failed.sum(axis=0)))
    rng = np.random.default_rng(seed)
    drawn = np.zeros((shuffles, goals))  # per draw, each goal's failures
    rows = np.arange(shuffles)[:, None]
    for c in failed.sum(axis=1):  # each policy's failures on c distinct goals at random
        if c:
            np.add.at(drawn, (rows, np.argsort(rng.random((shuffles, goals)), axis=1)[:, :c]), 1)
    null = share(drawn)
    return {"worst_goals": top, "failures": total, "share": observed, "random_median": float(np.median(null)),
            "random_95": float(np.quantile(null, 0.95)), "p": float((1 + np.sum(null >= observed - 1e-12)) / (shuffles + 1))}


def evaluate_across(checkpoints: list[str | Path], map_name: str, episodes: int, out: str | Path, seed: int = 0,
                    env_overrides: dict[str, Any] | None = None, shuffles: int = 2000,
                    log: Callable[[str], None] = print) -> dict[str, Any]:
    """Evaluate every checkpoint on the same goals of `map_name`; write goals.csv, policies.csv,
    across.json and goals.png to `out`; returns across.json's content."""
    if len(checkpoints) < 2:
        raise EvalError(f"comparing goals across policies needs at least two checkpoints, got {len(checkpoints)}")
    if episodes < 1:
        raise EvalError(f"--episodes must be >= 1, got {episodes}")
    outcomes: list[list[str]] = []
    policies: list[dict[str, Any]] = []
    first: tuple[Any, np.ndarray, Any, Any] | None = None
    for k, checkpoint in enumerate(checkpoints):
        policy, _, cfg, nav_map, start, goals, origin = prepare(checkpoint, map_name, episodes, seed, env_overrides)
        if first is None:
            first = (start, goals, nav_map, cfg)
        elif not (np.allclose(start, first[0]) and np.array_equal(goals, first[1])):
            raise EvalError(f"{checkpoint} gives other start or goals on {map_name} than {checkpoints[0]} (another env "
                            "config: a map that ships no goals samples them with the robot's clearances); compare like with like")
        row = [r["outcome"] for r in run_episodes(policy, cfg, nav_map, start, goals, seed)]
        outcomes.append(row)
        policies.append({"checkpoint": str(checkpoint), **{o: row.count(o) for o in OUTCOMES}})
        log(f"[{k + 1}/{len(checkpoints)}] {checkpoint}: {row.count('success')}/{len(row)} reached")
    assert first is not None
    start, goals, nav_map, cfg = first
    routes = goal_routes(nav_map, start, goals, cfg.robot_radius)
    matrix = np.array(outcomes, dtype=object)  # (policies, goals)
    per_goal = [{"episode": g, "goal": [float(goals[g][0]), float(goals[g][1])], "route": routes[g],
                 "policies": len(checkpoints), **{o: int(np.sum(matrix[:, g] == o)) for o in OUTCOMES}}
                for g in range(len(goals))]
    failed = matrix != "success"
    result = {"map": str(map_name), "episodes": len(goals), "seed": seed, "start": [float(x) for x in start],
              "policies": policies, "goals": per_goal, "outcomes": matrix.tolist(),
              "always_reached": int(np.sum(~failed.any(axis=0))), "never_reached": int(np.sum(failed.all(axis=0))),
              "concentration": concentration(failed, shuffles, seed)}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "across.json").write_text(json.dumps(result, indent=1))
    with (out / "goals.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["episode", "goal_x", "goal_y", "route", "policies", *OUTCOMES])
        for g in per_goal:
            writer.writerow([g["episode"], g["goal"][0], g["goal"][1], g["route"], g["policies"], *(g[o] for o in OUTCOMES)])
    with (out / "policies.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["checkpoint", *OUTCOMES])
        for p in policies:
            writer.writerow([p["checkpoint"], *(p[o] for o in OUTCOMES)])
    figure(out / "goals.png", result, nav_map)
    return result


def figure(path: Path, result: dict[str, Any], nav_map: Any) -> None:
    """The map with each goal coloured by the share of policies that reached it, and the histogram of goals by it."""
    from zenav.deploy.experiment.report_figures import _plt, _save, draw_map

    plt = _plt()
    n = len(result["policies"])
    reached = np.array([g["success"] / n for g in result["goals"]])
    xy = np.array([g["goal"] for g in result["goals"]])
    fig, (ax, hist) = plt.subplots(1, 2, figsize=(10.5, 4.6), gridspec_kw={"width_ratios": [1.15, 1]})
    draw_map(ax, nav_map)
    dots = ax.scatter(xy[:, 0], xy[:, 1], c=reached, cmap="RdYlGn", vmin=0, vmax=1, s=28, edgecolors="black", linewidths=0.4)
    ax.plot(result["start"][0], result["start"][1], marker="^", color="black", markersize=7, linestyle="none")
    ax.set_aspect("equal", adjustable="box")
    fig.colorbar(dots, ax=ax, fraction=0.046, pad=0.03, label=f"share of the {n} policies that reached the goal")
    ax.set_title(f"{result['map']}: {len(xy)} goals, {n} policies (start: triangle)", fontsize=9)
    bins = np.arange(n + 2) - 0.5
    hist.hist([g["success"] for g in result["goals"]], bins=bins, color="tab:blue", edgecolor="black")
    hist.set_xlabel("policies that reached the goal")
    hist.set_ylabel("goals")
    c = result["concentration"]
    if c["share"] is not None:
        hist.set_title(f"the worst {c['worst_goals']} goals hold {100 * c['share']:.0f}% of the {c['failures']} failures\n"
                       f"(each policy's failures on random goals: {100 * c['random_median']:.0f}%, "
                       f"95th percentile {100 * c['random_95']:.0f}%)", fontsize=9)
    _save(fig, path)

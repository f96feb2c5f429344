"""The report's figures, one function per figure: each draws into a PNG at `path` (matplotlib, Agg).

Bars and whiskers follow the paper's figures (8-15); the learning curves colour each run by its
algorithm and draw its line in the style of its reward; trajectories go over the map's walls and
obstacles when `common.maps` can load the map, on a blank frame otherwise.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from zenav.deploy.experiment.report_inputs import LEARNING_CURVE_KEYS, EvalResult, map_label
from zenav.deploy.experiment.report_stats import metric_values

OUTCOME_COLOURS = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:orange"}
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path, rect: tuple[float, float, float, float] | None = None) -> None:
    """Lay out, write `path` and free the figure."""
    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)


def figure_success(path: Path, success_rows: list[dict[str, Any]]) -> None:
    plt = _plt()
    maps = list(dict.fromkeys(row["map"] for row in success_rows))
    labels = list(dict.fromkeys(row["config"] for row in success_rows))
    width = 0.8 / max(len(maps), 1)
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(labels) + 2), 4.5))
    for m, map_name in enumerate(maps):
        xs, rates, lower, upper, paper_x, paper_y = [], [], [], [], [], []
        for row in success_rows:
            if row["map"] != map_name:
                continue
            x = labels.index(row["config"]) + (m - (len(maps) - 1) / 2) * width
            rate = 100 * (row["success_rate"] or 0.0)
            xs.append(x)
            rates.append(rate)
            lower.append(rate - 100 * row["ci_low"])
            upper.append(100 * row["ci_high"] - rate)
            if row["paper_pct"] is not None:
                paper_x.append(x)
                paper_y.append(row["paper_pct"])
        ax.bar(xs, rates, width=width * 0.95, label=f"{map_name} (ours)", yerr=[lower, upper], capsize=3)
        if paper_x:
            ax.scatter(paper_x, paper_y, marker="x", color="black", zorder=3, label="paper" if m == 0 else None)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Success rate per config, 95% Wilson interval (cf. Fig. 8 / 12)")
    ax.legend(fontsize=8)
    _save(fig, path)


def figure_per_episode(path: Path, results: list[EvalResult], indices: list[int], map_name: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, (title, field_name) in zip(axes, [("PathLength (m)", "path_length"), ("Time (s)", "time"), ("Steps", "steps")], strict=True):
        for result in results:
            ax.plot(indices, metric_values(result, indices, field_name), marker=".", label=result.label)
        ax.set_ylabel(title)
    axes[-1].xaxis.get_major_locator().set_params(integer=True)
    axes[-1].set_xlabel(f"goal index of the {len(indices)} common successful episodes")
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"Per-episode path length, time and steps on '{map_name}' (cf. Fig. 9 / 13)")
    _save(fig, path)


def figure_bars(path: Path, labels: list[str], panels: list[tuple[str, list[float | None], list[float]]],
                 title: str, paper: list[float | None] | None = None) -> None:  # fmt: skip
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(max(6, 0.9 * len(labels) + 2) * len(panels) / 1.4, 4.2), squeeze=False)
    for ax, (ylabel, values, errors) in zip(axes[0], panels, strict=True):
        heights = [0.0 if v is None else v for v in values]
        ax.bar(range(len(labels)), heights, yerr=errors, capsize=3, color="tab:blue")
        if paper is not None and any(p is not None for p in paper):
            ax.scatter([i for i, p in enumerate(paper) if p is not None], [p for p in paper if p is not None],
                       marker="x", color="black", zorder=3, label="paper")  # fmt: skip
            ax.legend(fontsize=8)
        ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")
        ax.set_ylabel(ylabel)
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


def _load_nav_map(map_name: str) -> tuple[Any, str]:
    """The map's geometry via common.maps, or (None, why not) so trajectories go on a blank frame."""
    try:
        from zenav.common.maps import load_map
    except Exception as err:  # a broken map module must not stop the report: the figure goes on a blank frame
        return None, f"common.maps could not be imported ({type(err).__name__}: {err})"
    try:
        return load_map(map_name), ""
    except Exception as err:
        return None, f"map {map_name!r} could not be loaded ({type(err).__name__}: {err})"


def draw_map(ax: Any, nav_map: Any) -> None:
    """The map's walls (black lines) and discs (grey) on `ax`, its limits set to the map's bounds.

    The walls go in as one LineCollection and the discs as one PatchCollection, not an artist each
    (a map has tens of segments, and the trajectories figure draws it in every panel)."""
    plt = _plt()
    from matplotlib.collections import LineCollection, PatchCollection

    segments = np.asarray(nav_map.segments, dtype=float).reshape(-1, 2, 2)
    if len(segments):
        ax.add_collection(LineCollection(segments, colors="black", linewidths=1))
    discs = [plt.Circle((cx, cy), radius) for cx, cy, radius in np.asarray(nav_map.circles).reshape(-1, 3)]
    if discs:
        ax.add_collection(PatchCollection(discs, facecolor="dimgray", edgecolor="dimgray"))
    xmin, ymin, xmax, ymax = nav_map.bounds
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)


def figure_trajectories(path: Path, results: list[EvalResult], map_name: str) -> str:
    """One panel per config, every episode's path over the map, coloured by outcome; returns a note."""
    plt = _plt()
    from matplotlib.collections import LineCollection

    nav_map, note = _load_nav_map(map_name)
    columns = min(3, len(results))
    rows = math.ceil(len(results) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 4.2 * rows), squeeze=False)
    for ax, result in zip(axes.flat, results):
        if nav_map is not None:
            draw_map(ax, nav_map)
        # one collection per outcome and one marker set each, not an artist per episode (64 per panel)
        paths: dict[str, list[np.ndarray]] = {}
        tracks: list[np.ndarray] = []
        goals: list[tuple[float, float]] = []
        starts: dict[tuple[float, float], None] = {}
        for episode in result.episodes:
            trajectory = episode.get("trajectory") or {}
            if trajectory.get("x") and trajectory.get("y"):
                paths.setdefault(episode["outcome"], []).append(np.column_stack([trajectory["x"], trajectory["y"]]))
            movers = episode.get("movers") or {}  # the moving obstacles' tracks, thin purple
            tracks += [np.column_stack([mx, my]) for mx, my in zip(movers.get("x", []), movers.get("y", []))]
            if episode.get("goal") is not None:
                goals.append((float(episode["goal"][0]), float(episode["goal"][1])))
            if episode.get("start") is not None:
                starts[(float(episode["start"][0]), float(episode["start"][1]))] = None
        for outcome, lines in paths.items():
            ax.add_collection(LineCollection(lines, colors=OUTCOME_COLOURS[outcome], linewidths=0.7, alpha=0.7))
        if tracks:
            ax.add_collection(LineCollection(tracks, colors="tab:purple", linewidths=0.4, alpha=0.5))
        if goals:
            ax.plot(*np.array(goals).T, linestyle="none", marker="*", color="tab:blue", markersize=4)
        if starts:
            ax.plot(*np.array(list(starts)).T, linestyle="none", marker="^", color="black", markersize=6)
        if nav_map is None:  # collections do not move the limits by themselves
            ax.autoscale_view()
        counts = result.summary["counts"]
        ax.set_title(f"{result.label}: {counts['success']} ok / {counts['collision']} hit / {counts['timeout']} t.o.", fontsize=9)
        ax.set_aspect("equal", adjustable="box")
    for ax in list(axes.flat)[len(results):]:
        ax.axis("off")
    fig.suptitle(f"Trajectories on '{map_label(map_name)}'" + ("" if nav_map is not None else " (map not drawn)")
                 + ("\n" if columns == 1 else "  ") + "green: success, red: collision, orange: timeout", fontsize=9)  # fmt: skip
    _save(fig, path, rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))  # room for the title above the first row of panels
    return note


CURVE_TITLES = {
    "eval_success_rate": "greedy success rate, eval map", "eval/success_rate": "greedy success rate, eval map",
    "success_rate": "success rate", "episode/success_rate": "training episodes: success rate (last 100)",
    "episode/collision_rate": "training episodes: collision rate (last 100)", "episode_return": "episode return",
    "episode/return": "training episodes: return (last 100)", "eval/return": "greedy return, eval map",
}  # fmt: skip
ALGO_COLOURS = {"SAC": "tab:blue", "TD3": "tab:orange", "DDPG": "tab:green"}
REWARD_LINESTYLES = {"Dense": "-", "SLAM": "--", "Sparse": ":"}


def _algo_reward(label: str) -> tuple[str, str]:
    """('SAC', 'Dense') from a curve label like 'SAC-Dense (sac-dense-s0)'."""
    algo, _, reward = label.split(" ")[0].partition("-")
    return algo, reward


def _curve_style(label: str) -> dict[str, Any]:
    """Colour by algorithm, line style by reward; labels that are not 'ALGO-Reward ...' get matplotlib's cycle."""
    algo, reward = _algo_reward(label)
    style: dict[str, Any] = {}
    if algo in ALGO_COLOURS:
        style["color"] = ALGO_COLOURS[algo]
    if reward in REWARD_LINESTYLES:
        style["linestyle"] = REWARD_LINESTYLES[reward]
    return style


def figure_learning_curves(path: Path, curves: dict[str, dict[str, list[tuple[float, float]]]]) -> list[str]:
    """One panel per LEARNING_CURVE_KEYS key that some run has, a line per run; returns the keys plotted.

    `curves`: run label -> key -> [(env step, value)]. No key plotted: nothing is written and [] returned.
    """
    keys = [key for key in LEARNING_CURVE_KEYS if any(key in series for series in curves.values())]
    if not keys:
        return []
    from matplotlib.ticker import FuncFormatter, PercentFormatter

    plt = _plt()
    cols = min(3, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows + 0.9), squeeze=False)
    handles: dict[str, Any] = {}
    for ax, key in zip(axes.flat, keys):
        for label, series in curves.items():
            if key in series:
                steps, values = zip(*series[key], strict=True)
                sparse = len(steps) <= 30  # evaluation points: mark them
                (line,) = ax.plot(steps, values, label=label, linewidth=1.4, marker="o" if sparse else None,
                                  markersize=3, **_curve_style(label))  # fmt: skip
                handles.setdefault(label, line)
        ax.set_title(CURVE_TITLES.get(key, key), fontsize=9)
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        if key.endswith("_rate"):
            ax.yaxis.set_major_formatter(PercentFormatter(1.0))
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    algos, rewards = list(ALGO_COLOURS), list(REWARD_LINESTYLES)

    def order(label: str) -> tuple[int, int, str]:  # SAC, TD3, DDPG x Dense, SLAM, Sparse, then the rest
        algo, reward = _algo_reward(label)
        return (algos.index(algo) if algo in algos else 9, rewards.index(reward) if reward in rewards else 9, label)

    labels = sorted(handles, key=order)
    fig.legend([handles[k] for k in labels], labels, loc="lower center", ncol=min(len(labels), 3 if len(labels) == 9 else 5),
               fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle("Learning curves (each run's metrics.jsonl): colour = algorithm, line style = reward", fontsize=10)
    _save(fig, path, rect=(0, 0.1 if len(handles) > 5 else 0.06, 1, 1))
    return keys

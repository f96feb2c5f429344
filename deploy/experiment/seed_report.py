"""The across-seeds report: experiment/seed_stats.py over the compact run data (experiment/seed_data.py).

`write_seed_report(runs, out, maps)` writes `out/seeds.md`, its tables as CSV/JSON (`seed_*.csv`,
`seed_*.json`), `seeds.json` (everything) and `figures/profile_<map>.png`, and returns the markdown
lines of the section, which `zenav experiment` also appends to report.md. The inputs are only the
data folder's files, so `zenav report --from-data DATA --out DIR` rebuilds all of it on a fresh clone.

What it holds, per the protocol (decisions during training on the validation map, the test maps
evaluated once at the end):

1. the test maps' difficulty (map_stats.map_difficulty, from the data's maps.json);
2. the budget of every run (one budget for all is the protocol; deviations are listed);
3. success per config and test map across seeds: mean and IQM with 95 % stratified-bootstrap
   intervals, and over all test maps together (runs x maps score matrix);
4. probability of improvement P(dense > slam), P(dense > sparse), P(slam > sparse) per algorithm, and
   P(SAC > TD3), P(SAC > DDPG), P(TD3 > DDPG) per reward (the paper's ordering);
4b. the paper's per-episode measures (path length, time, steps, jerk) of the successful episodes:
   per seed the median, then the median and range of those over the seeds;
5. performance profiles per test map (figure);
6. learning on the validation map per seed: env steps to 90 % greedy success, the final value and
   the churn (range and std) of the last 5 evaluations, and the curves (figure);
7. paired per-goal tests within each seed (dense vs slam, dense vs sparse, same seed, same goals):
   McNemar's exact test of success, and compare_jerk (Mann-Whitney U, Cliff's delta,
   Hodges-Lehmann ratio) of lin_jerk and ang_jerk over the goals both reached. Families for Holm:
   all McNemar tests of the report are one family; all lin_jerk tests one; all ang_jerk tests one.
   No t-test on raw jerk.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from zenav.deploy.experiment import seed_stats as ss
from zenav.deploy.experiment.report_format import fmt, fmt_p, jsonable, md_table, pct, slug, write_table
from zenav.deploy.experiment.report_inputs import ALGO_LABELS, ALGO_ORDER, REWARD_ORDER, config_label
from zenav.deploy.experiment.seed_data import RunData

PAIRS_POI = (("dense", "slam"), ("dense", "sparse"), ("slam", "sparse"))
"""P(A > B) per algorithm."""
ALGO_PAIRS_POI = (("sac", "td3"), ("sac", "ddpg"), ("td3", "ddpg"))
"""P(A > B) per reward: the paper's ordering SAC > TD3 > DDPG."""
EPISODE_METRICS = ("path_length", "time", "steps", "lin_jerk", "ang_jerk")
"""The paper's per-episode measures, over the successful episodes."""
PAIRS_PAIRED = (("dense", "slam"), ("dense", "sparse"))
"""Per-goal paired tests within each seed."""
JERK_METRICS = ("lin_jerk", "ang_jerk")
THRESHOLD = 0.9
CHURN_K = 5
ALPHA = 0.05


def _config_key(algo: str, reward: str) -> tuple[int, int, str, str]:
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else 9, REWARD_ORDER.index(reward) if reward in REWARD_ORDER else 9,
            algo, reward)  # fmt: skip


def _ci(point: float | None, lo: float | None, hi: float | None, as_pct: bool = True) -> str:
    f = pct if as_pct else fmt
    return "–" if point is None else f"{f(point)} [{f(lo)}, {f(hi)}]"


def _successes(episodes: list[dict[str, Any]]) -> np.ndarray:
    return np.array([e["outcome"] == "success" for e in episodes], dtype=bool)


class _Grid:
    """The runs by config and seed, and the test maps in order."""

    def __init__(self, runs: list[RunData], maps: list[str] | None) -> None:
        present = list(dict.fromkeys(m for r in runs for m in r.evals))
        self.maps = [m for m in maps if m in present] if maps else present
        self.configs = sorted(dict.fromkeys((r.algo, r.reward) for r in runs), key=lambda c: _config_key(*c))
        self.runs = {c: sorted([r for r in runs if (r.algo, r.reward) == c], key=lambda r: r.seed) for c in self.configs}

    def scores(self, config: tuple[str, str], maps: list[str]) -> tuple[np.ndarray, list[int]]:
        """(seeds, maps) success rates of the config's runs evaluated on all of `maps`, and those seeds."""
        runs = [r for r in self.runs.get(config, []) if all(m in r.evals and r.evals[m] for m in maps)]
        return np.array([[ss.success_rate(r.evals[m]) for m in maps] for r in runs]), [r.seed for r in runs]


# -------------------------------------------------------------------------------------------- tables


def map_rows(maps: list[str], difficulty: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for m in maps:
        d = difficulty.get(m) or {}
        rows.append({"map": m, **{k: d.get(k) for k in ("goals", "straight_line_share", "mean_straight", "mean_path",
                                                          "path_ratio", "longest_path", "unreachable", "free_area")}})  # fmt: skip
    return rows


def budget_rows(runs: list[RunData]) -> list[dict[str, Any]]:
    return [{"run": r.name, "algo": r.algo, "reward": r.reward, "seed": r.seed,
             "budget_steps": (r.summary.get("budget") or {}).get("steps"),
             "budget_minutes": (r.summary.get("budget") or {}).get("minutes"),
             "env_steps": r.summary.get("env_steps"), "updates": r.summary.get("updates"),
             "budget_raised_from": r.summary.get("budget_raised_from"), "stop_reason": r.summary.get("stop_reason")}
            for r in sorted(runs, key=lambda r: (*_config_key(r.algo, r.reward), r.seed))]  # fmt: skip


def success_rows(grid: _Grid, reps: int, seed: int) -> list[dict[str, Any]]:
    rows = []
    for config in grid.configs:
        for task in [[m] for m in grid.maps] + ([grid.maps] if len(grid.maps) > 1 else []):
            scores, seeds = grid.scores(config, task)
            if not seeds:
                continue
            m, q = ss.mean_interval(scores, reps=reps, seed=seed), ss.iqm_interval(scores, reps=reps, seed=seed)
            rows.append({"algo": config[0], "reward": config[1], "config": config_label(*config),
                         "map": task[0] if len(task) == 1 else "all test maps", "seeds": len(seeds),
                         "seed_list": seeds, "mean": m["point"], "mean_lo": m["lo"], "mean_hi": m["hi"],
                         "iqm": q["point"], "iqm_lo": q["lo"], "iqm_hi": q["hi"],
                         "per_seed": scores.mean(axis=1).tolist(), "reps": reps})  # fmt: skip
    return rows


def final_value(curve: list[tuple[float, float]]) -> tuple[float, float]:
    """(step, value) of a curve's last evaluation."""
    return max(curve)


def summary_rows(grid: _Grid, success: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per config: seeds, mean final validation success, and from `success` (success_rows) each test
    map's mean [CI] and the IQM [CI] over all test maps."""
    by = {(r["algo"], r["reward"], r["map"]): r for r in success}
    rows = []
    for config in grid.configs:
        runs = grid.runs[config]
        finals = [final_value(r.curve)[1] for r in runs if r.curve]
        row: dict[str, Any] = {"algo": config[0], "reward": config[1], "config": config_label(*config), "seeds": len(runs),
                               "validation_final": float(np.mean(finals)) if finals else None}  # fmt: skip
        for m in grid.maps:
            r = by.get((*config, m), {})
            row.update({f"{m}_mean": r.get("mean"), f"{m}_lo": r.get("mean_lo"), f"{m}_hi": r.get("mean_hi")})
        # all test maps: success_rows' pooled row, or the single map's own when there is only one
        r = by.get((*config, "all test maps" if len(grid.maps) > 1 else (grid.maps or [""])[0]), {})
        row.update({"all_iqm": r.get("iqm"), "all_lo": r.get("iqm_lo"), "all_hi": r.get("iqm_hi")})
        rows.append(row)
    return rows


def improvement_rows(grid: _Grid, reps: int, seed: int) -> list[dict[str, Any]]:
    """P(A > B) per map and over all test maps: rewards within each algorithm, then algorithms within each reward."""
    pairs = [({"algo": algo}, (algo, a), (algo, b), a, b) for algo in dict.fromkeys(a for a, _ in grid.configs)
             for a, b in PAIRS_POI]
    pairs += [({"reward": reward}, (a, reward), (b, reward), a, b) for reward in dict.fromkeys(r for _, r in grid.configs)
              for a, b in ALGO_PAIRS_POI]  # fmt: skip
    rows = []
    for within, config_a, config_b, a, b in pairs:
        if config_a not in grid.runs or config_b not in grid.runs:
            continue
        for task in ([grid.maps] if len(grid.maps) > 1 else []) + [[m] for m in grid.maps]:
            x, sx = grid.scores(config_a, task)
            y, sy = grid.scores(config_b, task)
            if not sx or not sy:
                continue
            p = ss.probability_of_improvement(x, y, reps=reps, seed=seed)
            rows.append({**within, "a": a, "b": b, "map": task[0] if len(task) == 1 else "all test maps",
                         "seeds_a": len(sx), "seeds_b": len(sy), "p": p["point"], "lo": p["lo"], "hi": p["hi"],
                         "reps": reps})  # fmt: skip
    return rows


def _within(row: dict[str, Any]) -> str:
    """What an improvement row holds fixed: the algorithm (rewards compared) or the reward (algorithms compared)."""
    return ALGO_LABELS.get(row["algo"], row["algo"]) if row.get("algo") else f"{row['reward']} reward"


def _compared(row: dict[str, Any], side: str) -> str:
    return row[side] if row.get("algo") else ALGO_LABELS.get(row[side], row[side])


def seed_medians(runs: list[RunData], map_name: str, key: str) -> list[float]:
    """Per run, the median of `key` over its successful episodes on `map_name` (runs without one left out)."""
    medians = []
    for r in runs:
        values = [float(e[key]) for e in r.evals[map_name] if e["outcome"] == "success" and np.isfinite(float(e[key]))]
        if values:
            medians.append(float(np.median(values)))
    return medians


def episode_rows(grid: _Grid) -> list[dict[str, Any]]:
    """Per config and test map: the successful episodes' measures, the median per seed, then over the seeds
    their median, min and max (a seed without a success contributes nothing to that map's row)."""
    rows = []
    for config in grid.configs:
        for m in grid.maps:
            runs = [r for r in grid.runs[config] if r.evals.get(m)]
            if not runs:
                continue
            row: dict[str, Any] = {"algo": config[0], "reward": config[1], "config": config_label(*config), "map": m,
                                   "seeds": len(runs), "successes": 0, "episodes": 0}  # fmt: skip
            per_seed: dict[str, list[float]] = {}
            for r in runs:
                row["successes"] += sum(e["outcome"] == "success" for e in r.evals[m])
                row["episodes"] += len(r.evals[m])
            for k in EPISODE_METRICS:
                per_seed[k] = seed_medians(runs, m, k)
            row["seeds_with_success"] = len(per_seed["steps"])
            for k, values in per_seed.items():
                row[f"{k}_median"] = float(np.median(values)) if values else None
                row[f"{k}_min"] = min(values) if values else None
                row[f"{k}_max"] = max(values) if values else None
            rows.append(row)
    return rows


def mean_curve(curves: list[list[tuple[float, float]]], points: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """The mean of several (step, value) curves on one grid of steps where all of them were evaluated.

    Distributed runs evaluate at slightly different env steps (10 112 in one seed, 10 240 in another),
    so each curve is linearly interpolated onto `points` steps from the latest first step to the earliest
    last step; (empty, empty) when those do not overlap."""
    curves = [sorted(c) for c in curves if c]
    if not curves:
        return np.array([]), np.array([])
    lo, hi = max(c[0][0] for c in curves), min(c[-1][0] for c in curves)
    if hi < lo:
        return np.array([]), np.array([])
    steps = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    values = [np.interp(steps, [x for x, _ in c], [y for _, y in c]) for c in curves]
    return steps, np.mean(values, axis=0)


def figure_learning_curves(path: Path, grid: _Grid) -> Path | None:
    """One panel per algorithm: greedy success on the validation map against env steps, a thin line per
    seed and the mean over the seeds (at the env steps all of them were evaluated at) per reward."""
    curves = {c: [r.curve for r in grid.runs[c] if r.curve] for c in grid.configs}
    algos = [a for a in dict.fromkeys(a for a, _ in grid.configs) if any(curves[(a, r)] for r in REWARD_ORDER if (a, r) in curves)]
    if not algos:
        return None
    from zenav.deploy.experiment.report_figures import _plt as pyplot
    from zenav.deploy.experiment.report_figures import _save as save_figure

    plt = pyplot()
    colors = {"sparse": "tab:blue", "slam": "tab:orange", "dense": "tab:green"}
    fig, axes = plt.subplots(1, len(algos), figsize=(4.2 * len(algos), 3.6), sharey=True, squeeze=False)
    for ax, algo in zip(axes[0], algos):
        for reward in REWARD_ORDER:
            runs = curves.get((algo, reward)) or []
            if not runs:
                continue
            color = colors.get(reward)
            for curve in runs:
                xs, ys = zip(*sorted(curve))
                ax.plot(np.array(xs) / 1000, ys, color=color, alpha=0.25, linewidth=0.8)
            grid_steps, mean = mean_curve(runs)
            if len(grid_steps):
                ax.plot(grid_steps / 1000, mean, color=color, linewidth=2.0, label=f"{reward} ({len(runs)} seeds)")
        ax.set_title(ALGO_LABELS.get(algo, algo))
        ax.set_xlabel("env steps (thousands)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    axes[0][0].set_ylabel("greedy success on validation")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    return path


def learning_rows(grid: _Grid, threshold: float, k: int) -> list[dict[str, Any]]:
    rows = []
    for config in grid.configs:
        for r in grid.runs[config]:
            row = {"algo": r.algo, "reward": r.reward, "config": config_label(*config), "seed": r.seed,
                   "evaluations": len(r.curve), "threshold": threshold, "steps_to_threshold": None, "final": None,
                   "final_step": None, "churn_k": None, "churn_min": None, "churn_max": None, "churn_range": None,
                   "churn_std": None}  # fmt: skip
            if r.curve:
                last = final_value(r.curve)
                c = ss.churn(r.curve, k)
                row.update(steps_to_threshold=ss.steps_to_threshold(r.curve, threshold), final=last[1], final_step=last[0],
                           churn_k=c["k"], churn_min=c["min"], churn_max=c["max"], churn_range=c["range"], churn_std=c["std"])
            rows.append(row)
    return rows


def paired_rows(grid: _Grid, reps: int, seed: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """McNemar rows, jerk rows (Holm-adjusted per family) and notes on what could not be paired."""
    mcnemar, jerk, notes = [], [], []
    for algo in dict.fromkeys(a for a, _ in grid.configs):
        for a, b in PAIRS_PAIRED:
            runs_a = {r.seed: r for r in grid.runs.get((algo, a), [])}
            runs_b = {r.seed: r for r in grid.runs.get((algo, b), [])}
            for m in grid.maps:
                for s in sorted(set(runs_a) & set(runs_b)):
                    ea, eb = runs_a[s].evals.get(m), runs_b[s].evals.get(m)
                    if not ea or not eb:
                        continue
                    n = min(len(ea), len(eb))
                    if len(ea) != len(eb):
                        notes.append(f"{algo}-{a}-s{s} vs {algo}-{b}-s{s} on {m}: {len(ea)} vs {len(eb)} episodes; "
                                     f"the first {n} goals are paired")  # fmt: skip
                    mismatch = [i for i in range(n) if ea[i].get("goal") and eb[i].get("goal")
                                and not np.allclose(ea[i]["goal"], eb[i]["goal"], atol=1e-6)]  # fmt: skip
                    if mismatch:
                        notes.append(f"{algo}-{a}-s{s} vs {algo}-{b}-s{s} on {m}: goals differ at {len(mismatch)} "
                                     "index(es); those pairs compare different goals")  # fmt: skip
                    sa, sb = _successes(ea[:n]), _successes(eb[:n])
                    test = ss.mcnemar_exact(sa, sb)
                    base = {"algo": algo, "a": a, "b": b, "map": m, "seed": s}
                    mcnemar.append({**base, "n": n, "success_a": int(sa.sum()), "success_b": int(sb.sum()),
                                    "b_only_a": test["b"], "c_only_b": test["c"], "p": test["p"]})  # fmt: skip
                    both = np.flatnonzero(sa & sb)
                    for metric in JERK_METRICS:
                        row = {**base, "metric": metric, "n_common": int(both.size)}
                        if both.size == 0:
                            jerk.append({**row, "p": None, "note": "no goal reached by both"})
                            continue
                        res = ss.compare_jerk([ea[i][metric] for i in both], [eb[i][metric] for i in both], reps=reps, seed=seed)
                        jerk.append({**row, **{k: res[k] for k in ("median_a", "median_b", "median_ratio", "hl_ratio", "hl_lo",
                                                                   "hl_hi", "cliffs_delta", "delta_lo", "delta_hi", "u", "p")},
                                     "note": ""})  # fmt: skip
    _holm(mcnemar)
    for metric in JERK_METRICS:
        _holm([r for r in jerk if r["metric"] == metric])
    return mcnemar, jerk, notes


def _holm(rows: list[dict[str, Any]]) -> None:
    """Holm-adjust the rows' "p" as one family (rows without a p get none) into "p_holm" and "reject"."""
    tested = [r for r in rows if r.get("p") is not None]
    adjusted = ss.holm([r["p"] for r in tested]) if tested else []
    for r in rows:
        r.update(p_holm=None, reject=None, family_size=len(tested))
    for r, p in zip(tested, adjusted):
        r.update(p_holm=p, reject=bool(p <= ALPHA))


# ----------------------------------------------------------------------------------------- document


def write_seed_report(runs: list[RunData], out: Path, maps: list[str] | None = None,
                      difficulty: dict[str, dict[str, Any]] | None = None, reps: int = ss.DEFAULT_REPS, seed: int = 0,
                      threshold: float = THRESHOLD, churn_k: int = CHURN_K, heading: str = "#") -> list[str]:
    """Write out/seeds.md with its tables and figures; return the markdown lines (the H1 title is `heading`).

    `maps`: the test maps in order (default: every map the runs were evaluated on, in the order first
    seen); `difficulty`: map -> map_difficulty (data's maps.json); `reps`, `seed`: bootstrap resamples and
    their seed (the same inputs give the same intervals).
    """
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    grid = _Grid(runs, maps)
    h2 = heading + "#"
    tables: dict[str, list[dict[str, Any]]] = {}
    md = [f"{heading} Across training seeds (seed_stats)", "",
          f"{len(runs)} training runs of {len(grid.configs)} configs; test maps {', '.join(grid.maps) or '–'}. "
          "Rebuilt from the compact data alone (`zenav report --from-data DATA --out DIR`). Every interval is a "
          f"95 % percentile bootstrap with {reps} resamples (seed {seed}); runs are the unit of the across-seed "
          "statistics, goals the unit of the paired tests within a seed.", ""]  # fmt: skip

    success = success_rows(grid, reps, seed)
    tables["seed_summary"] = rows = summary_rows(grid, success)
    md += [f"{h2} Summary", "",
           "Per config: training seeds, the final greedy success on the validation map (mean over seeds; the map every "
           "in-training decision used), and the mean success on each test map with its 95 % stratified-bootstrap "
           "interval over the seeds; the last column is the IQM over all test maps and seeds. The sections below hold "
           "the details.", ""]  # fmt: skip
    md += [md_table(["Config", "Seeds", "Validation (final)", *grid.maps, "IQM, all test maps"],
                    [[r["config"], str(r["seeds"]), pct(r["validation_final"]),
                      *(_ci(r[f"{m}_mean"], r[f"{m}_lo"], r[f"{m}_hi"]) for m in grid.maps),
                      _ci(r["all_iqm"], r["all_lo"], r["all_hi"])] for r in rows]), ""]  # fmt: skip

    tables["seed_maps"] = rows = map_rows(grid.maps, difficulty or {})
    md += [f"{h2} Test maps", "", "Difficulty from the geometry alone (`common/map_stats.map_difficulty`): the share of goals "
           "reachable on a straight line from the start, and the mean ratio of the shortest path to the straight distance "
           "(an 8-connected raster path: an empty room scores 1.00-1.08).", ""]  # fmt: skip
    md += [md_table(["Map", "Goals", "Straight-line share", "Mean straight m", "Mean path m", "Path / straight", "Unreachable"],
                    [[r["map"], fmt(r["goals"]), pct(r["straight_line_share"]), fmt(r["mean_straight"], 2),
                      fmt(r["mean_path"], 2), fmt(r["path_ratio"]), fmt(r["unreachable"])] for r in rows]), ""]  # fmt: skip

    tables["seed_budget"] = rows = budget_rows(runs)
    budgets = sorted({(r["budget_steps"], r["budget_minutes"]) for r in rows}, key=str)
    steps = [r["env_steps"] for r in rows if r["env_steps"] is not None]
    raised = [r["run"] for r in rows if r["budget_raised_from"]]
    md += [f"{h2} Budget", ""]
    md.append(("One budget for every run: " if len(budgets) == 1 else f"**{len(budgets)} different budgets** among the runs: ")
              + "; ".join(f"{s if s is not None else '–'} env steps / {m if m is not None else '–'} min" for s, m in budgets)
              + (f"; env steps trained {min(steps):,}-{max(steps):,}." if steps else "."))  # fmt: skip
    if raised:
        md.append(f"**Budget raised after a first training** (continued from a checkpoint): {', '.join(raised)}.")
    md.append("")

    tables["seed_success"] = rows = success
    md += [f"{h2} Success on the test maps across seeds", "",
           "Per config the per-seed success rates (each over the map's goals); mean and interquartile mean (IQM, "
           "`scipy.stats.trim_mean(0.25)` over all values of the row: it trims int(0.25 n) from each end, so a "
           "single map with fewer than 4 seeds equals the mean, while 'all test maps' with 3 seeds x 3 maps trims 2 "
           "at each end) with "
           "95 % stratified-bootstrap intervals over the seeds. 'all test maps' pools the maps as tasks (seeds "
           "resampled within each map).", ""]  # fmt: skip
    md += [md_table(["Config", "Map", "Seeds", "Mean [95% CI]", "IQM [95% CI]", "Per seed"],
                    [[r["config"], r["map"], str(r["seeds"]), _ci(r["mean"], r["mean_lo"], r["mean_hi"]),
                      _ci(r["iqm"], r["iqm_lo"], r["iqm_hi"]),
                      ", ".join(f"s{s} {pct(v)}" for s, v in zip(r["seed_list"], r["per_seed"]))] for r in rows]), ""]  # fmt: skip

    tables["seed_improvement"] = rows = improvement_rows(grid, reps, seed)
    md += [f"{h2} Probability of improvement", "",
           "P(A > B): the chance that a seed of A beats a seed of B on a map (ties 1/2), averaged over the maps, "
           "with a 95 % bootstrap interval (each config's seeds resampled independently). 0.5 is no difference.", ""]  # fmt: skip
    md += [md_table(["Within", "Comparison", "Map", "Seeds", "P(A > B) [95% CI]"],
                    [[_within(r), f"P({_compared(r, 'a')} > {_compared(r, 'b')})", r["map"],
                      f"{r['seeds_a']} / {r['seeds_b']}", _ci(r["p"], r["lo"], r["hi"], as_pct=False)] for r in rows]), ""]  # fmt: skip

    tables["seed_episodes"] = rows = episode_rows(grid)
    md += [f"{h2} Paths of the successful episodes", "",
           "The paper's per-episode measures over the episodes that reached their goal: per seed the median, then the "
           "median over the seeds and [min, max] of the per-seed medians. Configs reach different goals, so these "
           "compare paths only loosely; the paired tests below compare the same goals. Jerk in (m/s³)² and (rad/s³)².", ""]  # fmt: skip
    md += [md_table(["Config", "Map", "Successes", "Path m", "Time s", "Steps", "Linear jerk", "Angular jerk"],
                    [[r["config"], r["map"], f"{r['successes']}/{r['episodes']}",
                      *(("–" if r[f"{k}_median"] is None else
                         f"{fmt(r[f'{k}_median'], d)} [{fmt(r[f'{k}_min'], d)}, {fmt(r[f'{k}_max'], d)}]")
                        for k, d in (("path_length", 2), ("time", 1), ("steps", 0), ("lin_jerk", 0), ("ang_jerk", 0)))]
                     for r in rows]), ""]  # fmt: skip

    md += [f"{h2} Performance profiles", "",
           "Per test map, the fraction of a config's seeds whose success rate exceeds τ, with a 95 % "
           "stratified-bootstrap band.", ""]  # fmt: skip
    figures = []
    for m in grid.maps:
        by_config = {config_label(*c): s for c in grid.configs for s, seeds in [grid.scores(c, [m])] if seeds}
        if not by_config:
            continue
        name = f"profile_{slug(m)}.png"
        ss.figure_performance_profiles(out / "figures" / name, by_config, xlabel=f"success rate τ on '{m}'", reps=reps, seed=seed)
        figures.append(f"figures/{name}")
        md += [f"![performance profile on {m}](figures/{name})", ""]

    curve_figure = figure_learning_curves(out / "figures" / "learning_validation.png", grid)
    tables["seed_learning"] = rows = learning_rows(grid, threshold, churn_k)
    md += [f"{h2} Learning on the validation map", "",
           f"From each run's metrics.jsonl (`eval/success_rate`, greedy success on the learning-curve map): the first "
           f"env step at which it reached {pct(threshold)} ('–': never), the last evaluation, and beside it the churn "
           f"over the last {churn_k} evaluations (min-max and population std): a run whose success swings is only as "
           "good as the checkpoint it happened to stop at.", ""]  # fmt: skip
    if curve_figure is not None:
        figures.append("figures/learning_validation.png")
        md += ["![greedy success on the validation map during training](figures/learning_validation.png)", ""]
    md += [md_table(["Config", "Seed", "Evals", f"Steps to {pct(threshold)}", "Final (step)", f"Last {churn_k}: min-max",
                     "Std"],
                    [[r["config"], str(r["seed"]), str(r["evaluations"]),
                      "–" if r["steps_to_threshold"] is None else f"{r['steps_to_threshold']:,}",
                      "–" if r["final"] is None else f"{pct(r['final'])} ({int(r['final_step']):,})",
                      "–" if r["churn_min"] is None else f"{pct(r['churn_min'])}-{pct(r['churn_max'])}",
                      fmt(r["churn_std"])] for r in rows]), ""]  # fmt: skip
    reached = {}
    for r in rows:
        reached.setdefault(r["config"], []).append(r["steps_to_threshold"])
    md += [md_table(["Config", f"Seeds reaching {pct(threshold)}", "Median steps (those that did)"],
                    [[c, f"{sum(v is not None for v in vs)}/{len(vs)}",
                      fmt(float(np.median([v for v in vs if v is not None])), 0) if any(v is not None for v in vs) else "–"]
                     for c, vs in reached.items()]), ""]  # fmt: skip

    mcnemar, jerk, notes = paired_rows(grid, reps, seed)
    tables["seed_mcnemar"], tables["seed_jerk"] = mcnemar, jerk
    md += [f"{h2} Paired per-goal tests within each seed", "",
           "Within one training seed, the two rewards' policies on the same goals of a test map. Success: McNemar's "
           "exact test (b: goals only A reached, c: only B). Jerk: over the goals both reached, Mann-Whitney U "
           "(`compare_jerk`; no t-test, jerk is heavy-tailed), the Hodges-Lehmann ratio A/B of the log values and "
           "Cliff's delta (< 0: A smoother), with 95 % bootstrap intervals. Holm's correction over each family: "
           f"all {len(mcnemar)} McNemar tests are one family, all lin_jerk tests one, all ang_jerk tests one; "
           f"'Holm p' ≤ {ALPHA} in bold.", ""]  # fmt: skip
    md += ["Success (McNemar):", "",
           md_table(["Algorithm", "Map", "Seed", "A vs B", "Success A / B", "b / c", "p", "Holm p"],
                    [[ALGO_LABELS.get(r["algo"], r["algo"]), r["map"], str(r["seed"]), f"{r['a']} vs {r['b']}",
                      f"{r['success_a']}/{r['n']} / {r['success_b']}/{r['n']}", f"{r['b_only_a']} / {r['c_only_b']}",
                      fmt_p(r["p"]), _bold_p(r)] for r in mcnemar]), ""]  # fmt: skip
    for metric in JERK_METRICS:
        sub = [r for r in jerk if r["metric"] == metric]
        md += [f"{metric} over the goals both reached:", "",
               md_table(["Algorithm", "Map", "Seed", "A vs B", "n", "Median A", "Median B", "HL ratio A/B [95% CI]",
                         "Cliff's δ [95% CI]", "p (U)", "Holm p"],
                        [[ALGO_LABELS.get(r["algo"], r["algo"]), r["map"], str(r["seed"]), f"{r['a']} vs {r['b']}",
                          str(r["n_common"]), fmt(r.get("median_a")), fmt(r.get("median_b")),
                          _ci(r.get("hl_ratio"), r.get("hl_lo"), r.get("hl_hi"), as_pct=False),
                          _ci(r.get("cliffs_delta"), r.get("delta_lo"), r.get("delta_hi"), as_pct=False),
                          fmt_p(r["p"]) if r["p"] is not None else r["note"], _bold_p(r)] for r in sub]), ""]  # fmt: skip
    if notes:
        md += ["Pairing notes:", "", *[f"- {n}" for n in notes], ""]

    for name, rows in tables.items():
        write_table(out, name, rows)
    md += [f"Tables: {', '.join(f'`{n}.csv`' for n in tables)} (and .json) beside this file.", ""]
    data = {"maps": grid.maps, "configs": [config_label(*c) for c in grid.configs], "runs": [r.name for r in runs],
            "reps": reps, "seed": seed, "threshold": threshold, "churn_k": churn_k, "alpha": ALPHA, "figures": figures,
            "notes": notes, **tables}  # fmt: skip
    (out / "seeds.json").write_text(json.dumps(jsonable(data), indent=1, allow_nan=False))
    (out / "seeds.md").write_text("\n".join(md) + "\n")
    return md


def _bold_p(row: dict[str, Any]) -> str:
    if row.get("p_holm") is None:
        return "–"
    text = fmt_p(row["p_holm"])
    return f"**{text}**" if row["reject"] else text


__all__ = ["write_seed_report", "PAIRS_POI", "PAIRS_PAIRED", "JERK_METRICS"]

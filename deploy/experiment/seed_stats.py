"""Statistics across training seeds: aggregates with intervals, paired tests, and learning-curve summaries.

The experiment trains several seeds per config and evaluates each final policy on the test maps
(64 episodes per map: one start, the map's 64 fixed goals). The functions here turn those results
into numbers that hold across seeds. numpy and scipy only.

Conventions:

- A *score matrix* is a float array of shape (runs, tasks): one row per training seed, one
  column per task (here: a test map), e.g. each run's success rate on each map (`score_matrix`).
  A 1-D array is one task.
- Intervals are percentile bootstrap intervals from a seeded `numpy.random.default_rng`, so
  the same inputs and seed give the same interval. *Stratified* bootstrap resamples the runs
  (rows) with replacement within each task (column) independently, as rliable does
  (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
  NeurIPS; the `rliable` library).
- Per-episode comparisons (jerk, paired success) use rank or exact tests, never a t-test on
  raw jerk, whose distribution is heavy-tailed.

Sources: IQM, stratified bootstrap, probability of improvement and performance profiles follow
Agarwal et al. (2021); McNemar's test follows McNemar (1947), "Note on the sampling error of the
difference between correlated proportions or percentages", Psychometrika 12; the multiple-test
correction is Holm (1979), "A simple sequentially rejective multiple test procedure", Scand. J.
Statist. 6; Cliff's delta is Cliff (1993), "Dominance statistics", Psychol. Bull. 114; the
Hodges-Lehmann shift is Hodges and Lehmann (1963), Ann. Math. Statist. 34.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

DEFAULT_REPS = 2000
"""Bootstrap resamples unless told otherwise."""
DEFAULT_CONFIDENCE = 0.95


# ---------------------------------------------------------------------------------------------
# Score matrices


def _matrix(scores: Any) -> np.ndarray:
    """(runs, tasks) float64 array; a 1-D input is one task. No NaN allowed."""
    arr = np.asarray(scores, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"expected a (runs, tasks) score matrix with at least one run and task, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("score matrix holds a non-finite value")
    return arr


def success_rate(episodes: Sequence[Mapping[str, Any]]) -> float:
    """Fraction of episode records (`episodes.json` rows) whose outcome is "success"."""
    if not episodes:
        raise ValueError("no episodes")
    return sum(e["outcome"] == "success" for e in episodes) / len(episodes)


def score_matrix(runs: Sequence[Mapping[str, Sequence[Mapping[str, Any]]]], tasks: Sequence[str]) -> np.ndarray:
    """(runs, tasks) success rates: `runs[i][task]` is run i's episode list on that map (episodes.json)."""
    return np.array([[success_rate(run[task]) for task in tasks] for run in runs], dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Aggregates and the stratified bootstrap (Agarwal et al. 2021)


def iqm(scores: Any) -> float:
    """Interquartile mean of all scores (runs x tasks pooled): the mean of the middle 50 %.

    rliable's definition (Agarwal et al. 2021, `rliable.metrics.aggregate_iqm`):
    `scipy.stats.trim_mean(scores, 0.25, axis=None)`, which drops int(0.25 n) values at each end
    of the sorted scores (so for n not a multiple of 4 it trims slightly less than a quarter).
    """
    return float(stats.trim_mean(_matrix(scores), 0.25, axis=None))


def mean(scores: Any) -> float:
    """Mean of all scores (runs x tasks pooled), rliable's `aggregate_mean` for equal runs per task."""
    return float(np.mean(_matrix(scores)))


def _iqm_rows(values: np.ndarray) -> np.ndarray:
    """`iqm` of each row of a (reps, n) array at once: trim int(0.25 n) sorted values at each end, mean the rest."""
    n = values.shape[1]
    cut = int(0.25 * n)
    return np.sort(values, axis=1)[:, cut:n - cut].mean(axis=1)


_ROW_STATISTICS: dict[Callable[[np.ndarray], float], Callable[[np.ndarray], np.ndarray]] = {
    iqm: _iqm_rows, mean: lambda values: values.mean(axis=1)}
"""Statistics the bootstrap evaluates on all resamples in one numpy call (pooled over runs and tasks)."""


def _stratified_indices(rng: np.random.Generator, runs: int, tasks: int, reps: int) -> np.ndarray:
    """(reps, runs, tasks) row indices: per resample and task, `runs` draws of a run with replacement."""
    return rng.integers(0, runs, size=(reps, runs, tasks))


def _percentile_interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.percentile(values, [100 * alpha, 100 * (1 - alpha)], axis=0)
    return float(lo), float(hi)


def stratified_bootstrap(scores: Any, statistic: Callable[[np.ndarray], float] = iqm, reps: int = DEFAULT_REPS,
                         confidence: float = DEFAULT_CONFIDENCE, seed: int = 0) -> dict[str, float]:
    """A statistic of a (runs, tasks) score matrix with its stratified percentile bootstrap interval.

    Each of `reps` resamples draws, for every task independently, as many runs as there are with
    replacement (Agarwal et al. 2021, §4 and rliable's `StratifiedBootstrap`), and evaluates
    `statistic` on the resampled matrix; the interval is the (1 - confidence) / 2 and
    (1 + confidence) / 2 percentiles of those values. Returns {"point", "lo", "hi", "reps"}.
    """
    arr = _matrix(scores)
    if reps < 1:
        raise ValueError("reps must be >= 1")
    runs, tasks = arr.shape
    rng = np.random.default_rng(seed)
    idx = _stratified_indices(rng, runs, tasks, reps)
    resampled = np.take_along_axis(arr[None, :, :], idx, axis=1)  # (reps, runs, tasks)
    rows = _ROW_STATISTICS.get(statistic)
    values = rows(resampled.reshape(reps, -1)) if rows else np.array([statistic(m) for m in resampled])
    lo, hi = _percentile_interval(values, confidence)
    return {"point": float(statistic(arr)), "lo": lo, "hi": hi, "reps": reps}


def iqm_interval(scores: Any, reps: int = DEFAULT_REPS, confidence: float = DEFAULT_CONFIDENCE,
                 seed: int = 0) -> dict[str, float]:
    """IQM (`iqm`) with its stratified bootstrap interval (`stratified_bootstrap`)."""
    return stratified_bootstrap(scores, iqm, reps, confidence, seed)


def mean_interval(scores: Any, reps: int = DEFAULT_REPS, confidence: float = DEFAULT_CONFIDENCE,
                  seed: int = 0) -> dict[str, float]:
    """Mean (`mean`) with its stratified bootstrap interval (`stratified_bootstrap`)."""
    return stratified_bootstrap(scores, mean, reps, confidence, seed)


# ---------------------------------------------------------------------------------------------
# Probability of improvement (Agarwal et al. 2021, §4)


def _prob_greater(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 over all pairs of one task's scores (the Mann-Whitney U / (n m))."""
    diff = x[:, None] - y[None, :]
    return float(np.mean((diff > 0) + 0.5 * (diff == 0)))


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.mean([_prob_greater(x[:, t], y[:, t]) for t in range(x.shape[1])]))


def probability_of_improvement(x: Any, y: Any, reps: int = DEFAULT_REPS, confidence: float = DEFAULT_CONFIDENCE,
                               seed: int = 0) -> dict[str, float]:
    """P(X > Y): the chance that a run of config X beats a run of config Y on a task, averaged over tasks.

    Per task, the Mann-Whitney statistic U / (n m) over all n x m pairs of runs, a tie counting
    1/2; then the mean over tasks (Agarwal et al. 2021, §4, rliable's `probability_of_improvement`).
    x is (n, tasks) and y (m, tasks), the same tasks; n and m may differ. The interval resamples
    the runs of x and of y independently within each task (rliable's `StratifiedIndependentBootstrap`).
    Returns {"point", "lo", "hi", "reps"}.
    """
    a, b = _matrix(x), _matrix(y)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must have the same tasks, got {a.shape[1]} and {b.shape[1]} columns")
    rng = np.random.default_rng(seed)
    ia, ib = np.empty((reps, *a.shape), np.int64), np.empty((reps, *b.shape), np.int64)
    for r in range(reps):  # the draws in their original order, so a seed gives the interval it always gave
        ia[r] = rng.integers(0, a.shape[0], size=a.shape)
        ib[r] = rng.integers(0, b.shape[0], size=b.shape)
    values = np.empty(reps)
    chunk = max(1, 4_000_000 // (a.size * b.shape[0]))  # resamples per numpy call, a few tens of MB at most
    for start in range(0, reps, chunk):
        xa = np.take_along_axis(a[None], ia[start:start + chunk], axis=1)  # (r, n, tasks)
        xb = np.take_along_axis(b[None], ib[start:start + chunk], axis=1)  # (r, m, tasks)
        diff = xa[:, :, None, :] - xb[:, None, :, :]  # (r, n, m, tasks)
        values[start:start + chunk] = ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(1, 2)).mean(axis=1)
    lo, hi = _percentile_interval(values, confidence)
    return {"point": _poi(a, b), "lo": lo, "hi": hi, "reps": reps}


# ---------------------------------------------------------------------------------------------
# Performance profiles (Agarwal et al. 2021, §4)


def performance_profile(scores: Any, taus: Sequence[float], reps: int = DEFAULT_REPS,
                        confidence: float = DEFAULT_CONFIDENCE, seed: int = 0) -> dict[str, np.ndarray]:
    """Run-score distribution: for each tau, the fraction of all (run, task) scores above tau.

    The performance profile of Agarwal et al. (2021, §4; rliable's `create_performance_profile`
    with the default run-score distribution), with a stratified bootstrap band (pointwise
    percentile interval per tau). Returns {"taus", "point", "lo", "hi"} as arrays.
    """
    arr = _matrix(scores)
    grid = np.asarray(taus, dtype=np.float64)
    profile = lambda m: np.mean(m.reshape(-1)[:, None] > grid[None, :], axis=0)  # noqa: E731
    runs, tasks = arr.shape
    rng = np.random.default_rng(seed)
    idx = _stratified_indices(rng, runs, tasks, reps)
    resampled = np.take_along_axis(arr[None, :, :], idx, axis=1).reshape(reps, -1)
    values = np.mean(resampled[:, :, None] > grid[None, None, :], axis=1)  # (reps, taus)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.percentile(values, [100 * alpha, 100 * (1 - alpha)], axis=0)
    return {"taus": grid, "point": profile(arr), "lo": lo, "hi": hi}


def figure_performance_profiles(path: Path, scores_by_config: Mapping[str, Any], taus: Sequence[float] | None = None,
                                xlabel: str = "success rate τ", reps: int = DEFAULT_REPS, seed: int = 0) -> Path:
    """A PNG with one performance profile (`performance_profile`) and its band per config on one axes.

    `scores_by_config` maps a label (e.g. "SAC-Dense") to its (runs, tasks) score matrix. `taus`
    defaults to 101 points over [0, 1] (success rates). Uses matplotlib's Agg backend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0.0, 1.0, 101) if taus is None else np.asarray(taus, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    for label, scores in scores_by_config.items():
        prof = performance_profile(scores, grid, reps=reps, seed=seed)
        (line,) = ax.plot(grid, prof["point"], label=f"{label} ({_matrix(scores).shape[0]} runs)")
        ax.fill_between(grid, prof["lo"], prof["hi"], color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# Paired success on the same goals, and families of tests


def mcnemar_exact(success_a: Sequence[bool], success_b: Sequence[bool]) -> dict[str, Any]:
    """McNemar's exact test (McNemar 1947) of two policies' paired per-goal success.

    Episode i of both lists is the same goal. b counts goals that A reached and B did not, c the
    reverse; under the null (equal success probability) b ~ Binomial(b + c, 1/2), and the two-sided
    p-value is min(1, 2 P(Binom(b + c, 1/2) <= min(b, c))); 1 when there is no discordant pair.
    Returns {"b", "c", "n", "p"}.
    """
    a = np.asarray(success_a, dtype=bool)
    s = np.asarray(success_b, dtype=bool)
    if a.shape != s.shape or a.ndim != 1:
        raise ValueError(f"paired success lists must have the same length, got {a.shape} and {s.shape}")
    b, c = int(np.sum(a & ~s)), int(np.sum(~a & s))
    p = 1.0 if b + c == 0 else min(1.0, 2.0 * float(stats.binom.cdf(min(b, c), b + c, 0.5)))
    return {"b": b, "c": c, "n": int(a.size), "p": p}


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (Holm 1979), in the input order.

    With the m p-values sorted ascending p_(1) <= ... <= p_(m), the adjusted value of p_(i) is
    max_{j <= i} min(1, (m - j + 1) p_(j)): monotone in the sorted order and capped at 1. Rejecting
    where the adjusted value is <= alpha controls the family-wise error rate at alpha.
    """
    p = np.asarray(pvalues, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError("expected a flat list of p-values")
    if np.any((p < 0) | (p > 1) | ~np.isfinite(p)):
        raise ValueError(f"p-values must lie in [0, 1], got {p.tolist()}")
    m = p.size
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(scaled)
    return adjusted.tolist()


# ---------------------------------------------------------------------------------------------
# Jerk (or any positive, heavy-tailed per-episode metric)


def cliffs_delta(a: Sequence[float], b: Sequence[float]) -> float:
    """Cliff's delta (Cliff 1993): P(A > B) - P(A < B) over all pairs; in [-1, 1], 0 for no dominance."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.size == 0 or y.size == 0:
        raise ValueError("both samples need at least one value")
    diff = x[:, None] - y[None, :]
    return float(np.mean(np.sign(diff)))


def _cliffs_delta_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cliff's delta of each row pair of x (reps, n) and y (reps, m), through midranks: 2 U / (n m) - 1."""
    n, m = x.shape[1], y.shape[1]
    ranks = stats.rankdata(np.concatenate([x, y], axis=1), axis=1)
    u = ranks[:, :n].sum(axis=1) - n * (n + 1) / 2.0
    return 2.0 * u / (n * m) - 1.0


def hodges_lehmann(a: Sequence[float], b: Sequence[float]) -> float:
    """Hodges-Lehmann shift estimate (Hodges and Lehmann 1963): the median of all pairwise a_i - b_j."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.median(x[:, None] - y[None, :]))


def compare_jerk(a: Sequence[float], b: Sequence[float], reps: int = DEFAULT_REPS,
                 confidence: float = DEFAULT_CONFIDENCE, seed: int = 0) -> dict[str, Any]:
    """Compare a per-episode jerk (lin_jerk or ang_jerk) of config A against config B, without a t-test.

    - Mann-Whitney U test, two-sided (scipy.stats.mannwhitneyu, asymptotic with tie correction
      beyond small samples): "u", "p".
    - Cliff's delta (`cliffs_delta`; > 0: A's jerk tends to be larger) with a percentile bootstrap
      interval, A and B resampled independently: "cliffs_delta", "delta_lo", "delta_hi".
    - Hodges-Lehmann shift of the log values (`hodges_lehmann` on log a, log b), reported as a
      ratio exp(shift) with its bootstrap interval: "hl_ratio", "hl_lo", "hl_hi"; None where a
      value is <= 0 (no log).
    - The ratio of medians, median(a) / median(b): "median_ratio" (None if median(b) is 0).
    Also "n_a", "n_b", "median_a", "median_b".
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.size == 0 or y.size == 0:
        raise ValueError("both samples need at least one value")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("jerk values must be finite")
    test = stats.mannwhitneyu(x, y, alternative="two-sided")
    rng = np.random.default_rng(seed)
    xb = x[rng.integers(0, x.size, size=(reps, x.size))]
    yb = y[rng.integers(0, y.size, size=(reps, y.size))]
    d_lo, d_hi = _percentile_interval(_cliffs_delta_rows(xb, yb), confidence)
    out: dict[str, Any] = {
        "n_a": int(x.size), "n_b": int(y.size), "u": float(test.statistic), "p": float(test.pvalue),
        "cliffs_delta": cliffs_delta(x, y), "delta_lo": d_lo, "delta_hi": d_hi,
        "median_a": float(np.median(x)), "median_b": float(np.median(y)),
        "median_ratio": float(np.median(x) / np.median(y)) if np.median(y) != 0 else None,
        "hl_ratio": None, "hl_lo": None, "hl_hi": None,
    }
    if (x > 0).all() and (y > 0).all():
        lx, ly = np.log(x), np.log(y)
        shifts = np.array([np.median(np.log(xr)[:, None] - np.log(yr)[None, :]) for xr, yr in zip(xb, yb)])
        lo, hi = _percentile_interval(shifts, confidence)
        out.update(hl_ratio=math.exp(hodges_lehmann(lx, ly)), hl_lo=math.exp(lo), hl_hi=math.exp(hi))
    return out


# ---------------------------------------------------------------------------------------------
# Learning curves: [(env_steps, success_rate), ...] as report_inputs.read_learning_curve gives them


def _sorted_curve(curve: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    return sorted((float(s), float(v)) for s, v in curve)


def churn(curve: Sequence[tuple[float, float]], k: int = 5) -> dict[str, Any]:
    """Spread of the success rate over a run's last k evaluations (checkpoints), by env steps.

    A policy whose success swings from one evaluation to the next is only as good as the
    checkpoint one happens to stop at. Returns {"k", "min", "max", "range", "std"} over the last
    min(k, len(curve)) points; std is the population std (ddof=0), 0 for one point.
    """
    if k < 1:
        raise ValueError("k must be >= 1")
    points = _sorted_curve(curve)
    if not points:
        raise ValueError("empty learning curve")
    tail = np.array([v for _, v in points[-k:]])
    return {"k": int(tail.size), "min": float(tail.min()), "max": float(tail.max()),
            "range": float(tail.max() - tail.min()), "std": float(tail.std())}


def steps_to_threshold(curve: Sequence[tuple[float, float]], threshold: float = 0.9) -> float | None:
    """The first env step (in step order) at which the success rate reaches `threshold` (>=); None if never."""
    for step, value in _sorted_curve(curve):
        if value >= threshold:
            return int(step) if float(step).is_integer() else step
    return None

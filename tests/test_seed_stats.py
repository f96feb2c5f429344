"""Statistics across seeds (deploy/experiment/seed_stats.py) against hand-computed values."""


import numpy as np
import pytest

from zenav.deploy.experiment import seed_stats as ss


def test_iqm_hand_computed():
    # 8 values: trim int(0.25 * 8) = 2 at each end, mean of the middle four
    x = [0.0, 10.0, 1.0, 2.0, 3.0, 4.0, 100.0, -50.0]
    assert ss.iqm(x) == pytest.approx((1 + 2 + 3 + 4) / 4)
    # a (runs, tasks) matrix pools all scores: 4 x 2 = 8 values, sorted 1..8 -> mean of 3, 4, 5, 6
    m = np.array([[1, 8], [2, 7], [3, 6], [4, 5]], dtype=float)
    assert ss.iqm(m) == pytest.approx(4.5)
    assert ss.mean(m) == pytest.approx(4.5)
    # 5 values: int(1.25) = 1 trimmed at each end
    assert ss.iqm([5, 1, 2, 3, 9]) == pytest.approx((2 + 3 + 5) / 3)


def test_bootstrap_contains_point_reproducible_and_shrinks():
    rng = np.random.default_rng(3)
    few = rng.uniform(0.4, 1.0, size=(5, 2))
    many = rng.uniform(0.4, 1.0, size=(80, 2))
    for fn in (ss.iqm_interval, ss.mean_interval):
        a = fn(few, reps=500, seed=1)
        assert a["lo"] <= a["point"] <= a["hi"]
        assert a == fn(few, reps=500, seed=1)
        assert fn(few, reps=500, seed=2) != a
        b = fn(many, reps=500, seed=1)
        assert b["lo"] <= b["point"] <= b["hi"]
        assert b["hi"] - b["lo"] < 0.5 * (a["hi"] - a["lo"])
    assert ss.iqm_interval(few)["reps"] == 2000


def test_bootstrap_is_stratified_per_task():
    # task 0 always 0, task 1 always 1: every stratified resample keeps one of each per run, so the
    # mean is exactly 0.5 in every resample (an unstratified bootstrap over cells would vary)
    scores = np.column_stack([np.zeros(6), np.ones(6)])
    out = ss.mean_interval(scores, reps=300, seed=0)
    assert out["lo"] == out["hi"] == out["point"] == 0.5


def test_probability_of_improvement():
    x = np.array([[0.9, 0.8], [0.95, 0.85], [1.0, 0.9]])
    y = x - 0.5
    dom = ss.probability_of_improvement(x, y, reps=200)
    assert dom["point"] == 1.0 and dom["lo"] == 1.0 and dom["hi"] == 1.0
    assert ss.probability_of_improvement(y, x, reps=200)["point"] == 0.0
    same = ss.probability_of_improvement(x, x, reps=200)
    # identical run sets: pairs split evenly, the diagonal ties count 1/2 -> exactly 0.5
    assert same["point"] == pytest.approx(0.5)
    assert same["lo"] <= 0.5 <= same["hi"]
    # hand case with ties, one task: x = [1, 2, 2], y = [2, 3]
    # pairs (x, y): (1,2) 0, (1,3) 0, (2,2) 1/2, (2,3) 0, (2,2) 1/2, (2,3) 0 -> 1/6
    assert ss.probability_of_improvement([1, 2, 2], [2, 3], reps=50)["point"] == pytest.approx(1 / 6)
    # two tasks average: task 0 as above (1/6), task 1 x dominates (1) -> 7/12
    two = ss.probability_of_improvement([[1, 5], [2, 5], [2, 5]], [[2, 0], [3, 1]], reps=50)
    assert two["point"] == pytest.approx((1 / 6 + 1) / 2)
    with pytest.raises(ValueError):
        ss.probability_of_improvement(np.ones((3, 2)), np.ones((3, 3)))


def test_performance_profile_and_figure(tmp_path):
    scores = np.array([[0.1, 0.5], [0.6, 0.9]])
    prof = ss.performance_profile(scores, [0.0, 0.5, 0.95], reps=200)
    # fraction of the 4 scores strictly above tau
    assert prof["point"].tolist() == [1.0, 0.5, 0.0]
    assert (prof["lo"] <= prof["point"] + 1e-12).all() and (prof["point"] <= prof["hi"] + 1e-12).all()
    path = ss.figure_performance_profiles(tmp_path / "fig" / "profile.png",
                                          {"SAC-Dense": scores, "TD3-Dense": scores * 0.5}, reps=100)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_mcnemar_hand_binomial():
    # b = 8 (A only), c = 1 (B only), 5 both, 2 neither
    a = [True] * 8 + [False] * 1 + [True] * 5 + [False] * 2
    b = [False] * 8 + [True] * 1 + [True] * 5 + [False] * 2
    out = ss.mcnemar_exact(a, b)
    assert (out["b"], out["c"], out["n"]) == (8, 1, 16)
    # 2 * P(Binom(9, 1/2) <= 1) = 2 * (1 + 9) / 512
    assert out["p"] == pytest.approx(0.0390625)
    assert ss.mcnemar_exact(b, a)["p"] == pytest.approx(0.0390625)
    assert ss.mcnemar_exact([True, False], [True, False]) == {"b": 0, "c": 0, "n": 2, "p": 1.0}
    assert ss.mcnemar_exact([True, False], [False, True])["p"] == 1.0  # b = c: capped at 1
    with pytest.raises(ValueError):
        ss.mcnemar_exact([True], [True, False])


def test_holm_hand_example():
    assert ss.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert ss.holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # capped
    assert ss.holm([0.02]) == pytest.approx([0.02])
    # sorted 0.001, 0.019, 0.02, 0.9 -> 4 * 0.001, 3 * 0.019, max(2 * 0.02, 0.057) (monotone), 0.9
    assert ss.holm([0.9, 0.02, 0.001, 0.019]) == pytest.approx([0.9, 0.057, 0.004, 0.057])
    with pytest.raises(ValueError):
        ss.holm([0.5, 1.5])


def test_cliffs_delta_and_jerk_comparison():
    # a = [1, 2, 3], b = [2, 4]: signs of a_i - b_j: (1,2) -, (1,4) -, (2,2) 0, (2,4) -, (3,2) +, (3,4) -
    assert ss.cliffs_delta([1, 2, 3], [2, 4]) == pytest.approx((1 - 4) / 6)
    assert ss.cliffs_delta([5, 6], [1, 2]) == 1.0
    rng = np.random.default_rng(0)
    low = rng.lognormal(0.0, 1.0, size=60)
    high = rng.lognormal(1.0, 1.0, size=60)
    out = ss.compare_jerk(high, low, reps=300, seed=4)
    assert out["p"] < 0.01 and out["cliffs_delta"] > 0
    assert out["delta_lo"] <= out["cliffs_delta"] <= out["delta_hi"]
    assert out["hl_lo"] <= out["hl_ratio"] <= out["hl_hi"]
    assert 1.5 < out["hl_ratio"] < 5  # true ratio e
    assert out["median_ratio"] == pytest.approx(np.median(high) / np.median(low))
    assert out == ss.compare_jerk(high, low, reps=300, seed=4)
    # the rank form of Cliff's delta used for the bootstrap agrees with the pairwise one (with ties)
    x, y = np.array([[1.0, 2, 2, 3]]), np.array([[2.0, 2, 4]])
    assert ss._cliffs_delta_rows(x, y)[0] == pytest.approx(ss.cliffs_delta(x[0], y[0]))
    # a zero jerk: no log shift, the rest still works
    zero = ss.compare_jerk([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], reps=50)
    assert zero["hl_ratio"] is None and zero["median_ratio"] == pytest.approx(0.5)
    # scale invariance of the log shift: a = 2 b exactly -> ratio 2
    base = np.array([0.5, 1.0, 3.0, 7.0])
    assert ss.compare_jerk(2 * base, base, reps=50)["hl_ratio"] == pytest.approx(2.0)


def test_churn_and_steps_to_threshold():
    curve = [(40_000, 0.8), (10_000, 0.2), (20_000, 0.5), (30_000, 0.95), (50_000, 0.7)]
    out = ss.churn(curve, k=3)  # last three by steps: 0.95, 0.8, 0.7
    assert out["k"] == 3 and out["min"] == 0.7 and out["max"] == 0.95
    assert out["range"] == pytest.approx(0.25)
    assert out["std"] == pytest.approx(np.std([0.95, 0.8, 0.7]))
    assert ss.churn(curve, k=100)["k"] == 5
    assert ss.churn([(1, 0.5)], k=3)["std"] == 0.0
    assert ss.steps_to_threshold(curve, 0.9) == 30_000
    assert ss.steps_to_threshold(curve, 0.5) == 20_000  # reaching counts (>=)
    assert ss.steps_to_threshold(curve, 0.99) is None
    with pytest.raises(ValueError):
        ss.churn([], k=2)


def test_score_matrix_from_episodes():
    ep = lambda outcomes: [{"outcome": {"s": "success", "c": "collision", "t": "timeout"}[o]} for o in outcomes]  # noqa: E731
    runs = [{"sparse": ep("ssct"), "cluttered": ep("sccc")}, {"sparse": ep("ssss"), "cluttered": ep("tttt")}]
    assert ss.score_matrix(runs, ["sparse", "cluttered"]).tolist() == [[0.5, 0.25], [1.0, 0.0]]


def test_matches_rliable_when_installed():
    metrics = pytest.importorskip("rliable.metrics")

    rng = np.random.default_rng(7)
    x = rng.uniform(0, 1, size=(7, 3))
    y = rng.uniform(0, 1, size=(5, 3))
    assert ss.iqm(x) == pytest.approx(metrics.aggregate_iqm(x))
    assert ss.mean(x) == pytest.approx(metrics.aggregate_mean(x))
    assert ss.probability_of_improvement(x, y, reps=10)["point"] == pytest.approx(metrics.probability_of_improvement(x, y))
    from rliable import library as rly  # needs `arch`, which imports only with pandas < 3 (the stats extra pins it)

    taus = np.linspace(0, 1, 11)
    profiles, _ = rly.create_performance_profile({"x": x}, taus, reps=10)
    assert ss.performance_profile(x, taus, reps=10)["point"] == pytest.approx(profiles["x"])


def test_vectorised_bootstraps_equal_the_resample_by_resample_definition():
    """The one-call IQM/mean over all resamples and the chunked probability of improvement give exactly
    what evaluating each resample on its own gives, from the same draws."""
    rng = np.random.default_rng(5)
    for runs, tasks in ((3, 1), (5, 3), (8, 2)):
        scores = rng.integers(0, 65, (runs, tasks)) / 64
        for statistic, fn in ((ss.iqm, ss.iqm_interval), (ss.mean, ss.mean_interval)):
            one_by_one = ss.stratified_bootstrap(scores, lambda m, f=statistic: f(m), reps=400, seed=3)
            assert fn(scores, reps=400, seed=3) == one_by_one
    x, y = rng.integers(0, 65, (4, 3)) / 64, rng.integers(0, 65, (6, 3)) / 64
    draws = np.random.default_rng(9)
    values = []
    for _ in range(300):  # the definition: per resample, runs of x and of y drawn within each task
        xa = np.take_along_axis(x, draws.integers(0, 4, size=x.shape), axis=0)
        yb = np.take_along_axis(y, draws.integers(0, 6, size=y.shape), axis=0)
        values.append(np.mean([np.mean((xa[:, t, None] > yb[None, :, t]) + 0.5 * (xa[:, t, None] == yb[None, :, t]))
                               for t in range(3)]))
    lo, hi = np.percentile(values, [2.5, 97.5])
    out = ss.probability_of_improvement(x, y, reps=300, seed=9)
    assert out["lo"] == pytest.approx(lo, abs=1e-12) and out["hi"] == pytest.approx(hi, abs=1e-12)

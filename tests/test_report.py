"""The evaluation report on synthetic evaluation directories with known episodes."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from zenav.common.metrics import episode_metrics, wilson_interval
from zenav.deploy.experiment.report import (
    ReportError,
    common_success_indices,
    find_dirs,
    load_eval_dir,
    welch_t_test,
    write_report,
)

DT = 0.1


def fake_episode(goal_index: int, outcome: str, steps: int, speed: float = 0.5, wobble: float = 0.0) -> dict:
    """A straight run along +x at `speed`, w alternating +-wobble, reward 1 per step."""
    x = [speed * DT * k for k in range(steps + 1)]
    trajectory = {
        "x": x,
        "y": [0.0] * (steps + 1),
        "theta": [0.0] * (steps + 1),
        "v": [speed] * steps,
        "w": [wobble * (-1) ** k for k in range(steps)],
    }
    return episode_metrics(trajectory, DT, outcome, rewards=[1.0] * steps, goal=[float(goal_index), 1.0])


def make_eval_dir(root: Path, algo: str, reward: str, map_name: str, episodes: list[dict]) -> Path:
    path = root / f"{algo}-{reward}-{map_name}"
    path.mkdir(parents=True)
    meta = {"algo": algo, "reward": reward, "map": map_name, "checkpoint": "ckpt.pt", "episodes": len(episodes),
            "seed": 0, "train_steps": 1000}  # fmt: skip
    (path / "meta.json").write_text(json.dumps(meta))
    (path / "episodes.json").write_text(json.dumps(episodes))
    return path


def outcomes_to_episodes(outcomes: str, base_steps: int, speed: float = 0.5, wobble: float = 0.0) -> list[dict]:
    """'s' success, 'c' collision, 't' timeout, one letter per goal index; steps vary with the index."""
    names = {"s": "success", "c": "collision", "t": "timeout"}
    return [fake_episode(i, names[o], base_steps + i % 5, speed, wobble) for i, o in enumerate(outcomes)]


@pytest.fixture
def three_configs(tmp_path: Path) -> list[Path]:
    # common successes on the sparse map: indices where all three are 's' -> 0, 3, 5, 6, 7
    return [
        make_eval_dir(tmp_path, "sac", "dense", "sparse", outcomes_to_episodes("sssssss" + "s", 20, wobble=0.1)),
        make_eval_dir(tmp_path, "sac", "sparse", "sparse", outcomes_to_episodes("scsssss" + "s", 25, wobble=0.3)),
        make_eval_dir(tmp_path, "td3", "dense", "sparse", outcomes_to_episodes("sstscsss", 30, speed=0.4, wobble=0.2)),
    ]


def test_common_success_indices_on_a_hand_made_case():
    a = [{"outcome": o} for o in ["success", "success", "collision", "success", "success"]]
    b = [{"outcome": o} for o in ["success", "timeout", "success", "success", "success"]]
    c = [{"outcome": o} for o in ["success", "success", "success", "success"]]  # shorter: index 4 not common
    assert common_success_indices([a, b, c]) == [0, 3]
    assert common_success_indices([a]) == [0, 1, 3, 4]
    assert common_success_indices([]) == []


def test_welch_t_test_equals_scipy():
    a = [2.1, 2.5, 1.9, 3.2, 2.8, 2.2]
    b = [3.0, 3.9, 4.1, 2.7, 5.2, 3.3]
    ours = welch_t_test(a, b)
    reference = stats.ttest_ind(a, b, equal_var=False)
    assert ours["t"] == pytest.approx(reference.statistic, rel=1e-12)
    assert ours["p"] == pytest.approx(reference.pvalue, rel=1e-12)
    assert ours["significant"] == (reference.pvalue < 0.05)
    paired = stats.ttest_rel(a, b)
    assert ours["paired_p"] == pytest.approx(paired.pvalue, rel=1e-12)
    assert welch_t_test([1.0], [2.0, 3.0])["t"] is None
    constant = welch_t_test([1.0, 1.0], [1.0, 1.0])
    assert constant["p"] is None and not constant["significant"]


def test_report_on_synthetic_dirs(tmp_path: Path, three_configs: list[Path]):
    cluttered = [
        make_eval_dir(tmp_path, "sac", "dense", "cluttered", outcomes_to_episodes("sscs", 30)),
        make_eval_dir(tmp_path, "td3", "dense", "cluttered", outcomes_to_episodes("ssst", 35)),
    ]
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    lines = [json.dumps({"step": 100 * k, "episode/return": float(k), "success_rate": k / 10, "time": 1.0}) for k in range(10)]
    (run_dir / "metrics.jsonl").write_text("\n".join(lines + ["{not json"]) + "\n")
    out = tmp_path / "report"
    report = write_report(three_configs + cluttered, out, train_dirs=[run_dir])
    assert report == out / "report.md"
    text = report.read_text()
    assert "SAC-Dense" in text and "TD3-Dense" in text and "SAC-Sparse" in text
    assert "5 common successful episode(s) out of 8" in text
    assert "2 common successful episode(s) out of 4" in text
    assert "Welch" in text and "small sample" in text
    assert "DDPG-Dense" in text  # named as missing
    assert "Paper, Table 3" in text and "Paper, Table 7" in text and "Paper, Table 6" in text

    success = list(csv.DictReader((out / "success_rates.csv").open()))
    row = next(r for r in success if r["config"] == "TD3-Dense" and r["map"] == "sparse")
    assert int(row["success"]) == 6 and int(row["episodes"]) == 8
    assert float(row["ci_low"]) == pytest.approx(wilson_interval(6, 8)[0])
    assert float(row["paper_pct"]) == pytest.approx(98.44)

    # the stats are over the common indices 0, 3, 5, 6, 7 only: SAC-Dense steps 20 + i % 5
    stat_rows = json.loads((out / "stats_sparse.json").read_text())
    mean_row = next(r for r in stat_rows if r["stat"] == "mean" and r["config"] == "SAC-Dense")
    assert mean_row["Steps"] == pytest.approx(np.mean([20, 23, 20, 21, 22]))
    assert mean_row["Time"] == pytest.approx(np.mean([20, 23, 20, 21, 22]) * DT)
    # the lowest mean Steps (SAC-Dense) is in bold
    assert f"**{np.mean([20, 23, 20, 21, 22]):.3f}**" in text

    tests_rows = json.loads((out / "ttests_sparse.json").read_text())
    within = next(r for r in tests_rows if r["group"] == "sac" and r["metric"] == "PathLength")
    assert (within["a"], within["b"]) == ("dense", "sparse")
    dense_paths = [0.5 * DT * (20 + i % 5) for i in (0, 3, 5, 6, 7)]
    sparse_paths = [0.5 * DT * (25 + i % 5) for i in (0, 3, 5, 6, 7)]
    reference = stats.ttest_ind(dense_paths, sparse_paths, equal_var=False)
    assert within["t"] == pytest.approx(reference.statistic, rel=1e-9)
    assert within["p"] == pytest.approx(reference.pvalue, rel=1e-9)
    between = next(r for r in tests_rows if r["group"] == "all" and r["metric"] == "Steps")
    assert (between["a"], between["b"], between["pooled_rewards"]) == ("sac", "td3", "dense")
    assert (out / "ttests_sparse.csv").exists() and (out / "rewards_cluttered.csv").exists()

    for name in ["success_rates", "per_episode_sparse", "jerk_sparse", "reward_sparse", "trajectories_sparse",
                 "trajectories_cluttered", "learning_curves"]:  # fmt: skip
        png = out / "figures" / f"{name}.png"
        assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"figures/{name}.png" in text
    assert "1 unreadable line(s)" in text
    assert "Plotted: success_rate, episode/return." in text
    data = json.loads((out / "report.json").read_text())
    assert data["maps"]["sparse"]["common_success_indices"] == [0, 3, 5, 6, 7]


def test_zero_common_successes_are_said_plainly(tmp_path: Path):
    dirs = [
        make_eval_dir(tmp_path, "sac", "dense", "cluttered", outcomes_to_episodes("sscc", 20)),
        make_eval_dir(tmp_path, "ddpg", "dense", "cluttered", outcomes_to_episodes("ccss", 20)),
        make_eval_dir(tmp_path, "td3", "dense", "cluttered", outcomes_to_episodes("tttt", 20)),
    ]
    text = write_report(dirs, tmp_path / "out").read_text()
    assert "There are no common successful episodes on 'cluttered'" in text
    assert "TD3-Dense reached none at all" in text
    assert not re.search(r"\|\s*nan\s*\|", text, re.IGNORECASE)  # no NaN cells
    assert not (tmp_path / "out" / "stats_cluttered.csv").exists()
    json.loads((tmp_path / "out" / "report.json").read_text())  # strict JSON, no NaN


def test_missing_or_corrupt_files_raise_naming_the_file(tmp_path: Path):
    good = outcomes_to_episodes("ss", 10)
    missing = make_eval_dir(tmp_path, "sac", "dense", "sparse", good)
    (missing / "episodes.json").unlink()
    with pytest.raises(ReportError, match="episodes.json: missing"):
        load_eval_dir(missing)

    corrupt = make_eval_dir(tmp_path, "sac", "slam", "sparse", good)
    (corrupt / "episodes.json").write_text(json.dumps(good)[:-40])  # cut short
    with pytest.raises(ReportError, match=r"sac-slam-sparse/episodes.json: not valid JSON"):
        write_report([corrupt], tmp_path / "out")

    partial = make_eval_dir(tmp_path, "sac", "sparse", "sparse", good)
    (partial / "meta.json").write_text(json.dumps({"algo": "sac", "reward": "sparse", "map": "sparse", "episodes": 64}))
    with pytest.raises(ReportError, match="episodes.json: holds 2 episodes but meta.json announces 64"):
        load_eval_dir(partial)

    bad_field = make_eval_dir(tmp_path, "td3", "dense", "sparse", [dict(good[0], steps="many")])
    with pytest.raises(ReportError, match="episode 0 field 'steps'"):
        load_eval_dir(bad_field)

    no_meta = make_eval_dir(tmp_path, "td3", "slam", "sparse", good)
    (no_meta / "meta.json").unlink()
    with pytest.raises(ReportError, match="meta.json: missing"):
        load_eval_dir(no_meta)
    with pytest.raises(ReportError, match="no evaluation directories"):
        write_report([], tmp_path / "out")


def test_find_dirs_sorts_eval_and_train_dirs(tmp_path: Path, three_configs: list[Path]):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.jsonl").write_text("")
    eval_dirs, train_dirs = find_dirs([tmp_path])
    assert sorted(eval_dirs) == sorted(three_configs)
    assert train_dirs == [tmp_path / "run"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="holds no evaluation"):
        find_dirs([tmp_path / "empty"])



def test_trajectory_figure_colours_each_path_by_its_outcome(tmp_path: Path) -> None:
    import cv2

    from zenav.deploy.experiment.report_figures import OUTCOME_COLOURS, figure_trajectories
    from zenav.deploy.experiment.report_inputs import EvalResult
    from matplotlib.colors import to_rgb

    def pixels(outcomes: str, colour: str) -> int:
        out = tmp_path / f"{outcomes}-{colour}"
        out.mkdir()
        episodes = outcomes_to_episodes(outcomes, 60)
        for i, episode in enumerate(episodes):  # paths far apart, each from its own start
            episode["trajectory"]["y"] = [1.0 + 2.0 * i] * len(episode["trajectory"]["x"])
        result = EvalResult(out, {"algo": "sac", "reward": "dense", "map": "sparse", "episodes": len(episodes)},
                            episodes, label="SAC")
        figure_trajectories(out / "fig.png", [result], "sparse")
        rgb = cv2.imread(str(out / "fig.png"))[..., ::-1].astype(int)
        target = (0.7 * np.array(to_rgb(OUTCOME_COLOURS[colour])) + 0.3) * 255  # drawn at alpha 0.7 over white
        return int((np.abs(rgb - target).max(axis=-1) < 30).sum())

    assert pixels("sc", "success") > 20 and pixels("sc", "collision") > 20
    assert pixels("ss", "collision") == 0 and pixels("cc", "success") == 0
    assert pixels("ts", "timeout") > 20


def test_draw_map_draws_walls_black_and_discs_grey(tmp_path: Path) -> None:
    import cv2

    from zenav.common.maps import map_from_dict
    from zenav.deploy.experiment.report_figures import _plt, draw_map

    nav_map = map_from_dict({"zenav_map": 1, "name": "t", "bounds": [0, 0, 10, 10], "walls": [[2, 5, 8, 5]],
                             "circles": [{"center": [5, 8], "radius": 1.0}]}, tmp_path / "t.yaml")
    fig = _plt().figure(figsize=(4, 4))
    ax = fig.add_axes((0, 0, 1, 1))  # the axes fill the figure: pixel (col, row) = (40 x, 400 - 40 y) at dpi 100
    ax.axis("off")
    draw_map(ax, nav_map)
    fig.savefig(tmp_path / "map.png", dpi=100)
    _plt().close(fig)
    rgb = cv2.imread(str(tmp_path / "map.png"))[..., ::-1].astype(int)
    assert rgb.shape[:2] == (400, 400)
    assert rgb[199:202, 200].max(axis=1).min() < 60 and rgb[199:202, 100].max(axis=1).min() < 60  # the wall y = 5 at x = 5, 2.5
    assert abs(rgb[80, 200] - 105).max() < 10  # the disc's centre (5, 8): dimgray (105, 105, 105)
    assert rgb[300, 200].min() > 245 and rgb[200, 360].min() > 245  # off the wall (y = 2.5; x = 9 on y = 5): white

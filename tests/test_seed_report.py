"""The seeded experiment's chain on synthetic runs: experiment dirs -> compact data -> `zenav report --from-data`."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import pytest
from test_report import outcomes_to_episodes

from zenav.deploy.cli import main
from zenav.deploy.experiment import seed_stats as ss
from zenav.deploy.experiment.grid import (ConfigKey, ExperimentError, ExperimentSpec, Manifest, load_seed_plan,
                                          write_config_data)  # fmt: skip
from zenav.deploy.experiment.seed_data import load_data, write_maps

ROOT = Path(__file__).resolve().parents[1]
MAPS = ("sparse", "rooms")
OUTCOMES = {  # 8 goals per map: dense has 4 seeds, slam 3
    ("dense", 0): {"sparse": "ssssssss", "rooms": "sssscccc"},
    ("dense", 1): {"sparse": "ssssssct", "rooms": "sssscccc"},
    ("dense", 2): {"sparse": "ssssccct", "rooms": "sssscccc"},
    ("dense", 3): {"sparse": "sssssssc", "rooms": "sssscccc"},
    ("slam", 0): {"sparse": "sscccccc", "rooms": "sccccccc"},
    ("slam", 1): {"sparse": "ssssctct", "rooms": "sccccccc"},
    ("slam", 2): {"sparse": "ssssssct", "rooms": "sccccccc"},
}
DENSE_CURVE = [0.1, 0.5, 0.92, 0.88, 0.95, 1.0]  # eval/success_rate at 1000, 2000, ... env steps


def _spec(out: Path) -> ExperimentSpec:
    return ExperimentSpec(out=out, algos=("sac",), rewards=("dense", "slam"), seeds=(0, 1, 2),
                          seeds_for=(("sac-dense", (0, 1, 2, 3)),), profile="small", steps=6000, episodes=8)  # fmt: skip


def _fake_experiment(out: Path) -> tuple[ExperimentSpec, Manifest, list[ConfigKey]]:
    """An experiment dir as run_experiment leaves it, without training: manifest, eval dirs, metrics.jsonl."""
    spec = _spec(out)
    keys = spec.grid()
    manifest = Manifest(out, spec.settings())
    for key in keys:
        entry = manifest.entry(key)
        entry.update(state="trained", env_steps=6000, updates=3000, policy_version=3000, stop_reason="budget")
        run_dir = out / entry["run_dir"]
        run_dir.mkdir(parents=True)
        curve = DENSE_CURVE if key.reward == "dense" else [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
        (run_dir / "metrics.jsonl").write_text("".join(
            json.dumps({"step": 1000 * (i + 1), "eval/success_rate": v, "episode/return": 1.0}) + "\n"
            for i, v in enumerate(curve)) + json.dumps({"step": 7000, "episode/return": 2.0}) + "\n")  # fmt: skip
        for m in MAPS:
            rel = f"eval/{m}/{key.name}"
            wobble = 0.1 if key.reward == "dense" else 0.3
            episodes = outcomes_to_episodes(OUTCOMES[(key.reward, key.seed)][m], 20, wobble=wobble)
            (out / rel).mkdir(parents=True)
            (out / rel / "meta.json").write_text(json.dumps({"algo": key.algo, "reward": key.reward, "map": m, "episodes": 8}))
            (out / rel / "episodes.json").write_text(json.dumps(episodes))
            entry["evals"][m] = {"dir": rel, "episodes": 8, "policy_version": 3000,
                                 "success_rate": ss.success_rate(episodes), "written": 1.0}  # fmt: skip
    manifest.save()
    return spec, manifest, keys


def test_grid_takes_per_config_seeds_and_the_committed_plan():
    spec = _spec(Path("x"))
    assert [k.name for k in spec.grid()] == [f"sac-dense-s{s}" for s in range(4)] + [f"sac-slam-s{s}" for s in range(3)]
    default, pairs = load_seed_plan(ROOT / "docs" / "results" / "seeds.toml")
    full = ExperimentSpec(out=Path("x"), seeds=default, seeds_for=pairs, steps=1)
    counts = {f"{a}-{r}": len(full.seeds_of(a, r)) for a in ("sac", "td3", "ddpg") for r in ("sparse", "slam", "dense")}
    assert counts == {"sac-sparse": 5, "sac-slam": 5, "sac-dense": 5, "td3-sparse": 3, "td3-slam": 3, "td3-dense": 5,
                      "ddpg-sparse": 3, "ddpg-slam": 3, "ddpg-dense": 5}  # fmt: skip
    assert len(full.grid()) == 37
    with pytest.raises(ExperimentError, match="matches no config"):
        ExperimentSpec(out=Path("x"), seeds_for=(("ppo-*", (0,)),), steps=1).validate()


def test_cli_seed_flags(tmp_path, capsys):
    assert main(["experiment", "--out", str(tmp_path / "x"), "--steps", "10", "--seeds-for", "sac-dense"]) == 2
    assert "PATTERN=SEEDS" in capsys.readouterr().err
    assert main(["experiment", "--out", str(tmp_path / "x"), "--steps", "10", "--seeds-for", "ppo-*=0-4"]) == 2
    assert "matches no config" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_compact_data_then_report_from_data_alone(tmp_path):
    out = tmp_path / "exp"
    spec, manifest, keys = _fake_experiment(out)
    data = tmp_path / "results" / "data"
    spec = ExperimentSpec(**{**spec.__dict__, "data": data})
    write_maps(data, list(MAPS))
    for key in keys:
        assert sorted(write_config_data(spec, key, manifest)) == ["eval-rooms.csv.gz", "eval-sparse.csv.gz",
                                                                  "metrics.jsonl.gz", "summary.json"]  # fmt: skip
        assert write_config_data(spec, key, manifest) == []  # unchanged: nothing rewritten
    folder = data / "sac-dense-s0"
    assert sorted(p.name for p in folder.iterdir()) == ["eval-rooms.csv.gz", "eval-sparse.csv.gz", "metrics.jsonl.gz",
                                                        "summary.json"]  # fmt: skip
    assert gzip.decompress((folder / "metrics.jsonl.gz").read_bytes()) == (out / "runs/sac-dense-s0/metrics.jsonl").read_bytes()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["budget"] == {"steps": 6000, "minutes": None} and summary["evals"]["sparse"]["episodes"] == 8

    # a fresh clone: only the data folder is left
    shutil.rmtree(out)
    report_dir = tmp_path / "results" / "report"
    assert main(["report", "--from-data", str(data), "--out", str(report_dir), "--reps", "300"]) == 0
    text = (report_dir / "seeds.md").read_text()

    success = json.loads((report_dir / "seed_success.json").read_text())
    row = next(r for r in success if r["config"] == "SAC-Dense" and r["map"] == "sparse")
    # per-seed 1, 0.75, 0.5, 0.875: IQM trims one seed at each end -> (0.75 + 0.875) / 2; mean 0.78125
    assert row["seeds"] == 4 and row["iqm"] == pytest.approx(0.8125) and row["mean"] == pytest.approx(0.78125)
    assert row["iqm_lo"] <= row["iqm"] <= row["iqm_hi"]
    assert "| SAC-Dense | sparse | 4 | 78.12% [" in text and "81.25% [" in text
    both = next(r for r in success if r["config"] == "SAC-Slam".replace("Slam", "SLAM") and r["map"] == "all test maps")
    assert both["mean"] == pytest.approx((0.25 + 0.5 + 0.75 + 3 * 0.125) / 6)

    poi = json.loads((report_dir / "seed_improvement.json").read_text())
    rooms = next(r for r in poi if (r["a"], r["b"], r["map"]) == ("dense", "slam", "rooms"))
    assert rooms["p"] == 1.0 and rooms["lo"] == 1.0  # every dense seed beats every slam seed on rooms
    assert "P(dense > slam)" in text

    learning = json.loads((report_dir / "seed_learning.json").read_text())
    dense0 = next(r for r in learning if r["config"] == "SAC-Dense" and r["seed"] == 0)
    assert dense0["steps_to_threshold"] == 3000 and dense0["final"] == 1.0
    assert dense0["churn_range"] == pytest.approx(0.5) and dense0["evaluations"] == 6
    assert all(r["steps_to_threshold"] is None for r in learning if r["config"] == "SAC-SLAM")
    assert "| SAC-Dense | 0 | 6 | 3,000 | 100.00% (6,000) | 50.00%-100.00% |" in text

    mcnemar = json.loads((report_dir / "seed_mcnemar.json").read_text())
    assert len(mcnemar) == 6 and all(r["family_size"] == 6 for r in mcnemar)
    first = next(r for r in mcnemar if (r["map"], r["seed"]) == ("sparse", 0))
    # dense reached all 8, slam goals 0-1: b = 6, c = 0, p = 2 / 2^6; Holm over the 6 tests:
    # p's 1/32, 0.5, 0.5 (sparse) and 0.25 x 3 (rooms, b = 3) -> the smallest x 6 = 0.1875
    assert (first["b_only_a"], first["c_only_b"]) == (6, 0) and first["p"] == pytest.approx(1 / 32)
    assert first["p_holm"] == pytest.approx(0.1875)
    assert [r["p_holm"] for r in mcnemar] == pytest.approx(ss.holm([r["p"] for r in mcnemar]))
    assert "0.1875" in text

    jerk = json.loads((report_dir / "seed_jerk.json").read_text())
    ang = [r for r in jerk if r["metric"] == "ang_jerk"]
    assert len(ang) == 6 and all(r["hl_ratio"] < 1 and r["p_holm"] is not None for r in ang)  # wobble 0.1 vs 0.3
    assert all("t" not in r and "welch" not in json.dumps(r).lower() for r in jerk)

    summary = {r["config"]: r for r in json.loads((report_dir / "seed_summary.json").read_text())}
    assert summary["SAC-Dense"]["seeds"] == 4 and summary["SAC-Dense"]["sparse_mean"] == pytest.approx(0.78125)
    assert summary["SAC-Dense"]["validation_final"] == 1.0 and summary["SAC-SLAM"]["validation_final"] == pytest.approx(0.6)
    assert summary["SAC-SLAM"]["rooms_mean"] == pytest.approx(0.125) and "## Summary" in text
    paths = json.loads((report_dir / "seed_episodes.json").read_text())
    dense = next(r for r in paths if r["config"] == "SAC-Dense" and r["map"] == "sparse")
    # steps 20 + goal % 5 over each seed's successes: medians 21.5, 21.5, 21.5 (goals 0-7, 0-5, 0-3) and 21 (0-6)
    assert (dense["successes"], dense["episodes"], dense["seeds_with_success"]) == (25, 32, 4)
    assert (dense["steps_median"], dense["steps_min"], dense["steps_max"]) == (21.5, 21.0, 21.5)
    assert "| SAC-Dense | sparse | 25/32 |" in text
    png = report_dir / "figures" / "learning_validation.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "figures/learning_validation.png" in text

    maps = json.loads((report_dir / "seed_maps.json").read_text())
    assert [m["map"] for m in maps] == ["sparse", "rooms"] and maps[1]["straight_line_share"] < maps[0]["straight_line_share"]
    assert "One budget for every run: 6000 env steps" in text
    for m in MAPS:
        png = report_dir / "figures" / f"profile_{m}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/profile_{m}.png" in text
    assert len(load_data(data)) == 7


def test_the_mean_learning_curve_of_seeds_evaluated_at_other_steps():
    from zenav.deploy.experiment.seed_report import mean_curve

    a = [(10_112, 0.0), (20_224, 0.5), (80_000, 1.0)]
    b = [(10_240, 0.2), (20_480, 0.4), (80_000, 0.6)]
    steps, mean = mean_curve([a, b], points=3)
    assert steps.tolist() == [10_240, 45_120, 80_000]
    # a at 10 240: 0.5 * 128 / 10 112; b there 0.2; both at 80 000: (1.0 + 0.6) / 2
    assert mean[0] == pytest.approx((0.5 * 128 / 10_112 + 0.2) / 2) and mean[-1] == pytest.approx(0.8)
    assert [len(x) for x in mean_curve([[(1, 0.0), (2, 1.0)], [(3, 0.0), (4, 1.0)]])] == [0, 0]  # no overlap


def test_algorithms_are_compared_within_each_reward():
    from zenav.deploy.experiment.seed_data import RunData
    from zenav.deploy.experiment.seed_report import _Grid, improvement_rows

    def run(algo, seed, outcomes):
        return RunData(name=f"{algo}-dense-s{seed}", algo=algo, reward="dense", seed=seed, summary={},
                       evals={"rooms": outcomes_to_episodes(outcomes, 20)})

    runs = [run("sac", 0, "ssss"), run("sac", 1, "sssc"), run("td3", 0, "sscc"), run("td3", 1, "sccc"), run("ddpg", 0, "sscc")]
    rows = improvement_rows(_Grid(runs, ["rooms"]), reps=200, seed=0)
    by = {(r["a"], r["b"]): r for r in rows}
    assert set(by) == {("sac", "td3"), ("sac", "ddpg"), ("td3", "ddpg")} and all(r["reward"] == "dense" for r in rows)
    assert by[("sac", "td3")]["p"] == 1.0  # every SAC seed (1.0, 0.75) beats every TD3 seed (0.5, 0.25)
    assert by[("td3", "ddpg")]["p"] == pytest.approx(0.25)  # 0.5 ties 0.5 (1/2), 0.25 loses: (0.5 + 0) / 2


def _world_data(folder: Path, train_map: str, outcomes: dict[int, str], finals: dict[int, float],
                chosen: dict[int, tuple[int, float]] | None = None) -> None:
    from zenav.deploy.experiment.seed_data import write_run_data

    for seed, text in outcomes.items():
        episodes = outcomes_to_episodes(text, 20)
        record = {"episodes": len(text), "env_overrides": {"accel_limits": True}}
        if chosen:  # tested with --test-policy best
            record.update(policy="best", chosen_at_env_steps=chosen[seed][0], chosen_success_rate=chosen[seed][1])
        summary = {"name": f"sac-dense-s{seed}", "algo": "sac", "reward": "dense", "seed": seed, "train_map": train_map,
                   "evals": {"cluttered": record}, **({"test_policy": "best"} if chosen else {})}
        metrics = folder / f"m{seed}.jsonl"
        folder.mkdir(parents=True, exist_ok=True)
        metrics.write_text(json.dumps({"step": 1000, "eval/success_rate": 0.1}) + "\n"
                           + json.dumps({"step": 2000, "eval/success_rate": finals[seed]}) + "\n")
        write_run_data(folder, f"sac-dense-s{seed}", summary, {"cluttered": episodes}, metrics)
        metrics.unlink()


def test_training_worlds_compared_from_their_data_folders(tmp_path, capsys):
    _world_data(tmp_path / "train", "train", {0: "sscc", 1: "sctt"}, {0: 0.5, 1: 0.25})
    _world_data(tmp_path / "proc", "procedural:mixed", {0: "ssss", 1: "sssc", 2: "ssct"}, {0: 1.0, 1: 0.75, 2: 0.5},
                chosen={0: (2000, 1.0), 1: (1000, 0.875), 2: (2000, 0.5)})
    out = tmp_path / "worlds"
    assert main(["report", "--worlds", f"train={tmp_path / 'train'}", "--worlds", f"procedural={tmp_path / 'proc'}",
                 "--out", str(out), "--reps", "200"]) == 0
    rows = {r["world"]: r for r in json.loads((out / "world_success.json").read_text())}
    assert rows["train"]["per_seed"] == [0.5, 0.25] and rows["train"]["mean"] == pytest.approx(0.375)
    assert rows["train"]["collision"] == pytest.approx((0.5 + 0.25) / 2) and rows["train"]["timeout"] == pytest.approx(0.25)
    assert rows["procedural"]["mean"] == pytest.approx(0.75) and rows["procedural"]["train_map"] == "procedural:mixed"
    assert rows["train"]["eval_env"] == '{"accel_limits": true}' and rows["train"]["episodes"] == [4]
    poi = json.loads((out / "world_improvement.json").read_text())
    # procedural seeds 1.0, 0.75, 0.5 against train's 0.5, 0.25: 5 wins and one tie (0.5 = 0.5) of 6 pairs
    assert len(poi) == 1 and poi[0]["p"] == pytest.approx(5.5 / 6)
    validation = {r["world"]: r for r in json.loads((out / "world_validation.json").read_text())}
    assert validation["procedural"]["per_seed"] == [1.0, 0.75, 0.5] and validation["procedural"]["mean"] == pytest.approx(0.75)
    text = (out / "worlds.md").read_text()
    assert '| procedural | cluttered | {"accel_limits": true} | 4 | 3 | 75.00% [' in text
    assert (out / "figures" / "worlds.png").is_file() and "| procedural | procedural:mixed |" in text
    assert validation["train"]["tested_policy"] == "final" and validation["procedural"]["chosen_env_steps"] == [2000, 1000, 2000]
    assert "| 3 | 75.00% [" in text and "| best: 100.00% at 2,000, 87.50% at 1,000, 50.00% at 2,000 |" in text
    assert "| 2 | 37.50% [" in text and "| 0/2 | final |" in text  # train: two seeds, the last checkpoint tested
    assert main(["report", "--worlds", f"x={tmp_path / 'nothing'}", "--out", str(out)]) == 2
    assert "not a directory" in capsys.readouterr().err
    # more seeds of a world in a second folder, joined with a comma; a seed in both is refused
    _world_data(tmp_path / "train-more", "train", {2: "ssss"}, {2: 1.0})
    assert main(["report", "--worlds", f"train={tmp_path / 'train'},{tmp_path / 'train-more'}", "--out", str(out),
                 "--reps", "200"]) == 0
    rows = {r["world"]: r for r in json.loads((out / "world_success.json").read_text())}
    assert rows["train"]["seed_list"] == [0, 1, 2] and rows["train"]["mean"] == pytest.approx((0.5 + 0.25 + 1.0) / 3)
    assert f"`{tmp_path / 'train'}`, `{tmp_path / 'train-more'}`" in (out / "worlds.md").read_text()
    assert main(["report", "--worlds", f"train={tmp_path / 'train'},{tmp_path / 'train'}", "--out", str(out)]) == 2
    assert "more than one of its data folders" in capsys.readouterr().err


def test_report_from_data_refuses_an_empty_folder(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    assert main(["report", "--from-data", str(tmp_path / "d"), "--out", str(tmp_path / "r")]) == 2
    assert "holds no run folder" in capsys.readouterr().err

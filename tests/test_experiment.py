"""`zenav experiment` end to end on a tiny budget: every config trained and evaluated, a report, resuming."""

from __future__ import annotations

import dataclasses
import json
import shutil
import socket
import time
from pathlib import Path

import pytest
from tiny_config import tiny_toml

from zenav.deploy.cli import main
from zenav.deploy.experiment.grid import EVAL_MAPS, MANIFEST, ExperimentError, ExperimentSpec, run_experiment
from zenav.common.policy_file import read_checkpoint
from zenav.learner.checkpoint import load_checkpoint

pytestmark = pytest.mark.timeout(240)

TINY_TOML = tiny_toml(40, eval_episodes=4)
"""Seconds per config on two shared cores: small networks, short episodes, updates kept at one per env step."""

ALGOS = ("sac", "td3", "ddpg")
REWARDS = ("sparse", "slam", "dense")
SEEDS = (0, 1)
NAMES = [f"{a}-{r}-s{s}" for a in ALGOS for r in REWARDS for s in SEEDS]


def tiny_spec(out: Path, toml: Path, **changes) -> ExperimentSpec:
    settings = dict(out=out, algos=ALGOS, rewards=REWARDS, seeds=SEEDS, profile="small", minutes=None, steps=300,
                    episodes=4, config=str(toml), transport="inproc", actors=None)
    settings.update(changes)
    return ExperimentSpec(**settings)


@pytest.fixture(scope="module")
def toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY_TOML)
    return path


@pytest.fixture(scope="module")
def experiment(tmp_path_factory, toml) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("exp") / "grid"
    report = run_experiment(tiny_spec(out, toml))
    return out, report


def manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST).read_text())


def mtimes(out: Path) -> dict[str, float]:
    files = [*out.glob("runs/*/latest.pt"), *out.glob("eval/*/*/episodes.json"), out / "report" / "report.md"]
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in files}


def test_every_config_is_trained_and_evaluated_on_both_maps(experiment) -> None:
    out, report = experiment
    configs = manifest(out)["configs"]
    assert sorted(configs) == sorted(NAMES)
    for name, entry in configs.items():
        assert entry["state"] == "trained", (name, entry.get("error"))
        assert entry["env_steps"] >= 300 and (out / entry["checkpoint"]).is_file()
        assert json.loads((out / "runs" / name / "config.json").read_text())["map"] == "train"
        for map_name in EVAL_MAPS:
            meta = json.loads((out / "eval" / map_name / name / "meta.json").read_text())
            assert (meta["map"], meta["episodes"], f"{meta['algo']}-{meta['reward']}") == (map_name, 4, name.rsplit("-", 1)[0])
            assert entry["evals"][map_name]["episodes"] == 4
    assert report == out / "report" / "report.md" and report.is_file()
    text = report.read_text()
    assert "## 1. Success rate" in text and "configs were not evaluated" not in text  # the full 3 x 3 grid, both maps
    assert "| sparse | SAC-Dense [sac-dense-s1] | 4 |" in text  # each seed is its own row in write_report's tables
    assert "## Experiment: success rate across training seeds" in text
    assert "| cluttered | DDPG-Sparse | 2 |" in text  # ... and aggregated over the two seeds here
    rows = json.loads((out / "report" / "seed_aggregate.json").read_text())
    assert len(rows) == len(EVAL_MAPS) * len(ALGOS) * len(REWARDS) and all(r["pooled_episodes"] == 8 for r in rows)
    # the compact data, config by config, and the seed_stats section built from it
    assert "rooms" in EVAL_MAPS and (out / "data" / "maps.json").is_file()
    for name in NAMES:
        files = {p.name for p in (out / "data" / name).iterdir()}
        assert files == {"summary.json", "metrics.jsonl.gz", *(f"eval-{m}.csv.gz" for m in EVAL_MAPS)}, name
    assert "## Across training seeds (seed_stats)" in text and "P(dense > slam)" in text
    assert (out / "report" / "seeds.md").is_file() and (out / "report" / "figures" / "profile_rooms.png").is_file()
    success = json.loads((out / "report" / "seed_success.json").read_text())
    row = next(r for r in success if r["config"] == "SAC-Dense" and r["map"] == "sparse")
    per_seed = [configs[f"sac-dense-s{s}"]["evals"]["sparse"]["success_rate"] for s in SEEDS]
    assert row["seeds"] == 2 and row["mean"] == pytest.approx(sum(per_seed) / 2)


def test_a_second_run_does_no_work(experiment, toml) -> None:
    out, report = experiment
    before, files = (out / MANIFEST).read_text(), mtimes(out)
    started = time.monotonic()
    assert run_experiment(tiny_spec(out, toml)) == report
    assert time.monotonic() - started < 10
    assert (out / MANIFEST).read_text() == before
    assert mtimes(out) == files


def test_a_partial_experiment_is_completed_by_a_rerun(experiment, toml, tmp_path) -> None:
    out = tmp_path / "grid"
    shutil.copytree(experiment[0], out)
    files = mtimes(out)
    shutil.rmtree(out / "eval" / "cluttered" / "sac-dense-s1")  # an evaluation that was never written
    data = manifest(out)
    data["configs"]["ddpg-sparse-s0"]["state"] = "training"  # killed after its final checkpoint
    data["configs"]["ddpg-dense-s1"]["state"] = "training"  # killed before its first checkpoint
    (out / "runs" / "ddpg-dense-s1" / "latest.pt").unlink()
    (out / MANIFEST).write_text(json.dumps(data))
    run_experiment(tiny_spec(out, toml))
    configs = manifest(out)["configs"]
    assert all(entry["state"] == "trained" for entry in configs.values())
    assert all(set(entry["evals"]) == set(EVAL_MAPS) for entry in configs.values())
    assert (out / "eval" / "cluttered" / "sac-dense-s1" / "episodes.json").is_file()
    assert configs["ddpg-dense-s1"]["attempts"] == 2 and configs["ddpg-sparse-s0"]["attempts"] == 1
    after = mtimes(out)
    changed = {path for path in files if after.get(path) != files[path]}
    assert changed == {"runs/ddpg-dense-s1/latest.pt", *(f"eval/{m}/ddpg-dense-s1/episodes.json" for m in EVAL_MAPS),
                       "eval/cluttered/sac-dense-s1/episodes.json", "report/report.md"}  # fmt: skip


def test_another_train_map_and_test_maps_added_by_a_rerun(toml, tmp_path) -> None:
    out = tmp_path / "world"
    spec = tiny_spec(out, toml, algos=("sac",), rewards=("dense",), seeds=(0,), train_map="procedural:mixed",
                     eval_maps=("cluttered",))
    run_experiment(spec)
    assert json.loads((out / "runs" / "sac-dense-s0" / "config.json").read_text())["map"] == "procedural:mixed"
    first = (out / "eval" / "cluttered" / "sac-dense-s0" / "episodes.json").stat().st_mtime_ns
    run_experiment(dataclasses.replace(spec, eval_maps=("cluttered", "cluttered-dynamic")))  # one more test map
    entry = manifest(out)["configs"]["sac-dense-s0"]
    assert set(entry["evals"]) == {"cluttered", "cluttered-dynamic"} and entry["attempts"] == 1  # not retrained
    assert (out / "eval" / "cluttered" / "sac-dense-s0" / "episodes.json").stat().st_mtime_ns == first
    summary = json.loads((out / "data" / "sac-dense-s0" / "summary.json").read_text())
    assert summary["train_map"] == "procedural:mixed" and summary["eval_maps"] == ["cluttered", "cluttered-dynamic"]
    # every evaluation again with the robot's acceleration limits: evaluations redone, training not
    run_experiment(dataclasses.replace(spec, eval_maps=("cluttered",), eval_env=(("accel_limits", True),)))
    entry = manifest(out)["configs"]["sac-dense-s0"]
    assert entry["evals"]["cluttered"]["env_overrides"] == {"accel_limits": True} and entry["attempts"] == 1
    meta = json.loads((out / "eval" / "cluttered" / "sac-dense-s0" / "meta.json").read_text())
    assert meta["env_overrides"] == {"accel_limits": True}
    with pytest.raises(ExperimentError, match="--eval-env"):
        run_experiment(dataclasses.replace(spec, eval_env=(("no_such_setting", 1),)))
    with pytest.raises(ExperimentError, match="train_map"):  # another training world on the same dir
        run_experiment(dataclasses.replace(spec, train_map="train"))
    with pytest.raises(ExperimentError, match="no-such-map"):
        run_experiment(dataclasses.replace(spec, eval_maps=("no-such-map",)))


def test_the_policy_chosen_on_validation_is_tested_by_a_rerun(tmp_path, capsys) -> None:
    toml = tmp_path / "curve.toml"  # a learning curve on the validation map, so the run keeps a best.pt
    toml.write_text(TINY_TOML.replace("eval_every_steps = 0", "eval_every_steps = 100"))
    out = tmp_path / "best"
    spec = tiny_spec(out, toml, algos=("sac",), rewards=("dense",), seeds=(0,), eval_maps=("cluttered",))
    run_experiment(spec)
    final_episodes = out / "eval" / "cluttered" / "sac-dense-s0" / "episodes.json"
    first = final_episodes.stat().st_mtime_ns
    run_experiment(dataclasses.replace(spec, test_policy="best"))  # evaluations redone from best.pt, training not
    entry = manifest(out)["configs"]["sac-dense-s0"]
    record = entry["evals"]["cluttered"]
    best = read_checkpoint(out / "runs" / "sac-dense-s0" / "best.pt")
    assert entry["attempts"] == 1 and record["dir"] == "eval/cluttered/sac-dense-s0-best"
    assert record["policy"] == "best" and record["policy_version"] == best["policy"]["version"]
    assert record["chosen_at_env_steps"] == best["counters"]["evaluated_at_env_steps"] > 0
    assert record["chosen_success_rate"] == best["counters"]["eval_success_rate"]
    meta = json.loads((out / record["dir"] / "meta.json").read_text())
    assert meta["checkpoint"].endswith("best.pt") and meta["episodes"] == 4
    assert final_episodes.stat().st_mtime_ns == first  # the final checkpoint's evaluation is kept on disk
    summary = json.loads((out / "data" / "sac-dense-s0" / "summary.json").read_text())
    assert summary["test_policy"] == "best" and summary["evals"]["cluttered"]["policy"] == "best"
    files = mtimes(out)
    run_experiment(dataclasses.replace(spec, test_policy="best"))  # current: nothing redone
    assert mtimes(out) == files
    run_experiment(spec)  # back to the final checkpoint: evaluated again, the data says so
    record = manifest(out)["configs"]["sac-dense-s0"]["evals"]["cluttered"]
    assert "policy" not in record and record["dir"] == "eval/cluttered/sac-dense-s0"
    assert "test_policy" not in json.loads((out / "data" / "sac-dense-s0" / "summary.json").read_text())
    with pytest.raises(ExperimentError, match="test policy"):
        run_experiment(dataclasses.replace(spec, test_policy="median"))
    (out / "runs" / "sac-dense-s0" / "best.pt").unlink()  # as for a run without a learning curve
    capsys.readouterr()
    run_experiment(dataclasses.replace(spec, test_policy="best"))
    entry = manifest(out)["configs"]["sac-dense-s0"]
    assert "no best.pt" in entry["error"] and "eval_every_steps = 0" in entry["error"] and entry["attempts"] == 1
    assert "evaluation FAILED" in capsys.readouterr().out  # the reason given, nothing retrained


def test_a_config_whose_compact_data_matches_is_not_trained_again(experiment, toml, tmp_path) -> None:
    data = tmp_path / "data"  # the committed data of an experiment whose run dirs were lost (another machine)
    shutil.copytree(experiment[0] / "data", data)
    other = data / "td3-dense-s0" / "summary.json"  # ... one config from another budget: trained again
    summary = json.loads(other.read_text())
    summary["budget"]["steps"] = 999
    other.write_text(json.dumps(summary))
    out = tmp_path / "new"
    run_experiment(tiny_spec(out, toml, algos=("td3",), rewards=("dense", "slam"), seeds=(0, 1), data=data))
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["td3-dense-s0"]
    assert manifest(out)["configs"]["td3-dense-s0"]["state"] == "trained"
    assert json.loads(other.read_text())["budget"]["steps"] == 300  # rewritten by the new training
    assert run_experiment(tiny_spec(tmp_path / "third", toml, algos=("td3",), rewards=("slam",), seeds=(0, 1), data=data)) == data
    assert not (tmp_path / "third" / "runs").exists()


@pytest.mark.parametrize("changes, message", [
    ({"algos": ("sac", "ppo")}, "unknown algo.*'ppo'"),
    ({"rewards": ("shaped",)}, "unknown reward.*'shaped'"),
    ({"steps": None, "minutes": None}, "no training budget"),
    ({"steps": 0}, "steps must be >= 1"),
    ({"episodes": 65}, "ships 64 goals"),
    ({"transport": "mpi"}, "unknown transport"),
])  # fmt: skip
def test_bad_input_is_refused_before_any_work(tmp_path, toml, changes, message) -> None:
    with pytest.raises(ExperimentError, match=message):
        run_experiment(tiny_spec(tmp_path / "x", toml, **changes))
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("changes, message", [
    ({"steps": 200}, "other settings.*steps: 300 there, 200 now"),  # a lower budget: the checkpoints are past it
    ({"steps": 500, "profile": "paper"}, "other settings.*profile: 'small' there, 'paper' now"),
    ({"steps": None, "minutes": 5.0}, "other settings.*minutes: None there, 5.0 now; steps: 300 there, None now"),
])  # fmt: skip
def test_other_settings_on_the_same_dir_are_refused(experiment, toml, changes, message) -> None:
    out, _ = experiment
    before = (out / MANIFEST).read_text()
    with pytest.raises(ExperimentError, match=message):
        run_experiment(tiny_spec(out, toml, **changes))
    assert (out / MANIFEST).read_text() == before


def test_a_raised_budget_continues_the_trained_configs(experiment, toml, tmp_path, capsys) -> None:
    out = tmp_path / "grid"
    shutil.copytree(experiment[0], out)
    one = dict(algos=("td3",), rewards=("dense",), seeds=(0,))
    before = manifest(out)["configs"]["td3-dense-s0"]
    other_before = manifest(out)["configs"]["sac-dense-s0"]
    run_experiment(tiny_spec(out, toml, steps=600, **one))
    assert "raising the steps budget per config from 300 to 600" in capsys.readouterr().out
    data = manifest(out)
    entry = data["configs"]["td3-dense-s0"]
    assert data["settings"]["steps"] == 600 and entry["state"] == "trained" and entry["budget_raised_from"] == {"steps": 300}
    assert entry["env_steps"] >= 600 and entry["updates"] > before["updates"] and entry["attempts"] == before["attempts"] + 1
    assert entry["policy_version"] > before["policy_version"]
    replay = load_checkpoint(out / entry["checkpoint"])["replay"]  # the experiment keeps the buffer in its checkpoints
    assert replay is not None and replay["size"] == entry["env_steps"]  # so the continued run kept all its data
    for map_name in EVAL_MAPS:  # evaluated again for the new checkpoint
        assert entry["evals"][map_name]["policy_version"] == entry["policy_version"]
    curve = [json.loads(line) for line in (out / "runs" / "td3-dense-s0" / "metrics.jsonl").read_text().splitlines()]
    steps = [row["step"] for row in curve]
    assert steps == sorted(steps) and steps[0] <= before["env_steps"] < 600 <= steps[-1]  # one curve, both attempts
    untouched = data["configs"]["sac-dense-s0"]  # not in this run's grid: a later run continues it
    assert untouched["state"] == "training" and untouched["env_steps"] == other_before["env_steps"]


def test_cli_reports_bad_names(tmp_path, capsys) -> None:
    assert main(["experiment", "--out", str(tmp_path / "x"), "--algos", "sac,ppo", "--steps", "10"]) == 2
    assert "unknown algo" in capsys.readouterr().err


@pytest.mark.slow
def test_zenoh_transport(tmp_path, toml) -> None:
    with socket.socket() as sock:  # a free loopback port, so parallel runs do not meet
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    out = tmp_path / "z"  # the endpoint from --listen, not the TOML: not one of the results' settings
    report = run_experiment(tiny_spec(out, toml, algos=("td3",), rewards=("slam",), seeds=(0,), transport="zenoh", actors=1,
                                      listen=f"tcp/127.0.0.1:{port}"))
    assert json.loads((out / "runs" / "td3-slam-s0" / "config.json").read_text())["listen"] == f"tcp/127.0.0.1:{port}"
    entry = manifest(out)["configs"]["td3-slam-s0"]
    assert entry["state"] == "trained" and "reached" in entry["stop_reason"] and set(entry["evals"]) == set(EVAL_MAPS)
    assert (out / "runs" / "td3-slam-s0" / "logs" / "actor-0.log").exists() and report.is_file()


def test_minutes_budget_counts_the_killed_attempt(tmp_path, toml) -> None:
    out = tmp_path / "m"
    spec = tiny_spec(out, toml, algos=("sac",), rewards=("dense",), seeds=(0,), steps=None, minutes=0.05)
    run_experiment(spec)
    entry = manifest(out)["configs"]["sac-dense-s0"]
    assert entry["state"] == "trained" and "max_seconds" in entry["stop_reason"]
    checkpoint = out / "runs" / "sac-dense-s0" / "latest.pt"
    data = manifest(out)
    # as if killed after its last checkpoint, 10 s into an attempt: more than the 3 s budget was spent
    data["configs"]["sac-dense-s0"].update(state="training", trained_s=0.0, attempt_started=checkpoint.stat().st_mtime - 10)
    (out / MANIFEST).write_text(json.dumps(data))
    before = checkpoint.stat().st_mtime_ns
    run_experiment(spec)
    entry = manifest(out)["configs"]["sac-dense-s0"]
    assert entry["state"] == "trained" and entry["stop_reason"] == "budget reached (found on resume)"
    assert entry["trained_s"] == pytest.approx(10, abs=0.1) and checkpoint.stat().st_mtime_ns == before


def test_a_failing_config_does_not_stop_the_grid_and_ctrl_c_does(tmp_path, toml, monkeypatch) -> None:
    import zenav.deploy.roles.inproc_run
    from zenav.deploy.roles.results import RunResult
    from zenav.common.types import StopReason

    real = zenav.deploy.roles.inproc_run.train_inproc

    def flaky(cfg, progress=None):
        if cfg.algo == "td3":
            raise RuntimeError("td3 learner diverged at update 7")
        return real(cfg, progress=progress)

    out = tmp_path / "f"
    spec = tiny_spec(out, toml, algos=("td3", "sac"), rewards=("dense",), seeds=(0,))
    monkeypatch.setattr(zenav.deploy.roles.inproc_run, "train_inproc", flaky)
    report = run_experiment(spec)
    configs = manifest(out)["configs"]
    assert configs["td3-dense-s0"]["state"] == "failed" and "diverged at update 7" in configs["td3-dense-s0"]["error"]
    assert configs["sac-dense-s0"]["state"] == "trained" and "SAC-Dense" in report.read_text()
    # Ctrl-C inside training: train_inproc returns with stop_reason "interrupted"; the grid stops there
    interrupted = RunResult(run_dir=tmp_path, stop_reason=StopReason.INTERRUPTED, interrupted=True)
    monkeypatch.setattr(zenav.deploy.roles.inproc_run, "train_inproc", lambda cfg, progress=None: interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(spec)
    assert manifest(out)["configs"]["td3-dense-s0"]["state"] == "training"
    monkeypatch.setattr(zenav.deploy.roles.inproc_run, "train_inproc", real)
    run_experiment(spec)
    entry = manifest(out)["configs"]["td3-dense-s0"]
    assert entry["state"] == "trained" and entry["attempts"] == 3 and set(entry["evals"]) == set(EVAL_MAPS)

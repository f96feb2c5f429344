"""`zenav bench solve`: the pieces with hand-computed values, and one tiny real run end to end."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from zenav.deploy.bench import solve
from zenav.deploy.runconfig import FAST_SAC_MAP


def _curve(points):
    return [{"t": t, "env_steps": 100 * i, "updates": 50 * i, "success": s, "collision": 0.0}
            for i, (t, s) in enumerate(points)]


def test_first_reach_is_the_earliest_point_at_or_above_the_threshold():
    curve = _curve([(30, 0.5), (60, 0.9), (90, 0.85), (120, 0.953125)])
    assert solve.first_reach(curve, 0.90) == {"t": 60, "env_steps": 100, "updates": 50}
    assert solve.first_reach(list(reversed(curve)), 0.95) == {"t": 120, "env_steps": 300, "updates": 150}
    assert solve.first_reach(curve, 0.96) is None
    assert solve.first_reach(_curve([(10, 61 / 64)]), 0.95) is not None  # 61/64 = 95.3%: reached


def test_summary_counts_a_seed_that_never_got_there_as_after_the_budget():
    def record(seed, curve):
        return {"seed": seed, "curve": curve, "reach": {f"{int(100 * th)}": solve.first_reach(curve, th) for th in solve.THRESHOLDS},
                "final": {"validation": {"success": curve[-1]["success"]}, "cluttered": {"success": 0.9 + 0.01 * seed}},
                "selected": {"cluttered": 0.8 + 0.05 * seed}}

    records = [record(0, _curve([(30, 0.8), (60, 0.96)])), record(1, _curve([(30, 0.9), (90, 0.97)])),
               record(2, _curve([(30, 0.5), (60, 0.7)]))]
    summary = solve.summarise(records)
    assert summary["95"]["reached"] == "2/3"
    assert summary["95"]["median_t"] == 90  # median of 60, 90 and never
    assert summary["95"]["max_t"] == math.inf
    assert summary["80"]["median_t"] == 30 and summary["80"]["reached"] == "2/3"
    assert summary["final_cluttered"] == {"median": 0.91, "min": 0.9, "max": 0.92}
    assert summary["best_validation"] == 0.96
    assert summary["selected_cluttered"] == pytest.approx({"median": 0.85, "min": 0.8, "max": 0.9, "seeds": 3})
    assert json.loads(json.dumps(solve._jsonable(summary)))["95"]["max_t"] is None


def test_a_finished_run_says_when_it_reached_95_or_that_it_never_did():
    record = {"label": "S-default", "kind": "zenav", "seed": 1,
              "final": {"validation": {"success": 57 / 64}, "cluttered": {"success": 60 / 64}},
              "reach": {"95": {"t": 274.2, "env_steps": 1, "updates": 1}}}
    assert solve.run_line(record) == "S-default zenav seed 1: 95% at 274.2 s; final validation 89.1%, cluttered 93.8%"
    record["reach"]["95"] = None  # the line once read "95% at never s"
    assert solve.run_line(record) == "S-default zenav seed 1: 95% never reached; final validation 89.1%, cluttered 93.8%"


def test_success_at_updates_reads_every_run_after_the_same_training(tmp_path: Path):
    curve = _curve([(30, 0.2), (60, 0.4), (90, 0.6), (120, 0.9)])  # snapshots at 0, 50, 100, 150 updates
    assert solve.success_at_updates(curve, 100) == pytest.approx((0.2 + 0.4 + 0.6) / 3)  # the last three at or before
    assert solve.success_at_updates(curve, 149) == pytest.approx((0.2 + 0.4 + 0.6) / 3)  # 150 is past the mark
    assert solve.success_at_updates(curve, 150) == pytest.approx((0.4 + 0.6 + 0.9) / 3)
    assert solve.success_at_updates(curve, 40) == pytest.approx(0.2)  # one snapshot so far: itself
    assert solve.success_at_updates(curve, 151) is None  # this run never trained that long
    # the table: a slow run (fewer updates in the same time) is read at the same training as a fast one
    fast = {"label": "X", "kind": "zenav", "seed": 0, "curve": _curve([(30, 0.2), (60, 0.4), (90, 0.6), (120, 0.9)])}
    slow = {"label": "X", "kind": "zenav", "seed": 1, "curve": _curve([(60, 0.3), (120, 0.5)]),  # 50 updates in 120 s
            "cpu_probe_gflops": {"before": 30.04, "after": 9.96}}  # the machine slowed during the run
    (tmp_path / "X").mkdir()
    for r in (fast, slow):
        (tmp_path / "X" / f"zenav-seed{r['seed']}.json").write_text(json.dumps(r))
    rows = solve.updates_table(tmp_path, marks=(50, 150)).splitlines()
    assert rows[2] == "| X | zenav | 0 | 1 | - | 30.0% | 63.3% |"  # 150 updates in 120 s; a record without a probe
    assert rows[3] == "| X | zenav | 1 | 0 | 30.0 / 10.0 | 40.0% | - |"
    assert rows[4] == "| **X**, median | zenav | 2 seeds | | | 35.0% | 63.3% (1/2) |"
    (tmp_path / "X" / "zenav-seed1.json").unlink()
    assert solve.updates_table(tmp_path, marks=(50, 150)).splitlines()[3].startswith("| **X**, median | zenav | 1 seed |")


def test_the_config_table_pools_the_seeds_of_one_config_across_folders(tmp_path: Path):
    def record(seed, points, cluttered, lr=1e-3, label="X", **algo):
        curve = _curve(points)  # updates 0, 50, 100...: the last point's updates over its t is the rate
        return {"label": label, "kind": "zenav", "seed": seed, "minutes": 10.0, "train_args": [],
                "resolved": {"algo": {"seed": seed, "actor_lr": lr, **algo}}, "curve": curve,
                "reach": {f"{int(100 * th)}": solve.first_reach(curve, th) for th in solve.THRESHOLDS},
                "final": {"validation": {"success": curve[-1]["success"]}, "cluttered": {"success": cluttered}}}

    screens = {"A": [record(0, [(30, 0.5), (60, 0.8), (90, 0.96), (120, 0.9)], 0.875)],
               "B": [record(1, [(30, 0.25), (60, 0.5), (90, 0.75), (100, 0.75)], 0.75),
                     # a setting the earlier records did not have yet, at its declared default: pooled
                     record(2, [(30, 0.5), (60, 0.9), (90, 0.95), (150, 1.0)], 1.0, mirror=False),
                     record(3, [(30, 0.5)], 0.5, lr=3e-4)]}  # the same label, other settings: not pooled
    for folder, runs in screens.items():
        (tmp_path / folder / "X").mkdir(parents=True)
        for r in runs:
            (tmp_path / folder / "X" / f"zenav-seed{r['seed']}.json").write_text(json.dumps(r))
    rows = solve.configs_table([tmp_path / "A", tmp_path / "B"]).splitlines()
    assert len(rows) == 4
    # seeds 0-2 pooled: rates 150/120, 150/100, 150/150 updates/s -> median 1.25, shown as 1; finals 90, 75, 100%;
    # last three 88.7, 66.7, 95%; best 96, 75, 100%; 80% at 60 s, never, 60 s; 90% at 90, never, 60;
    # 95% at 90 s, never, 90 s -> 90 s (2/3); cluttered 87.5, 75, 100%
    assert rows[2] == ("| X | zenav | 3 | 1 | 90.0% [75.0-100.0] | 88.7% | 96.0% | 60 s (2/3) | 90 s (2/3) | 90 s (2/3) "
                       "| 87.5% [75.0-100.0] |")
    assert rows[3].startswith("| X (settings 2) | zenav | 1 | 0 | 50.0% [50.0-50.0] | 50.0% | 50.0% | never (0/1) |")
    # that setting away from its default is another config
    screens["B"][1]["resolved"]["algo"]["mirror"] = True
    (tmp_path / "B" / "X" / "zenav-seed2.json").write_text(json.dumps(screens["B"][1]))
    apart = solve.configs_table([tmp_path / "A", tmp_path / "B"]).splitlines()
    assert len(apart) == 5 and apart[2].startswith("| X | zenav | 2 |")
    screens["B"][1]["resolved"]["algo"]["mirror"] = False
    (tmp_path / "B" / "X" / "zenav-seed2.json").write_text(json.dumps(screens["B"][1]))
    # one folder alone: its own seeds only; one of two never got there, so the median is beyond the budget
    alone = solve.configs_table(tmp_path / "B").splitlines()
    assert alone[2].startswith("| X | zenav | 2 | 1 | 87.5% [75.0-100.0] |")
    assert alone[2].endswith("| never (1/2) | never (1/2) | never (1/2) | 87.5% [75.0-100.0] |")


def test_cpu_probe_counts_the_flops_of_its_matrix_products():
    ticks = iter([0.0, 0.0, 0.5, 1.0])  # the probe's start, then one check after each batch of 20 products
    # 40 products of 128 x 128 matrices (2 * 128^3 flops each) in 1.0 s of the fake clock
    assert solve.cpu_probe(seconds=1.0, clock=lambda: next(ticks)) == pytest.approx(40 * 2 * 128**3 / 1e9)


def test_bad_arguments_are_refused_with_a_reason(tmp_path: Path):
    with pytest.raises(solve.SolveError, match="seeds"):
        solve.run([], 1.0, 10.0, [], "x", tmp_path, peer="none")
    with pytest.raises(solve.SolveError, match="positive"):
        solve.run([0], 0.0, 10.0, [], "x", tmp_path, peer="none")
    with pytest.raises(solve.SolveError, match="SAC"):
        solve.peer_settings(["--algo", "td3"])


def test_the_table_command_refuses_a_missing_folder_and_pool_without_table(tmp_path: Path, capsys):
    from zenav.deploy.cli import main

    with pytest.raises(SystemExit, match="no results folder .*nowhere"):
        main(["bench", "solve", "--table", "--out", str(tmp_path), "--pool", str(tmp_path / "nowhere")])
    with pytest.raises(SystemExit, match="--pool goes with --table"):
        main(["bench", "solve", "--out", str(tmp_path), "--pool", str(tmp_path), "--peer", "none"])
    assert main(["bench", "solve", "--table", "--out", str(tmp_path), "--pool", str(tmp_path)]) == 0
    assert "| config | kind | runs |" in capsys.readouterr().out  # empty folders: the headers alone


def test_peer_gets_the_zenav_runs_network_batch_and_rates():
    settings = solve.peer_settings(["--hidden", "64,64", "--batch-size", "64"])
    assert settings["hidden"] == [64, 64] and settings["batch_size"] == 64 and settings["buffer_size"] == 300_000
    assert solve.peer_settings(["--buffer-size", "50000"])["buffer_size"] == 50_000  # SB3 gets the run's replay capacity
    assert settings["lr"] == 1e-3 and settings["target_entropy"] == -3.0
    assert settings["map"] == FAST_SAC_MAP  # the run's training world, whatever it is
    assert solve.peer_settings(["--map", "train"])["map"] == "train"
    assert settings["n_step"] == 3 and solve.peer_settings(["--n-step", "1"])["n_step"] == 1  # SB3 gets the same returns
    with pytest.raises(solve.SolveError, match="one learning rate"):
        solve.peer_settings(["--critic-lr", "3e-4"])


def test_the_summary_covers_every_seed_measured_in_the_folder_with_the_same_settings(tmp_path: Path):
    """A screen interleaves configs by calling run once per seed: each call's summary.json must hold all of them."""
    out = tmp_path / "solve"
    label = out / "cfg"
    label.mkdir(parents=True)

    def record(seed: int, minutes: float, success: float) -> dict:
        return {"label": "cfg", "kind": "zenav", "seed": seed, "minutes": minutes, "snapshot_every_s": 30.0,
                "train_args": [], "reach": {"80": None, "90": None, "95": None},
                "final": {name: {"success": success} for name in solve.FINAL_MAPS},
                "curve": [{"t": 30.0, "env_steps": 100, "updates": 50, "success": success}]}

    for seed, minutes, success in ((0, 10.0, 0.5), (1, 10.0, 0.7), (2, 5.0, 0.9)):
        (label / f"zenav-seed{seed}.json").write_text(json.dumps(record(seed, minutes, success)))
    summary = solve.run([1], 10.0, 30.0, [], "cfg", out, peer="none")  # seed 1 was measured: nothing trains
    assert summary["zenav"]["seeds"] == [0, 1]  # seed 0 from an earlier call; seed 2 ran 5 minutes, not 10
    assert summary["zenav"]["final_validation"] == {"median": 0.6, "min": 0.5, "max": 0.7}
    assert json.loads((label / "summary.json").read_text())["zenav"]["seeds"] == [0, 1]


def test_runs_in_the_temporary_folder_are_deleted_once_recorded_and_a_failed_one_stays(tmp_path: Path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(solve, "cpu_probe", lambda: 1.0)
    monkeypatch.setattr(solve, "resolved_settings", lambda run_dir: {})
    curve = _curve([(30, 0.5), (60, 0.96)])
    monkeypatch.setattr(solve, "evaluate_run", lambda *a, **k: {
        "curve": curve, "reach": {f"{int(100 * th)}": solve.first_reach(curve, th) for th in solve.THRESHOLDS},
        "final": {name: {"success": 0.9} for name in solve.FINAL_MAPS}})

    def train(seed, minutes, snapshot_every, train_args, run_dir, name=None):
        run_dir.mkdir(parents=True)
        (run_dir / "train.log").write_text("trained")
        if seed == 2:
            raise solve.SolveError(f"exited 1; its log {run_dir / 'train.log'}")
        return 0.0

    monkeypatch.setattr(solve, "train_zenav", train)
    out = tmp_path / "solve"
    solve.run([0, 1], 0.1, 5.0, [], "x", out, peer="none")
    assert sorted(p.name for p in (out / "x").glob("zenav-seed*.json")) == ["zenav-seed0.json", "zenav-seed1.json"]
    assert list((tmp_path / "tmp").iterdir()) == []  # both runs' folders and the scratch folder: gone
    solve.run([0], 0.1, 5.0, [], "x", out, peer="none")  # nothing to train: no scratch folder at all
    assert list((tmp_path / "tmp").iterdir()) == []
    with pytest.raises(solve.SolveError, match="its log"):
        solve.run([2], 0.1, 5.0, [], "x", out, peer="none")
    kept = list((tmp_path / "tmp").glob("zenav-solve-*/x-zenav-seed2-*/train.log"))
    assert len(kept) == 1 and kept[0].read_text() == "trained"  # the failed run's log, which its error names
    solve.run([3], 0.1, 5.0, [], "x", out, peer="none", keep_runs=tmp_path / "runs")
    assert len(list((tmp_path / "runs").glob("x-zenav-seed3-*/train.log"))) == 1  # --keep-runs keeps them


@pytest.mark.slow
def test_a_tiny_real_run_gives_a_curve_finals_a_summary_and_a_figure(tmp_path: Path):
    out = tmp_path / "solve"
    summary = solve.run([0], 0.25, 5.0, ["--hidden", "32,32", "--learning-starts", "200"], "tiny", out, peer="none",
                        episodes=8, keep_runs=tmp_path / "runs")
    record = json.loads((out / "tiny" / "zenav-seed0.json").read_text())
    times = [p["t"] for p in record["curve"]]
    assert len(times) >= 2 and times == sorted(times) and times[0] > 5.0  # seconds from launch: start-up counts
    assert all(0.0 <= p["success"] <= 1.0 for p in record["curve"])
    assert record["curve"][-1]["updates"] > 0 and set(record["final"]) == {"validation", "cluttered"}
    best = max(p["success"] for p in record["curve"])  # the kept snapshot is the latest with the best validation
    assert record["selected"]["validation"] == best
    assert record["selected"]["t"] == max(p["t"] for p in record["curve"] if p["success"] == best)
    assert 0.0 <= record["selected"]["cluttered"] <= 1.0 and "| cluttered, best-on-val. snapshot |" in solve.results_table(out)
    assert summary["zenav"]["seeds"] == [0] and (out / "solve.png").stat().st_size > 1000
    assert record["training"] and all("learner/updates" in row and "train/alpha" in row for row in record["training"])
    assert all(record["cpu_probe_gflops"][when] > 0.1 for when in ("before", "after"))  # the machine's speed beside the run
    resolved = record["resolved"]  # what the flags and the defaults of the day resolved to
    assert resolved["algo"]["hidden"] == [32, 32] and resolved["algo"]["learning_starts"] == 200
    assert resolved["algo"]["n_step"] == 3 and resolved["samples_per_insert"] == 64.0 and resolved["map"] == FAST_SAC_MAP
    # resumable: a second call with the same label and settings finds the seed done and trains nothing
    again = solve.run([0], 0.25, 5.0, ["--hidden", "32,32", "--learning-starts", "200"], "tiny", out, peer="none", episodes=8)
    assert again["zenav"] == summary["zenav"]
    with pytest.raises(solve.SolveError, match="other settings"):  # other settings under the same label: refused
        solve.run([0], 0.25, 5.0, ["--hidden", "64,64"], "tiny", out, peer="none", episodes=8)


def test_a_reader_that_goes_away_is_not_an_error():
    """`zenav bench solve --table | head`: the pipe closes before the table is written; no traceback, no error line."""
    import subprocess
    import sys

    folder = Path(__file__).resolve().parents[1] / "docs" / "results" / "solve" / "screen-anneal-10min"
    script = f"'{sys.executable}' -m zenav bench solve --table --out '{folder}' 2>&1 >&3 | cat; exit ${{PIPESTATUS[0]}}"
    # stdout goes to a pipe whose reader (`true`) has exited; stderr is what this test reads
    proc = subprocess.run(["bash", "-c", f"exec 3> >(true); sleep 0.2; {script}"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == ""


def test_a_progress_line_tells_the_budget_gone_the_snapshots_and_the_last_ones_updates(tmp_path: Path):
    run = tmp_path / "run"
    assert solve.progress_line(run, 30.0, 10) == "0.5 of 10 min, 0 snapshots"  # nothing kept yet, not even the folder
    snaps = run / "snapshots"
    snaps.mkdir(parents=True)
    (snaps / "s000030-u000004672.pt").write_bytes(b"")
    assert solve.progress_line(run, 45.0, 10) == "0.8 of 10 min, 1 snapshot, 4,672 updates at the last"
    (snaps / "s000060-u000012001.pt").write_bytes(b"")
    assert solve.progress_line(run, 66.0, 10) == "1.1 of 10 min, 2 snapshots, 12,001 updates at the last"
    sb3 = tmp_path / "sb3" / "snapshots"  # SB3's: a zip, its counters in a JSON beside it
    sb3.mkdir(parents=True)
    (sb3 / "s000030.zip").write_bytes(b"")
    (sb3 / "s000030.json").write_text(json.dumps({"updates": 2500, "env_steps": 3500}))
    assert solve.progress_line(sb3.parent, 40.0, 10).endswith("1 snapshot, 2,500 updates at the last")
    (sb3 / "s000060.zip").write_bytes(b"")
    (sb3 / "s000060.json").write_text('{"upd')  # being written as the line is made
    assert solve.progress_line(sb3.parent, 61.0, 10) == "1.0 of 10 min, 2 snapshots"


def test_a_long_run_prints_progress_and_one_past_its_deadline_is_killed(tmp_path: Path, monkeypatch):
    import sys

    monkeypatch.setattr(solve, "PROGRESS_EVERY_S", 0.2)
    seen: list[float] = []
    solve._run_logged([sys.executable, "-c", "import time; time.sleep(1.0)"], tmp_path / "a.log", deadline_s=30,
                      progress=seen.append)
    assert len(seen) >= 2 and seen[0] >= 0.2 and all(b - a >= 0.15 for a, b in zip(seen, seen[1:]))  # one a 0.2 s
    started = time.monotonic()
    with pytest.raises(solve.SolveError, match="ran past 1 s"):
        solve._run_logged([sys.executable, "-c", "import time; time.sleep(30)"], tmp_path / "b.log", deadline_s=1.0)
    assert time.monotonic() - started < 10  # killed at its deadline, not waited for


def test_the_training_trace_is_the_last_metrics_row_before_each_snapshot(tmp_path: Path):
    launched = 1000.0
    rows = [{"time": launched + s, "learner/updates": u, "train/alpha": a, "episode/timeout_rate": 0.5, "other": 1}
            for s, u, a in ((10, 100, 0.9), (25, 400, 0.51234567), (40, 900, 0.2), (55, 1500, 0.1))]
    (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + '\n{"time": 106')  # cut short
    curve = [{"t": 5.0}, {"t": 30.0}, {"t": 60.0}]
    trace = solve.training_trace(tmp_path, launched, curve)
    # t = 5 s: no row yet, skipped; 30 s: the 25-s row; 60 s: the 55-s row; only TRACE_FIELDS, rounded
    assert trace == [{"t": 25.0, "learner/updates": 400.0, "train/alpha": 0.5123, "episode/timeout_rate": 0.5},
                     {"t": 55.0, "learner/updates": 1500.0, "train/alpha": 0.1, "episode/timeout_rate": 0.5}]
    assert solve.training_trace(tmp_path / "sb3", launched, curve) == []  # no metrics: an SB3 run's folder

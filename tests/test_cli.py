"""The command line: --version everywhere, one-line errors with exit 2, derived flags, an exact step budget."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tiny_config import tiny_toml
from zenav.deploy.cli import _run_config, build_parser, main

COMMANDS = ("train", "learner", "actor", "router", "status", "eval", "report", "experiment", "bench", "demo")


def _zenav(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenav", *argv], capture_output=True, text=True, timeout=120)


def test_version_on_the_top_and_on_every_command(capsys):
    import numpy
    import torch

    import zenav

    for argv in (["--version"], *([c, "--version"] for c in COMMANDS)):
        assert main(list(argv)) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"zenav {zenav.__version__} ") and torch.__version__ in out and numpy.__version__ in out


@pytest.mark.parametrize("argv, fragment", [
    (["train", "--steps", "x"], "argument --steps: expected an integer, got 'x'"),
    (["train", "--steps", "0"], "argument --steps: must be >= 1"),
    (["train", "--threads", "two"], "argument --threads: expected an integer"),
    (["train", "--reward", "dnse"], "argument --reward: invalid choice"),
    (["experiment", "--out", "x", "--seeds", "a"], "argument --seeds: expected comma-separated integers"),
    (["experiment", "--out", "x", "--algos", "sac,ppo"], "unknown algo 'ppo'; valid: sac, td3, ddpg"),
    (["eval", "--checkpoint", "c", "--out", "o", "--env", "radius"], "argument --env: expected KEY=VALUE"),
])
def test_a_bad_flag_value_is_one_line_and_exit_2(capsys, argv, fragment):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err and err.startswith(f"zenav {argv[0]}: error:")


def test_report_with_bad_input_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err == f"zenav report: error: {tmp_path / 'missing'}: not a directory\n"
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_bad_config_file_is_one_line_not_a_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[run]\nenv = 5\n")
    done = _zenav("train", "--config", str(bad), "--steps", "10")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0 and "[run] env = 5" in done.stderr


def test_every_algo_and_learner_key_is_a_flag(monkeypatch):
    from zenav.deploy import runconfig

    monkeypatch.setattr(runconfig, "usable_cores", lambda: 1)  # no split update added (tests/test_split.py)
    args = build_parser().parse_args(["train", "--no-bf16", "--threads", "3", "--batch-size", "64", "--hidden", "64,32",
                                      "--weights-every", "9", "--save-replay", "--max-updates", "500", "--no-compile"])
    cfg = _run_config(args)
    assert cfg.algo_overrides == {"bf16": False, "threads": 3, "batch_size": 64, "hidden": (64, 32), "compile": False}
    algo = cfg.algo_config()
    assert (algo.bf16, algo.threads, algo.batch_size, algo.hidden) == (False, 3, 64, (64, 32))
    assert (cfg.learner.weights_every, cfg.learner.save_replay, cfg.learner.max_updates) == (9, True, 500)
    assert _run_config(build_parser().parse_args(["train", "--bf16"])).algo_config().bf16 is True
    learner_args = build_parser().parse_args(["learner", "--threads", "2"])
    assert _run_config(learner_args).algo_config().threads == 2


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_inproc_run_stops_exactly_at_the_step_budget_with_the_threads_asked(tmp_path, monkeypatch, capsys):
    import torch

    asked: list[int] = []
    real = torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (asked.append(n), real(n)))
    config = tmp_path / "tiny.toml"
    config.write_text(tiny_toml(max_steps=40).replace("threads = 1\n", ""))
    run_dir = tmp_path / "run"
    rc = main(["train", "--transport", "inproc", "--config", str(config), "--steps", "301", "--threads", "1",
               "--run-dir", str(run_dir), "--no-progress", "--no-bf16"])
    assert rc == 0
    final = json.loads((run_dir / "final_status.json").read_text())
    assert final["env_steps"] == 301 and final["stop_reason"] == "max_env_steps" and final["stop_detail"] == "max_env_steps 301 reached"
    assert "env steps 301," in capsys.readouterr().out
    assert asked == [1]
    recorded = json.loads((run_dir / "config.json").read_text())
    assert recorded["steps"] == recorded["learner"]["max_env_steps"] == 301
    assert recorded["algo_overrides"]["threads"] == 1 and recorded["algo_overrides"]["bf16"] is False


def test_the_zenav_command_exits_2_on_a_bad_flag():
    done = _zenav("train", "--seed", "a")
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "--seed" in done.stderr
    assert _zenav("--version").stdout.startswith("zenav ")


def test_run_key_file_is_checked_at_once_and_handed_to_every_transport_end(tmp_path, capsys, monkeypatch):
    from zenav.common.codec import KEY_FILE_ENV, FrameAuth

    monkeypatch.setenv(KEY_FILE_ENV, "unset-after-the-test")  # records the variable's state, so teardown restores it
    monkeypatch.delenv(KEY_FILE_ENV)  # (main sets it in os.environ: no later test may inherit a run key)
    assert main(["status", "--run-key-file", str(tmp_path / "missing.key"), "--timeout", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "cannot read the run key file" in err and len(err.strip().splitlines()) == 1
    key = tmp_path / "run.key"
    key.write_text("a-shared-run-key-of-enough-bytes\n")
    from zenav.deploy import cli

    monkeypatch.setitem(cli.COMMANDS, "status", lambda args: 0)  # the key handling only, no Zenoh
    assert main(["status", "--run-key-file", str(key)]) == 0
    import os

    assert os.environ[KEY_FILE_ENV] == str(key.resolve())  # children and every default `auth` read it from here
    assert FrameAuth.from_env() is not None


def test_a_run_with_a_learning_curve_keeps_its_best_policy_and_says_where(tmp_path, capsys):
    from zenav.actors.evaluate import load_policy
    from zenav.deploy.roles.build import kept_best

    config = tmp_path / "tiny.toml"
    config.write_text(tiny_toml(max_steps=40, eval_episodes=4).replace("eval_every_steps = 0", "eval_every_steps = 100"))
    run_dir = tmp_path / "run"
    rc = main(["train", "--transport", "inproc", "--config", str(config), "--steps", "400", "--eval-map", "empty",
               "--run-dir", str(run_dir), "--no-progress", "--no-bf16"])
    assert rc == 0
    final = json.loads((run_dir / "final_status.json").read_text())
    history = final["eval_history"]
    assert len(history) >= 3
    top = max(rate for _, rate in history)
    steps = max(s for s, rate in history if rate == top)  # the latest of the best
    assert final["eval_best"] == {"env_steps": steps, "success_rate": top, "path": str(run_dir / "best.pt")}
    policy, saved = load_policy(run_dir / "best.pt")  # reads like a checkpoint (zenav eval, zenav export)
    assert saved["counters"]["evaluated_at_env_steps"] == steps and saved["counters"]["eval_map"] == "empty"
    assert kept_best(run_dir, "empty") == (steps, top) and kept_best(run_dir, "validation") is None
    assert f"best on the eval map {top:.1%} at {steps:,} env steps: {run_dir / 'best.pt'}" in capsys.readouterr().out

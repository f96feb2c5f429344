"""`stop_at_success` (`zenav train --stop-at-success RATE`): the run ends at the first greedy evaluation on
the eval map that reaches the rate, with that policy kept as best.pt; bad values are clear errors."""

from __future__ import annotations

import pytest
from tiny_config import tiny_toml

from zenav.actors import greedy_eval
from zenav.common.types import StopReason
from zenav.deploy.cli import main
from zenav.deploy.runconfig import load_run_config
from zenav.deploy.roles.inproc_run import train_inproc
from zenav.learner.config import ConfigError

pytestmark = pytest.mark.timeout(120)

BUDGET = 5000


def _scripted(rates: list[float], calls: list[int]):
    """An `_episodes` whose k-th evaluation succeeds in rates[k] of 20 episodes (the last rate repeats)."""
    def episodes(msg, env_cfg, nav_map, start, goals):
        rate = rates[min(len(calls), len(rates) - 1)]
        calls.append(msg.version)
        wins = round(20 * rate)
        return ["success"] * wins + ["collision"] * (20 - wins), [0.0] * 20
    return episodes


def _config(tmp_path, **flags):
    (tmp_path / "tiny.toml").write_text(tiny_toml(30))
    return load_run_config(tmp_path / "tiny.toml", algo="td3", steps=BUDGET, eval_every_steps=1000,
                           run_dir=str(tmp_path / "run"), **flags)


def test_the_run_stops_at_the_first_evaluation_that_reaches_the_rate(tmp_path, monkeypatch):
    calls: list[int] = []
    monkeypatch.setattr(greedy_eval, "_episodes", _scripted([0.4, 0.6, 0.85, 1.0], calls))
    result = train_inproc(_config(tmp_path, stop_at_success=0.8), progress=False)
    assert result.stop_reason is StopReason.SOLVED and result.budget_met and result.exit_code == 0
    assert "85.0% on validation" in result.stop_detail and ">= stop_at_success 0.8" in result.stop_detail
    # three evaluations in the loop (40, 60, 85%), the last at about 3000 env steps, then the final one
    assert len(calls) == 4 and 3000 <= result.env_steps < 4000 < BUDGET
    assert result.eval_best["success_rate"] == 1.0  # the final evaluation (the fourth rate) is kept as the best
    assert (tmp_path / "run" / "best.pt").is_file()


def test_without_it_the_run_spends_its_budget(tmp_path, monkeypatch):
    calls: list[int] = []
    monkeypatch.setattr(greedy_eval, "_episodes", _scripted([1.0], calls))
    result = train_inproc(_config(tmp_path), progress=False)
    assert result.stop_reason is StopReason.MAX_ENV_STEPS and result.env_steps >= BUDGET
    assert len(calls) == BUDGET // 1000  # at 1000, 2000, 3000 and 4000 env steps in the loop, then the final one


@pytest.mark.parametrize("flags, message", [
    ({"stop_at_success": 0.0}, "stop_at_success must be in"),
    ({"stop_at_success": 1.5}, "stop_at_success must be in"),
    ({"stop_at_success": 0.9, "eval_every_steps": 0}, "stop_at_success needs greedy evaluations"),
])
def test_bad_values_are_config_errors(tmp_path, flags, message):
    (tmp_path / "tiny.toml").write_text(tiny_toml(30))
    with pytest.raises(ConfigError, match=message):
        load_run_config(tmp_path / "tiny.toml", **{"eval_every_steps": 1000, **flags})


def test_the_flag(tmp_path, capsys):
    assert main(["train", "--stop-at-success", "1.2", "--steps", "100", "--run-dir", str(tmp_path / "r")]) == 2
    assert "stop_at_success must be in (0, 1]" in capsys.readouterr().err

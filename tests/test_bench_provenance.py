"""Every benchmark's JSON says which code, libraries and machine produced it, and when."""

from __future__ import annotations

import datetime
import importlib
import inspect
import json
import os

import numpy
import pytest
import torch

import zenav
from zenav.deploy.bench.provenance import machine_info


def test_machine_info_names_versions_cpu_cores_and_time():
    info = machine_info()
    assert (info["zenav"], info["torch"], info["numpy"]) == (zenav.__version__, torch.__version__, numpy.__version__)
    assert info["cpu_model"] and info["cpu_model"] != "unknown"
    assert info["cpu_count"] == os.cpu_count() and 1 <= info["cpus_usable"] <= info["cpu_count"]
    stamp = datetime.datetime.fromisoformat(info["timestamp"])
    assert stamp.tzinfo is not None and abs((datetime.datetime.now(datetime.timezone.utc) - stamp).total_seconds()) < 60


def test_bench_sim_json_carries_the_machine(capsys):
    from zenav.deploy.bench.sim import run

    run(json_out=True, sizes=(2,), window_s=0.02)
    records = json.loads(capsys.readouterr().out)
    assert records and all(r["machine"]["torch"] == torch.__version__ and r["machine"]["cpu_count"] for r in records)


@pytest.mark.parametrize("name", ["sim", "policy", "learner", "transport", "e2e"])
def test_every_bench_stamps_its_records_with_the_one_helper(name):
    module = importlib.import_module(f"zenav.deploy.bench.{name}")
    assert module.stamp is importlib.import_module("zenav.deploy.bench.provenance").stamp
    assert "stamp(records)" in inspect.getsource(module.run)


def test_bench_policy_times_the_same_actions_in_numpy_and_torch(capsys):
    """The two columns of `zenav bench policy` compute the same explore step, so their ratio compares
    like with like; a run gives one record per profile and K, and start-up records when asked."""
    import numpy as np

    from zenav.actors.policy import Policy
    from zenav.common.types import OBS_DIM
    from zenav.deploy.bench.policy import _torch_act, random_weights, run

    policy = Policy.from_weights(random_weights((16, 8)))
    obs = np.random.default_rng(3).uniform(-1, 1, (5, OBS_DIM)).astype(np.float32)
    ours = policy.act(obs, "explore", np.random.default_rng(7))
    theirs = _torch_act(policy)(obs, np.random.default_rng(7))
    assert ours.shape == (5, 2) and np.allclose(ours, theirs, rtol=1e-5, atol=1e-6)
    assert not np.allclose(ours, policy.act(obs, "explore", np.random.default_rng(8)))  # the noise is drawn

    records = run(json_out=True, profiles=("small",), sizes=(1, 4), seconds=0.03, starts=0)
    printed = json.loads(capsys.readouterr().out)
    assert [(r["kind"], r["profile"], r["envs"]) for r in printed] == [("act", "small", 1), ("act", "small", 4)]
    for record in records:
        assert record["numpy_us"] > 0 and len(record["numpy_windows_us"]) == 5
        assert record["ratio_torch_vs_numpy"] == pytest.approx(record["torch_us"] / record["numpy_us"])
    with pytest.raises(ValueError, match="unknown profile"):
        run(profiles=("huge",), starts=0)

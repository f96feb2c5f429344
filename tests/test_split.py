"""SAC's split update (`split_update`): the actor's and temperature's step in a process of its own.

Each SAC built here starts a policy process (a spawn, ~2-3 s for its imports), so the tests share as
few as they can and close every one they start.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal

import numpy as np
import pytest
import torch

from zenav.common.types import OBS_DIM
from zenav.learner.algorithms import DivergenceError, make_algorithm
from zenav.learner.config import ConfigError, algo_config
from zenav.learner.split import PolicyProcessError

from test_algorithms import BATCH, make_batch, one_thread, params, same, small  # noqa: F401 (one_thread: autouse)
from tiny_config import tiny_toml

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def split_sac():
    made = []

    def build(**overrides):
        sac = make_algorithm(small("sac", split_update=True, **overrides))
        made.append(sac)
        return sac

    yield build
    for sac in made:
        sac.close()
    for sac in made:
        assert not sac._policy.process.is_alive()


def _weighted(seed: int):
    batch = make_batch(seed)
    return batch._replace(discounts=np.full(BATCH, 0.99 ** 3, np.float32), weights=np.ones(BATCH, np.float32))


def _actor_steps(state) -> int:
    return int(state["actor_optimizer"]["state"][0]["step"])


def test_every_batch_gets_one_policy_step_in_another_process(split_sac):
    sac = split_sac()
    assert sac._policy.process.pid != os.getpid() and sac._policy.process.is_alive()
    actor0, alpha0 = params(sac.actor), float(sac.log_alpha.detach())
    for step in range(40):
        metrics = sac.update(_weighted(step % 5))
    assert set(metrics) == {"critic_loss", "actor_loss", "q_mean", "alpha", "alpha_loss", "entropy", "td_errors",
                            "policy_step_lag"}
    assert 0 <= metrics["policy_step_lag"] <= 5  # four slots and the batch in hand
    state = sac.state_dict()  # waits for the policy process to finish every batch handed over
    assert sac.num_updates == state["num_updates"] == 40
    assert _actor_steps(state) == 40 and int(state["alpha_optimizer"]["state"][0]["step"]) == 40
    assert int(state["qf_optimizer"]["state"][0]["step"]) == 40
    # the learner's own actor is the policy process's after its 40th step
    assert same(params(sac.actor), [state["actor"][name] for name, _ in sac.actor.named_parameters()])
    assert not same(params(sac.actor), actor0) and float(sac.log_alpha.detach()) != alpha0
    assert torch.equal(state["log_alpha"], sac.log_alpha.detach())


def test_a_split_update_learns_a_fixed_batch_and_moves_its_targets_by_tau(split_sac):
    sac = split_sac()
    batch = make_batch()
    losses = [sac.update(batch)["critic_loss"] for _ in range(60)]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5])
    before, online_before = params(sac.qf_target), params(sac.qf)
    sac.update(batch)
    online = params(sac.qf)
    for target, old, new in zip(params(sac.qf_target), before, online, strict=True):
        torch.testing.assert_close(target, old + sac.config.tau * (new - old))
    assert not same(online, online_before)
    alphas = [sac.update(batch)["alpha"] for _ in range(100)]
    # the entropy (~1.3) is above the target (-3), so the temperature falls at every step (Adam, lr 1e-3)
    assert alphas[-1] < alphas[0] < 1.0 and alphas[-1] < 0.95


def test_states_cross_between_split_and_sequential_learners_and_a_load_replaces_the_policy_process_state(split_sac):
    sequential = make_algorithm(small("sac"))
    for step in range(3):
        sequential.update(make_batch(step))
    split = split_sac()
    split.load_state_dict(sequential.state_dict())
    assert same(params(split.actor), params(sequential.actor))
    for step in range(5):
        split.update(make_batch(step))
    kept = split.state_dict()
    assert kept["num_updates"] == 8 and _actor_steps(kept) == 8
    for step in range(5):
        split.update(make_batch(step))
    assert _actor_steps(split.state_dict()) == 13
    split.load_state_dict(kept)  # a rollback: the policy process takes this state before the next update
    assert same(params(split.actor), [kept["actor"][name] for name, _ in split.actor.named_parameters()])
    assert _actor_steps(split.state_dict()) == 8  # not the policy process's (13): it has not been given the load yet
    split.update(make_batch(0))
    again = split.state_dict()
    assert again["num_updates"] == 9 and _actor_steps(again) == 9
    back = make_algorithm(small("sac"))
    back.load_state_dict(again)  # and into a sequential learner
    assert same(params(back.actor), params(split.actor)) and back.num_updates == 9
    back.update(make_batch(1))


def test_a_diverging_policy_step_is_a_divergence_of_the_learner_and_leaves_the_actor(split_sac):
    sac = split_sac()
    sac.update(make_batch(0))
    sac.state_dict()  # the first policy step is done and in the learner's actor
    actor = params(sac.actor)
    sac._policy.submit(torch.full((BATCH, OBS_DIM), float("nan")))  # past the learner's batch checks
    sac.state_dict()  # the policy process has taken the bad batch: its step was refused, nothing published
    assert same(params(sac.actor), actor)
    with pytest.raises(DivergenceError, match="actor loss is nan.*in the policy process"):
        sac.update(make_batch(1))  # raised before this update changes anything, as a sequential one would
    assert sac.num_updates == 1
    sac.update(make_batch(1))  # the learner goes on, as after any skipped update
    state = sac.state_dict()
    assert _actor_steps(state) == 2 and state["num_updates"] == 2


def test_ctrl_c_leaves_the_policy_process_to_the_learner(split_sac):
    """Ctrl-C reaches the whole process group; the learner stops on it and its final checkpoint needs the
    policy process, which therefore ignores SIGINT and SIGTERM and stops only when the learner closes it."""
    sac = split_sac()
    sac.update(make_batch(0))
    for sig in (signal.SIGINT, signal.SIGTERM):
        os.kill(sac._policy.process.pid, sig)
    sac._policy.process.join(timeout=1.0)
    assert sac._policy.process.is_alive()
    sac.update(make_batch(1))
    assert _actor_steps(sac.state_dict()) == 2
    sac.close()
    assert not sac._policy.process.is_alive()


def test_a_killed_policy_process_is_an_error_not_a_hang(split_sac):
    sac = split_sac()
    sac.update(make_batch(0))
    os.kill(sac._policy.process.pid, signal.SIGKILL)
    sac._policy.process.join(timeout=10)
    with pytest.raises(PolicyProcessError, match="exited with code -9"):
        sac.update(make_batch(1))
    with pytest.raises(PolicyProcessError, match="exited with code -9"):
        sac.state_dict()


def test_a_policy_process_that_died_holding_a_lock_is_an_error_not_a_hang(split_sac):
    """A process killed inside `with lock:` never releases it: the learner must not wait for it forever."""
    sac = split_sac()
    sac.update(make_batch(0))
    sac._policy.shared.critics_lock.acquire()  # as if the policy process had died holding it
    os.kill(sac._policy.process.pid, signal.SIGKILL)
    sac._policy.process.join(timeout=10)
    with pytest.raises(PolicyProcessError, match="exited with code -9"):
        sac._policy.push(sac.qf)  # the critics' hand-over, which waits for that lock


def _learner_that_dies_holding_the_locks(pids) -> None:
    """A learner process for the next test: it takes both locks, hands a batch over, reports its policy
    process's pid, and waits to be killed."""
    import time

    torch.set_num_threads(1)
    sac = make_algorithm(small("sac", split_update=True))
    sac.update(make_batch(0))
    shared = sac._policy.shared
    shared.critics_lock.acquire()
    shared.actor_lock.acquire()
    sac._policy.submit(torch.zeros(4, OBS_DIM))  # the policy process takes it and waits for a lock
    pids.put(sac._policy.process.pid)
    time.sleep(600)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"  # exited, not yet reaped by its new parent
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads process states from /proc")
def test_the_policy_process_of_a_learner_killed_holding_a_lock_exits():
    """The learner SIGKILLed inside `with lock:` (the supervisor restarts it): its orphaned policy process
    must not wait for the lock forever, holding the launcher's inherited stdout and stderr open."""
    import time

    ctx = multiprocessing.get_context("spawn")
    pids = ctx.Queue()
    learner = ctx.Process(target=_learner_that_dies_holding_the_locks, args=(pids,))  # not a daemon: it has a child
    learner.start()
    try:
        policy_pid = pids.get(timeout=90)
        time.sleep(1.0)  # the policy process is now waiting for a lock the learner holds
        assert not _gone(policy_pid)
        os.kill(learner.pid, signal.SIGKILL)
        learner.join(timeout=10)
        deadline = time.monotonic() + 15
        while not _gone(policy_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _gone(policy_pid), "the orphaned policy process still waits for the dead learner's lock"
    finally:
        if learner.is_alive():
            learner.kill()
        try:
            os.kill(policy_pid, signal.SIGKILL)
        except (ProcessLookupError, NameError, UnboundLocalError):
            pass


@pytest.mark.parametrize("overrides, message", [
    ({"algo": "td3"}, "split_update is for SAC"),
    ({"parallel_update": True}, "choose one"),
    ({"device": "cuda"}, "runs on device 'cpu'"),
])
def test_split_update_refuses_what_it_cannot_do(overrides, message):
    algo = overrides.pop("algo", "sac")
    with pytest.raises(ConfigError, match=message):
        algo_config(algo, "small", split_update=True, **overrides)


def test_a_run_with_a_split_update_trains_checkpoints_and_stops_its_policy_process(tmp_path):
    from zenav.common.policy_file import read_checkpoint
    from zenav.deploy.cli import main

    config = tmp_path / "tiny.toml"
    config.write_text(tiny_toml(max_steps=40))
    run_dir = tmp_path / "run"
    rc = main(["train", "--transport", "inproc", "--config", str(config), "--steps", "400", "--split-update",
               "--run-dir", str(run_dir), "--no-progress"])
    assert rc == 0
    final = json.loads((run_dir / "final_status.json").read_text())
    assert final["env_steps"] == 400 and final["updates"] > 0
    checkpoint = read_checkpoint(run_dir / "latest.pt")
    assert checkpoint["algo_config"]["split_update"] is True
    state = checkpoint["algorithm"]
    assert state["num_updates"] == final["updates"] == _actor_steps(state)
    assert not [child for child in multiprocessing.active_children() if child.name == "zenav-policy-step"]


def test_zenav_train_splits_the_small_sac_update_where_there_are_two_cores(monkeypatch):
    from zenav.deploy import runconfig
    from zenav.deploy.runconfig import load_run_config

    monkeypatch.setattr(runconfig, "usable_cores", lambda: 2)
    assert load_run_config(None).algo_config().split_update is True  # zenav train's defaults: SAC, small
    assert load_run_config(None, algo_flags={"split_update": False}).algo_config().split_update is False
    assert load_run_config(None, algo_flags={"parallel_update": True}).algo_config().split_update is False
    assert load_run_config(None, profile="paper").algo_config().split_update is False  # Table 1's own step
    assert load_run_config(None, algo="td3").algo_config().split_update is False
    assert load_run_config(None, table1=True).algo_config().split_update is False  # zenav experiment's grid
    monkeypatch.setattr(runconfig, "usable_cores", lambda: 1)
    assert load_run_config(None).algo_config().split_update is False  # one core: the two would take turns

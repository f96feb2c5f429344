"""System tests: the real learner and actor processes over Zenoh on loopback.

Every test uses a free random port on 127.0.0.1 (multicast scouting is off in make_config), a
tiny budget (small profile, short warm-up, no greedy evaluation), and bounded waits; every
process it starts is joined, and the tests that run `zenav` commands check that no process
outlives them.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

zenoh = pytest.importorskip("zenoh")

from system_helpers import (  # noqa: E402
    ZENAV,
    ProcessTree,
    free_port,
    kill_tree,
    read_json,
    wait_for,
    write_config,
    zenav,
)

SPAWN = mp.get_context("spawn")
ACTORS = ("actor-0", "actor-1")
UPDATES = 600


class StatusProbe:
    """One Zenoh session of the test's own, asking a learner for its status."""

    def __init__(self, endpoint: str, run: str) -> None:
        from zenav.deploy.transport.zenoh import make_config

        self.run = run
        self.session = zenoh.open(make_config("peer", connect=[endpoint]))

    def __call__(self, timeout: float = 1.0) -> dict[str, Any] | None:
        from zenav.deploy.transport.status import query_status

        return query_status(self.session, self.run, timeout=timeout)

    def close(self) -> None:
        self.session.close()


def _actor_entry(status: dict[str, Any], actor_id: str) -> dict[str, Any]:
    return next((a for a in status.get("actors", []) if a["id"] == actor_id), {})


# ---------------------------------------------------------------- 1, 2: loopback learner + 2 actors


@pytest.fixture(scope="module")
def loopback_run(tmp_path_factory) -> dict[str, Any]:
    """learner_main and two actor_main processes (spawn) over tcp/127.0.0.1:<free port>.

    While it runs, one status is taken with query_status and one with `zenav status --json`.
    """
    from zenav.actors.actor import ActorConfig
    from zenav.deploy.roles.processes import ActorProcessConfig, LearnerProcessConfig, ZenohEndpoints, actor_main, learner_main
    from zenav.deploy.runconfig import load_run_config

    run_dir = tmp_path_factory.mktemp("loopback")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = "sysloop"
    toml = write_config(run_dir)
    toml.write_text(toml.read_text() + f"max_updates = {UPDATES}  # a budget in updates: the same work however loaded the machine is\n")
    cfg = load_run_config(toml, name=run, two_core=True)
    stop = SPAWN.Event()
    learner = SPAWN.Process(target=learner_main, name="test-learner",
                            args=(LearnerProcessConfig(cfg.to_dict(), str(run_dir), ZenohEndpoints(listen=[endpoint])),),
                            kwargs={"stop": stop})
    actors = [
        SPAWN.Process(target=actor_main, name=f"test-{actor_id}", args=(ActorProcessConfig(
            run=run, actor=ActorConfig(actor_id=actor_id, num_envs=cfg.envs_per_actor, seed=100 + i, weights_timeout_s=60.0,
                                       env=cfg.env_config()),
            zenoh=ZenohEndpoints(connect=[endpoint]), log_file=str(run_dir / "logs" / f"{actor_id}.log")),),
            kwargs={"stop": stop})
        for i, actor_id in enumerate(ACTORS)
    ]
    result: dict[str, Any] = {"run_dir": run_dir, "endpoint": endpoint, "run": run}
    for proc in actors:
        proc.start()
    probe = StatusProbe(endpoint, run)
    try:
        # the actors wait for a learner; starting it once both do keeps a slow-starting actor in the run
        logs = [run_dir / "logs" / f"{actor_id}.log" for actor_id in ACTORS]
        waiting = wait_for(lambda: all(p.exists() and "waiting for a learner" in p.read_text() for p in logs), timeout=90)
        assert waiting, "the actors did not start"
        learner.start()
        def both_actors_reporting() -> dict[str, Any] | None:
            status = probe()
            if status and status["updates"] > 0 and status.get("actors_alive") == 2 and all(
                    _actor_entry(status, a).get("policy_lag") is not None and _actor_entry(status, a).get("env_steps_per_s")
                    for a in ACTORS):
                return status
            return None

        result["live_status"] = wait_for(both_actors_reporting, timeout=90)
        cli = subprocess.run([ZENAV, "status", "--json", "--run", run,
                              "--connect", endpoint, "--timeout", "5"], capture_output=True, text=True, timeout=60)
        result["cli"] = cli
        learner.join(timeout=120)
        result["learner_exitcode"] = learner.exitcode
    finally:
        probe.close()
        stop.set()  # actors run until told to stop, as under the supervisor
        started = [proc for proc in [learner, *actors] if proc.pid is not None]
        for proc in started:
            proc.join(timeout=30)
        result["actor_exitcodes"] = [proc.exitcode for proc in actors]
        for proc in started:
            if proc.is_alive():
                proc.kill()
                proc.join(5)
    result["alive_after"] = [proc.name for proc in started if proc.is_alive()]
    final = run_dir / "final_status.json"
    result["final"] = read_json(final) if final.exists() else None
    return result


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_loopback_learner_and_two_actors(loopback_run) -> None:
    assert loopback_run["learner_exitcode"] == 0
    assert loopback_run["actor_exitcodes"] == [0, 0]
    assert loopback_run["alive_after"] == []
    final = loopback_run["final"]
    assert final is not None, "the learner wrote no final_status.json"
    assert final["stop_reason"].startswith("max_updates") and final["updates"] == UPDATES
    assert final["version"] > 1  # weights were published again and again, not only version 0
    # transitions: no gaps, no bad frames, every received row inserted or dropped
    assert final["missing_transitions"] == 0 and final["bad_frames"] == 0
    assert set(final["senders"]) == set(ACTORS)
    for actor_id, sender in final["senders"].items():
        assert sender["received"] > 0, actor_id
        assert sender["received"] == sender["inserted"] + sender["dropped"], actor_id
        assert sender["dropped"] == 0 and sender["rejected_batches"] == 0, actor_id
        assert sender["last_version"] >= 1, f"{actor_id} never acted with weights newer than version 0"
    assert sum(s["received"] for s in final["senders"].values()) == final["env_steps"]
    # the transport's view: both actors seen alive, each delivered at least what the learner took in
    assert {a["id"] for a in final["actors"]} == set(ACTORS)
    for actor in final["actors"]:
        assert actor["missing"] == 0 and actor["frames_bad"] == {} and actor["restarts"] == 0, actor
        assert actor["transitions"] == final["senders"][actor["id"]]["received"] + actor["unprocessed_at_stop"], actor
        assert actor["policy_version"] >= 1, actor
        assert actor["policy_lag"] is not None and actor["policy_lag"] >= 0, actor
    live = loopback_run["live_status"]
    assert live, "no status with both actors reporting arrived while the learner ran"
    assert live["actors_alive"] == 2
    assert (loopback_run["run_dir"] / "latest.pt").exists()


STATUS_FIELDS = ("env_steps", "steps", "updates", "updates_per_s", "env_steps_per_s", "replay", "actors_alive", "actors",
                 "missing_transitions", "bad_frames", "rejected_rows", "recent_success_rate", "version", "host", "pid")
ACTOR_FIELDS = ("id", "alive", "host", "pid", "last_heartbeat", "heartbeat_age_s", "env_steps_per_s", "policy_lag",
                "policy_version", "transitions", "dropped", "missing", "frames_bad")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_status_while_running(loopback_run) -> None:
    cli = loopback_run["cli"]
    assert cli.returncode == 0, cli.stderr
    for status in (loopback_run["live_status"], json.loads(cli.stdout)):
        assert status, "no status"
        missing = [f for f in STATUS_FIELDS if f not in status]
        assert not missing, f"status lacks {missing}"
        assert status["updates"] > 0 and status["env_steps"] > 0 and status["updates_per_s"] > 0
        assert status["env_steps_per_s"] > 0
        assert 0 < status["replay"]["fill"] <= 1 and status["replay"]["size"] > 0
        assert status["actors_alive"] == 2
        assert [a["id"] for a in status["actors"]] == list(ACTORS)
        for actor in status["actors"]:
            missing = [f for f in ACTOR_FIELDS if f not in actor]
            assert not missing, f"{actor['id']} lacks {missing}"
            assert actor["alive"] and actor["pid"] > 0 and actor["host"]
            assert actor["heartbeat_age_s"] is not None and actor["heartbeat_age_s"] < 30
            assert actor["env_steps_per_s"] > 0
            assert actor["policy_lag"] is not None and actor["policy_lag"] >= 0
        assert status["pid"] != os.getpid()
    (loopback_run["run_dir"] / "live_status.json").write_text(json.dumps(loopback_run["live_status"], indent=1))


# ---------------------------------------------------------------- 3: an actor killed under `zenav train`


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_supervisor_restarts_a_killed_actor(tmp_path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    # 10 000 env steps: enough budget left after the new actor-0 is seen for updates to follow it (at 5 000
    # actor-1 alone could spend the rest while actor-0 restarted, and the run ended on the status that showed it)
    proc = zenav("train", "--config", str(write_config(tmp_path)), "--run", "sysfault", "--actors", "2", "--steps", "10000",
                 "--listen", endpoint, "--run-dir", str(run_dir), "--no-progress")
    tree = ProcessTree(proc.pid)
    probe = StatusProbe(endpoint, "sysfault")
    try:
        def running_with_both() -> dict[str, Any] | None:
            status = probe()
            ok = status and status["updates"] > 0 and all(
                _actor_entry(status, a).get("alive") and _actor_entry(status, a).get("pid") for a in ACTORS)
            return status if ok else None

        before = wait_for(running_with_both, timeout=90)
        assert before, f"the run never had two live actors and updates: {proc.poll()}"
        victim = _actor_entry(before, "actor-0")["pid"]
        os.kill(victim, signal.SIGKILL)
        killed_at = before["updates"]

        def restarted() -> dict[str, Any] | None:
            status = probe()
            actor = _actor_entry(status or {}, "actor-0")
            ok = status and actor.get("alive") and actor.get("pid") not in (None, victim) and status["updates"] > killed_at
            return status if ok else None

        after = wait_for(restarted, timeout=90)
        assert after, "actor-0 did not come back with a new pid while training went on"
        out, err = proc.communicate(timeout=150)
        tree.stop()
        assert proc.returncode == 0, err
    finally:
        probe.close()
        tree.stop()
        kill_tree(proc, tree)
    assert f"run directory: {run_dir}" in out
    final = read_json(run_dir / "final_status.json")
    assert final["actor_restarts"] == {"actor-0": 1}
    assert final["stop_reason"].startswith("max_env_steps") and final["updates"] > after["updates"] >= killed_at
    assert final["missing_transitions"] == 0 and final["bad_frames"] == 0
    restarted_actor = _actor_entry(final, "actor-0")
    assert restarted_actor["restarts"] >= 1 and restarted_actor["pid"] != victim  # sequence numbers began again
    assert restarted_actor["credit_resets"] == 1  # the new process's credits count its own transitions only
    assert _actor_entry(final, "actor-1")["credit_resets"] == 0
    log = (run_dir / "logs" / "learner.log").read_text()
    assert log.count("actor actor-0 joined run sysfault") == 2, log
    assert "actor actor-0 left run sysfault" in log, log
    assert log.index("actor actor-0 left run sysfault") < log.rindex("actor actor-0 joined run sysfault")
    assert tree.survivors() == []


# ---------------------------------------------------------------- 4: resume, with an actor that waited


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_learner_resume_and_a_waiting_actor(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    config = str(write_config(tmp_path))
    common = ("--listen", endpoint, "--config", config, "--run", "sysresume")
    first = zenav("learner", *common, "--steps", "1200", "--run-dir", str(run_dir))
    actor = zenav("actor", "--connect", endpoint, "--run", "sysresume", "--id", "actor-w", "--envs", "4", "--wait", "120")
    second = None
    try:
        _, err = first.communicate(timeout=120)
        assert first.returncode == 0, err
        done = read_json(run_dir / "final_status.json")
        assert done["updates"] > 0 and done["env_steps"] >= 1200
        assert actor.poll() is None, "the actor exited when its learner stopped"
        time.sleep(1.0)  # the actor is now waiting for credits from a learner that is gone
        target = done["env_steps"] + 1200
        second = zenav("learner", "--resume", str(run_dir), "--listen", endpoint, "--steps", str(target))
        _, err = second.communicate(timeout=120)
        assert second.returncode == 0, err
        resumed = read_json(run_dir / "final_status.json")
        actor.send_signal(signal.SIGTERM)
        _, actor_err = actor.communicate(timeout=30)
        assert actor.returncode == 0, actor_err
    finally:
        for proc in (first, actor, second):
            if proc is not None:
                kill_tree(proc)
    assert "resumed" in (run_dir / "logs" / "learner.log").read_text()
    assert resumed["env_steps"] >= target and resumed["stop_reason"].startswith("max_env_steps")
    assert resumed["updates"] > done["updates"]  # counters continue from the checkpoint
    assert resumed["version"] > done["version"]
    sender = resumed["senders"]["actor-w"]
    assert sender["received"] >= done["senders"]["actor-w"]["received"] + 1200  # the waiting actor's rows arrived
    assert sender["received"] == sender["inserted"] + sender["dropped"]
    actor_now = _actor_entry(resumed, "actor-w")
    assert actor_now["transitions"] > 0 and actor_now["missing"] == 0 and resumed["bad_frames"] == 0


# ---------------------------------------------------------------- an actor stops on SIGTERM even while waiting


@pytest.mark.timeout(60)
def test_actor_waiting_for_a_learner_stops_on_sigterm() -> None:
    actor = zenav("actor", "--connect", f"tcp/127.0.0.1:{free_port()}", "--run", "syswait", "--wait", "600")
    try:
        time.sleep(4.0)  # imports done, session open, asking for weights
        assert actor.poll() is None
        actor.send_signal(signal.SIGTERM)
        started = time.monotonic()
        _, err = actor.communicate(timeout=20)
        assert time.monotonic() - started < 10
        assert actor.returncode == 0, err
    finally:
        kill_tree(actor)


# ---------------------------------------------------------------- 6: `zenav train --two-core` as a user runs it


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_train_two_core_end_to_end(tmp_path) -> None:
    run_dir = tmp_path / "run"
    proc = zenav("train", "--two-core", "--steps", "1500", "--run", "sys2core", "--listen", f"tcp/127.0.0.1:{free_port()}",
                 "--run-dir", str(run_dir), "--eval-every", "0")
    tree = ProcessTree(proc.pid)
    try:
        out, err = proc.communicate(timeout=200)
    finally:
        tree.stop()
        kill_tree(proc, tree)
    assert proc.returncode == 0, err
    assert f"run directory: {run_dir}" in out
    assert (run_dir / "latest.pt").stat().st_size > 0
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert lines and "learner/updates" in json.loads(lines[-1])
    assert list(run_dir.glob("events.out.tfevents.*"))
    final = read_json(run_dir / "final_status.json")
    assert final["env_steps"] >= 1500 and final["updates"] > 0 and final["learner_exitcode"] == 0
    assert final["interrupted"] is False and final["stop_reason"].startswith("max_env_steps")
    assert final["missing_transitions"] == 0
    assert len(tree.seen) >= 2  # the learner and the actor ran as processes of their own
    assert tree.survivors() == []


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_ctrl_c_stops_zenav_train_cleanly(tmp_path) -> None:
    """SIGINT to the whole process group, as a terminal's Ctrl-C: a final checkpoint, no traceback, nothing left."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    proc = zenav("train", "--config", str(write_config(tmp_path)), "--two-core", "--minutes", "10", "--run", "sysint",
                 "--listen", endpoint, "--run-dir", str(run_dir), "--no-progress")
    tree = ProcessTree(proc.pid)
    probe = StatusProbe(endpoint, "sysint")
    try:
        running = wait_for(lambda: (probe() or {}).get("updates", 0) > 0, timeout=90)
        assert running, "training never started"
        tree.record()
        os.killpg(proc.pid, signal.SIGINT)
        started = time.monotonic()
        out, err = proc.communicate(timeout=90)
        stopped_in = time.monotonic() - started
    finally:
        probe.close()
        tree.stop()
        kill_tree(proc, tree)
    assert proc.returncode == 130, err  # 128 + SIGINT, after a clean stop
    assert "Traceback" not in err, err
    assert stopped_in < 60
    final = read_json(run_dir / "final_status.json")
    assert final["interrupted"] is True and final["stop_reason"] == "stop requested"
    assert final["updates"] > 0 and (run_dir / "latest.pt").exists()
    assert "interrupted" in out
    assert tree.survivors() == []


# ---------------------------------------------------------------- supervision: a killed learner, a crash-looping actor


def test_restart_policy_backs_off_and_calls_a_crash_loop() -> None:
    from zenav.deploy.roles.supervisor import RestartPolicy, _Child

    child = _Child("actor-0", Path("/nonexistent.log"), lambda restarts: None)
    policy = RestartPolicy(max_restarts=3, window_s=60.0, backoff_s=0.5, max_backoff_s=1.5)
    delays = []
    for now in (0.0, 1.0, 2.0):
        assert child.schedule_restart(policy, now)
        delays.append(child.restart_at - now)
        assert not child.due(now) and child.due(child.restart_at)
        child.restart_at = None
    assert delays == [0.5, 1.0, 1.5]  # doubling, capped
    assert not child.schedule_restart(policy, 3.0)  # the fourth exit within a minute: crash-looping
    assert child.restarts == 3 and child.restart_at is None  # the refused one is no restart
    spaced = _Child("actor-1", Path("/nonexistent.log"), lambda restarts: None)
    assert all(spaced.schedule_restart(policy, 100.0 * k) for k in range(10))  # exits far apart never are


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_killed_learner_is_restarted_from_its_checkpoint_and_the_run_ends_at_its_budget(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    config = write_config(tmp_path)
    config.write_text(config.read_text().replace("checkpoint_every_s = 0.0", "checkpoint_every_s = 2.0"))
    proc = zenav("train", "--config", str(config), "--two-core", "--run", "syskill", "--steps", "6000",
                 "--listen", endpoint, "--run-dir", str(run_dir), "--no-progress")
    tree = ProcessTree(proc.pid)
    probe = StatusProbe(endpoint, "syskill")
    try:
        before = wait_for(lambda: (s := probe()) and s["updates"] > 50 and (run_dir / "latest.pt").exists() and s, timeout=120)
        assert before, f"training never got going: {proc.poll()}"
        killed_at = time.monotonic()
        os.kill(before["pid"], signal.SIGKILL)
        back = wait_for(lambda: (s := probe()) and s["pid"] != before["pid"] and s["updates"] > 0 and s, timeout=120)
        assert back, "no learner came back"
        recovered_in = time.monotonic() - killed_at
        out, err = proc.communicate(timeout=200)
    finally:
        probe.close()
        tree.stop()
        kill_tree(proc, tree)
    assert proc.returncode == 0, err
    final = read_json(run_dir / "final_status.json")
    assert final["learner_restarts"] == 1 and final["failure"] is None
    assert final["stop_reason"] == "max_env_steps" and final["env_steps"] >= 6000
    assert back["env_steps"] > 0  # resumed from the checkpoint, not from zero
    assert recovered_in < 60, recovered_in
    log = (run_dir / "logs" / "learner.log").read_text()
    assert "resumed" in log
    assert tree.survivors() == []


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_crash_looping_actor_fails_the_run_with_its_error(tmp_path) -> None:
    from zenav.common.maps_data import __file__ as maps_init

    world = tmp_path / "vanishing.yaml"  # valid when the run's settings are checked, gone when the actors load it
    world.write_text((Path(maps_init).parent / "empty.yaml").read_text())
    config = write_config(tmp_path)
    # two restarts within a minute are allowed, the third exit fails the run (five, 0.5-8 s apart, by default)
    config.write_text(config.read_text().replace('[run]\n', f'[run]\nmap = "{world}"\nmax_restarts = 2\n'))
    run_dir = tmp_path / "run"
    proc = zenav("train", "--config", str(config), "--two-core", "--run", "sysloop2", "--minutes", "10",
                 "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(run_dir), "--no-progress")
    tree = ProcessTree(proc.pid)
    try:
        assert wait_for(lambda: (run_dir / "config.json").exists(), timeout=60)  # written before any child starts
        world.unlink()
        out, err = proc.communicate(timeout=200)
    finally:
        tree.stop()
        kill_tree(proc, tree)
    assert proc.returncode == 1, (out, err)
    final = read_json(run_dir / "final_status.json")
    assert "actor-0 crash-looped" in final["failure"] and "vanishing.yaml" in final["failure"], final["failure"]
    assert "the run failed: actor-0 crash-looped" in out
    actor_log = (run_dir / "logs" / "actor-0.log").read_text()
    assert actor_log.count("actor-0: waiting for a learner") == 3, actor_log  # the first start and max_restarts more
    assert final["actor_restarts"] == {"actor-0": 2}, final["actor_restarts"]
    assert tree.survivors() == []

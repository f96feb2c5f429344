"""Multi-host system test: `zenav learner` in one network namespace, two `zenav actor`s in another.

The namespaces are joined by a veth pair with 10.x.y.z/24 addresses; everything the actors send
crosses that link. Needs root and iproute2 (skipped otherwise). The namespaces, and with them the
veth pair, are always deleted, and every process is stopped, even when the test fails.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator

import pytest

from netns_helpers import two_hosts as netns_two_hosts

from system_helpers import REPO, ZENAV, kill_tree, read_json, write_config

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(240)]

RUN = "sysnetns"
ACTORS = ("actor-b0", "actor-b1")
STEPS = 1600


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str]]:
    """(learner namespace, actor namespace, learner address), torn down afterwards."""
    with netns_two_hosts("s", 214) as hosts:
        yield hosts


def _zenav_in(ns: str, *args: str) -> subprocess.Popen:
    # `ip netns exec` execs the command, so the Popen's pid is zenav's own
    return subprocess.Popen(["ip", "netns", "exec", ns, ZENAV, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_learner_and_two_actors_across_namespaces(two_hosts, tmp_path) -> None:
    learner_ns, actor_ns, address = two_hosts
    endpoint = f"tcp/{address}:7447"
    run_dir = tmp_path / "run"
    learner = _zenav_in(learner_ns, "learner", "--listen", endpoint, "--config", str(write_config(tmp_path)), "--run", RUN,
                        "--steps", str(STEPS), "--run-dir", str(run_dir))
    actors = [_zenav_in(actor_ns, "actor", "--connect", endpoint, "--run", RUN, "--id", actor_id, "--envs", "4",
                        "--seed", str(i), "--wait", "60") for i, actor_id in enumerate(ACTORS)]
    try:
        _, err = learner.communicate(timeout=180)
        assert learner.returncode == 0, err
        for proc in actors:  # remote actors outlive the run (they wait for a learner); SIGTERM ends them cleanly
            assert proc.poll() is None, proc.communicate()[1]
            proc.send_signal(signal.SIGTERM)
        for proc, actor_id in zip(actors, ACTORS):
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, f"{actor_id}: {err}"
    finally:
        for proc in (learner, *actors):
            kill_tree(proc)
    final = read_json(run_dir / "final_status.json")
    assert final["stop_reason"].startswith("max_env_steps") and final["env_steps"] >= STEPS
    assert final["updates"] > 0 and final["version"] > 1
    assert final["missing_transitions"] == 0 and final["bad_frames"] == 0
    assert set(final["senders"]) == set(ACTORS)
    for actor_id, sender in final["senders"].items():
        assert sender["received"] > 0 and sender["received"] == sender["inserted"] + sender["dropped"], actor_id
    for actor in final["actors"]:
        assert actor["missing"] == 0 and actor["frames_bad"] == {} and actor["transitions"] > 0, actor

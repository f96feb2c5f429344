"""Multi-host system test: `zenav learner` in one network namespace, two `zenav actor`s in another.

The namespaces are joined by a veth pair with 10.x.y.z/24 addresses; everything the actors send
crosses that link. Needs root and iproute2 (skipped otherwise). The namespaces, and with them the
veth pair, are always deleted, and every process is stopped, even when the test fails.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from collections.abc import Iterator

import pytest

from system_helpers import REPO, ZENAV, kill_tree, read_json, write_config

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(240)]

RUN = "sysnetns"
ACTORS = ("actor-b0", "actor-b1")
STEPS = 1600


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str]]:
    """(learner namespace, actor namespace, learner address), torn down afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2's `ip` is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"{os.getpid() % 100000}"
    learner_ns, actor_ns = f"zenav-sl{tag}", f"zenav-sa{tag}"
    subnet = f"10.214.{os.getpid() % 250}"
    created: list[str] = []
    try:
        for ns in (learner_ns, actor_ns):
            try:
                _ip("netns", "add", ns)
            except subprocess.CalledProcessError as err:
                pytest.skip(f"cannot create network namespaces here: {err.stderr.decode().strip()}")
            created.append(ns)
        _ip("link", "add", f"zs-l{tag}", "netns", learner_ns, "type", "veth", "peer", "name", f"zs-a{tag}", "netns", actor_ns)
        for ns, dev, host in ((learner_ns, f"zs-l{tag}", 1), (actor_ns, f"zs-a{tag}", 2)):
            _ip("-n", ns, "addr", "add", f"{subnet}.{host}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield learner_ns, actor_ns, f"{subnet}.1"
    finally:
        for ns in created:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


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

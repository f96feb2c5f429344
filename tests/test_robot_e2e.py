"""End to end: `zenav sim-robot` and `zenav drive` as two processes over Zenoh (loopback, explicit endpoints,
no multicast) drive the committed exported policy to the `sparse` map's goals, and succeed as often as
`zenav eval` of the same policy did on the same start and goals (tests/data/robot_policy/eval-sparse.json)."""

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

POLICY = Path(__file__).parent / "data" / "robot_policy"
REPO = Path(__file__).resolve().parents[1]
EVAL = json.loads((POLICY / "eval-sparse.json").read_text())


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def run_pair(tmp_path: Path, goals: int, sim_flags: list[str], drive_flags: list[str], timeout: float,
             stop: signal.Signals = signal.SIGINT):
    """sim-robot (listening) and drive (connecting) until sim-robot has run its episodes; `stop` ends drive."""
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    endpoint = f"tcp/127.0.0.1:{port}"
    sim = subprocess.Popen([sys.executable, "-m", "zenav", "sim-robot", "--map", "sparse", "--goals", str(goals),
                            "--listen", endpoint, "--out", str(tmp_path), "--wait", "60", *sim_flags],
                           cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    drive = subprocess.Popen([sys.executable, "-m", "zenav", "drive", "--policy", str(POLICY), "--connect", endpoint,
                              *drive_flags], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sim_out = sim.communicate(timeout=timeout)[0]
        drive.send_signal(stop)
        drive_out = drive.communicate(timeout=30)[0]
    finally:
        for proc in (sim, drive):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert sim.returncode == 0, sim_out
    assert drive.returncode == 130, drive_out
    episodes = json.loads((tmp_path / "episodes.json").read_text())
    return episodes, sim_out, drive_out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sim_robot_and_drive_reach_the_goals_as_eval_does(tmp_path):
    """All 64 goals, rmw_zenoh wire format; lockstep: each step still waits for the driver's answer (at most one
    0.05 s period at 2x real time), only the idle rest of the period is skipped."""
    episodes, sim_out, drive_out = run_pair(tmp_path, 64, ["--speed", "2", "--lockstep"], [], timeout=240)
    assert len(episodes) == 64
    eval_outcomes = [e["outcome"] for e in EVAL["outcomes"]]
    outcomes = [e["outcome"] for e in episodes]
    assert [e["goal"] for e in episodes] == [e["goal"] for e in EVAL["outcomes"]]  # the same goals
    e2e_successes, eval_successes = outcomes.count("success"), eval_outcomes.count("success")
    steps, commands = sum(e["steps"] for e in episodes), sum(e["commands"] for e in episodes)
    print(f"sim-robot + drive: {e2e_successes}/64 successes; zenav eval: {eval_successes}/64; {commands} commands for {steps} steps")
    # the driver answered (almost) every scan within its period (a loaded machine may miss a few)
    assert commands >= 0.95 * steps
    # the same policy on the same goals, but each step waits for the driver's answer for one period only, so a
    # late answer replays the last command and that episode may end otherwise: this machine gave 52 to 60
    # successes against eval's 58 (one run in the full suite at 52), so the check allows 8 either way
    assert abs(e2e_successes - eval_successes) <= 8, (outcomes, eval_outcomes)
    assert e2e_successes >= 48  # the policy drives (90.6% in eval), not just agrees with a failing eval
    assert "goal" in drive_out and "reached" in drive_out


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_real_time_on_zenoh_bridge_keys(tmp_path):
    """Three goals in real time (4x), zenoh-bridge-ros2dds' plain keys: the timing of a free-running loop;
    SIGTERM stops the driver with a zero Twist."""
    episodes, _, drive_out = run_pair(tmp_path, 3, ["--speed", "4", "--wire", "bridge"], ["--wire", "bridge"],
                                      timeout=150, stop=signal.SIGTERM)
    assert "STOP (zero Twist on /cmd_vel): SIGTERM received" in drive_out
    assert [e["outcome"] for e in episodes] == [e["outcome"] for e in EVAL["outcomes"][:3]] == ["success"] * 3

"""Shared pieces of the system tests (tests/test_system*.py): ports, configs, processes, waiting."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
ZENAV = str(Path(sys.executable).with_name("zenav"))
"""The installed `zenav` command of this interpreter's venv."""

SMALL_TOML = """\
[run]
profile = "small"
eval_every_steps = 0
envs_per_actor = 4
restart_backoff_s = 0.05  # a dead child comes back after 0.05, 0.1, 0.2... s (0.5, 1, 2... by default)

[algo]
threads = 1
bf16 = false
split_update = false  # SAC's sequential update: one learner process, no policy process to start and stop
compile = false  # nor the compiler's imports (tests/test_split.py and test_train_two_core_end_to_end run the defaults)

[learner]
min_replay_size = 256
samples_per_insert = 32.0  # one update per 4 transitions (batch 128): a few hundred updates in seconds
samples_per_insert_tolerance = 200.0  # actors at most ~200 transitions ahead, so a step budget buys updates even under load
weights_every = 10
log_every_s = 1.0
checkpoint_every_s = 0.0
"""
"""A tiny budget for system tests: small networks, short warm-up, no greedy evaluation, the sequential update."""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def write_config(directory: Path) -> Path:
    path = directory / "small.toml"
    path.write_text(SMALL_TOML)
    return path


def wait_for(predicate: Callable[[], Any], timeout: float, interval: float = 0.2) -> Any:
    """The first truthy value of predicate() within timeout seconds, else the last (falsy) one."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(interval)


def read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


# ---------------------------------------------------------------- processes, via /proc


def _stat(pid: int) -> list[str] | None:
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return raw[raw.rindex(")") + 2:].split()  # fields from 3 (state) on; the name may hold spaces


def process_identity(pid: int) -> tuple[int, str] | None:
    """(pid, start time) while pid is a live (non-zombie) process, else None."""
    fields = _stat(pid)
    if fields is None or fields[0] in ("Z", "X"):
        return None
    return pid, fields[19]  # field 22: start time, so a reused pid is not mistaken for ours


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat(int(entry.name))
            if fields is not None and int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def descendants(pid: int) -> set[int]:
    found: set[int] = set()
    todo = [pid]
    while todo:
        for child in children(todo.pop()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


class ProcessTree:
    """Records every descendant a process ever had (polled on a thread) to check none outlives it."""

    def __init__(self, pid: int, interval: float = 0.25) -> None:
        self.pid = pid
        self.seen: set[tuple[int, str]] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(interval,), daemon=True)
        self._thread.start()

    def _poll(self, interval: float) -> None:
        while not self._stop.is_set():
            self.record()
            self._stop.wait(interval)

    def record(self) -> None:
        for pid in descendants(self.pid):
            identity = process_identity(pid)
            if identity is not None:
                self.seen.add(identity)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def survivors(self, grace: float = 5.0) -> list[str]:
        """Descendants still alive after `grace` seconds, as 'pid cmdline'."""
        def alive() -> list[tuple[int, str]]:
            return [ident for ident in self.seen if process_identity(ident[0]) == ident]
        wait_for(lambda: not alive(), grace)
        return [f"{pid} {_cmdline(pid)}" for pid, _ in alive()]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
    except OSError:
        return "?"


def zenav(*args: str, **popen: Any) -> subprocess.Popen:
    """`zenav ARGS...` in its own session (process group), output captured as text."""
    return subprocess.Popen([ZENAV, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **popen)


def kill_tree(proc: subprocess.Popen, tree: ProcessTree | None = None) -> None:
    """Last-resort cleanup after a failed test: SIGKILL the process group and every recorded descendant."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(10)
    for pid, start in (tree.seen if tree else set()):
        if process_identity(pid) == (pid, start):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

"""`zenav train`: one learner and N actors as separate processes on this machine, supervised.

The learner listens on loopback; actors connect to it. Nothing is shared between the processes
but the network and signals, so no child can die holding a lock another one waits on:

- the supervisor watches every child; a dead actor is restarted, a dead learner is restarted
  from its last checkpoint (the actors wait for it and keep their data); a child that dies
  `RestartPolicy.max_restarts` times within `window_s` seconds (with a growing backoff between
  starts) fails the run with its last logged error and a non-zero exit;
- the learner ends its own run at the budget (exit 0); the supervisor then stops the actors;
- Ctrl-C or SIGTERM: the learner is told first (SIGTERM: a final checkpoint and status), then the
  actors; whatever does not stop in its grace time is killed. No process is left behind, and the
  run directory is printed.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_for_exits
from pathlib import Path
from typing import Any

from zenav.common.fastexit import exit_process
from zenav.deploy.roles.build import actor_config
from zenav.deploy.roles.processes import ActorProcessConfig, LearnerProcessConfig, ZenohEndpoints, actor_main, learner_main
from zenav.deploy.roles.progress import TrainProgress
from zenav.deploy.roles.results import RunResult, read_final_status, write_final_status
from zenav.deploy.runconfig import RunConfig, default_run_dir
from zenav.common.types import StopReason

log = logging.getLogger("zenav.launch")

SPAWN = mp.get_context("spawn")  # Zenoh's rule: never fork a process that may hold a session
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
LEARNER_GRACE_S = 150.0
"""How long the learner may take, once told to stop, for its final checkpoint, evaluation and status."""
ACTOR_GRACE_S = 10.0
"""How long an actor may take to stop once told to (then SIGKILL)."""


@contextmanager
def _children_ignore_sigint() -> Iterator[None]:
    """Children started inside inherit SIGINT ignored, so Ctrl-C at the terminal (which signals the
    whole process group) cannot kill one half-started with a KeyboardInterrupt; the supervisor
    owns Ctrl-C and stops them through the stop event. Each process's own handler still sets its
    stop event once installed."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def two_core_settings(cfg: RunConfig) -> RunConfig:
    """The local two-core mode: one learner + one actor, one torch thread each (unless --threads says), the small profile."""
    return dataclasses.replace(
        cfg, actors=1, profile="small", two_core=True,
        algo_overrides={**cfg.algo_overrides, "threads": cfg.algo_overrides.get("threads") or 1},
    )


def _exit(code: int) -> None:
    """Leave a child with `code`. Its main has stopped and cleaned up, so a stop signal that arrives now (the
    supervisor's SIGTERM racing a Ctrl-C the child already obeyed) is ignored: during interpreter shutdown Python
    restores the default handlers, and the signal would otherwise turn a clean exit into death by SIGTERM. The
    exit skips the module teardown (`common/fastexit.py`: about a second in a learner, which has imported torch)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    exit_process(code)


def _learner_process(pcfg: LearnerProcessConfig) -> None:
    """learner_main in a child process, its return value as the exit code (the supervisor reads it)."""
    _exit(learner_main(pcfg))


def _actor_process(pcfg: ActorProcessConfig) -> None:
    _exit(actor_main(pcfg))


@dataclass
class RestartPolicy:
    max_restarts: int = RunConfig.max_restarts
    """Restarts of one child within `window_s` that mean it is crash-looping (the run fails); `[run] max_restarts`."""
    window_s: float = 60.0
    backoff_s: float = RunConfig.restart_backoff_s
    """Wait before the first restart; doubled for each further restart inside the window."""
    max_backoff_s: float = 10.0


def _last_error(log_file: Path) -> str:
    """The last ERROR line (or last line) of a child's log: why it died, for the run's failure message."""
    try:
        lines = [line for line in log_file.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    errors = [line for line in lines if " ERROR " in line or line.startswith(("Traceback", "zenav"))]
    return (errors or lines or ["empty log"])[-1][-300:]


class _Child:
    """One supervised role: its process, its recent start times and its log."""

    def __init__(self, name: str, log_file: Path, start: Callable[[int], Any]) -> None:
        self.name = name
        self.log_file = log_file
        self._start = start
        self.proc: Any = None
        self.restarts = 0
        self.recent: deque[float] = deque()
        self.restart_at: float | None = None

    def start(self) -> None:
        with _children_ignore_sigint():
            self.proc = self._start(self.restarts)

    def exited(self) -> bool:
        return self.proc is not None and not self.proc.is_alive() and self.restart_at is None

    def schedule_restart(self, policy: RestartPolicy, now: float) -> bool:
        """Plan the next start after a backoff; False when it is crash-looping (`restarts` counts only the restarts granted)."""
        self.recent.append(now)
        while self.recent and now - self.recent[0] > policy.window_s:
            self.recent.popleft()
        if len(self.recent) > policy.max_restarts:
            return False
        self.restarts += 1
        self.restart_at = now + min(policy.max_backoff_s, policy.backoff_s * 2 ** (len(self.recent) - 1))
        return True

    def due(self, now: float) -> bool:
        return self.restart_at is not None and now >= self.restart_at


class Supervisor:
    def __init__(self, cfg: RunConfig, run_dir: Path, zenoh_config: str | None = None, progress: bool | None = None,
                 policy: RestartPolicy | None = None) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.zenoh_config = zenoh_config
        self.progress = progress
        self.policy = policy or RestartPolicy(max_restarts=cfg.max_restarts, backoff_s=cfg.restart_backoff_s)
        self.interrupted = False
        """A signal (Ctrl-C, SIGTERM) stopped the run, not the end of the budget."""
        self.failure: str | None = None
        """Why the run failed (a crash-looping child), None while it has not."""
        self.learner: _Child | None = None
        self.actors: dict[str, _Child] = {}
        self.events: list[str] = []
        self._t0 = time.monotonic()

    def _learner_config(self) -> RunConfig:
        cfg = self.cfg
        if not cfg.algo_overrides.get("threads"):
            # the cores the local actors do not use: torch's spinning OpenMP threads slow down 2-3x
            # when oversubscribed (measured: SAC paper profile 25 vs ~50 updates/s beside one actor)
            policy_process = 1 if cfg.algo_overrides.get("split_update") else 0  # SAC's split update: its own core
            threads = max(1, (os.cpu_count() or 1) - cfg.resolved_actors() - policy_process)
            cfg = dataclasses.replace(cfg, algo_overrides={**cfg.algo_overrides, "threads": threads})
        _, max_seconds = cfg.budget()
        if max_seconds is not None:  # a restarted learner gets what is left of the run's time, not all of it again
            cfg = dataclasses.replace(cfg, minutes=max(5.0, max_seconds - (time.monotonic() - self._t0)) / 60.0)
        return cfg

    def _spawn_learner(self, restarts: int) -> Any:
        pcfg = LearnerProcessConfig(self._learner_config().to_dict(), str(self.run_dir),
                                    ZenohEndpoints(listen=[self.cfg.listen], config_file=self.zenoh_config),
                                    console_level=logging.WARNING)
        proc = SPAWN.Process(target=_learner_process, name="zenav-learner", args=(pcfg,))
        proc.start()
        return proc

    def _spawn_actor(self, index: int, restarts: int) -> Any:
        actor_id = f"actor-{index}"
        pcfg = ActorProcessConfig(
            run=self.cfg.name, actor=actor_config(self.cfg, actor_id, self.cfg.seed + 1000 * (index + 1) + 100_000 * restarts),
            zenoh=ZenohEndpoints(connect=[self.cfg.listen], config_file=self.zenoh_config), threads=1,
            log_file=str(self.run_dir / "logs" / f"{actor_id}.log"), console_level=logging.WARNING)
        proc = SPAWN.Process(target=_actor_process, name=f"zenav-{actor_id}", args=(pcfg,))
        proc.start()
        return proc

    def _note(self, message: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {message}")
        log.warning(message)

    def _check(self, child: _Child, now: float, what: str) -> None:
        """A child that exited: restart it after its backoff, or fail the run if it is crash-looping."""
        code = child.proc.exitcode
        if not child.schedule_restart(self.policy, now):
            self.failure = (f"{child.name} crash-looped: {len(child.recent)} exits within {self.policy.window_s:.0f} s "
                            f"(last exit code {code}); last error: {_last_error(child.log_file)}")
            self._note(self.failure)
            return
        self._note(f"{child.name} exited with code {code}; restarting it {what} (restart {child.restarts})")

    def run(self) -> RunResult:
        import zenoh

        from zenav.deploy.transport.status import query_status
        from zenav.deploy.transport.zenoh import make_config

        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.cfg.write(self.run_dir)
        max_steps, max_seconds = self.cfg.budget()
        previous = {sig: signal.signal(sig, self._on_signal) for sig in STOP_SIGNALS}
        status: dict[str, Any] = {}
        self._t0 = time.monotonic()
        logs = self.run_dir / "logs"
        try:
            self.learner = _Child("learner", logs / "learner.log", self._spawn_learner)
            self.learner.start()
            for i in range(self.cfg.resolved_actors()):
                child = _Child(f"actor-{i}", logs / f"actor-{i}.log", lambda restarts, i=i: self._spawn_actor(i, restarts))
                child.start()
                self.actors[child.name] = child
            # the supervisor's own session, a client of the learner, only asks for status
            with zenoh.open(make_config(None, [], [self.cfg.listen], self.zenoh_config)) as session, \
                    TrainProgress(max_steps, max_seconds, enabled=self.progress) as bar:
                while not self.interrupted and self.failure is None:
                    now = time.monotonic()
                    if self.learner.exited():
                        if self.learner.proc.exitcode == 0:
                            break  # the learner ended the run at its budget
                        self._check(self.learner, now, "from its last checkpoint")
                    for child in [self.learner, *self.actors.values()]:
                        if child is not self.learner and child.exited():
                            self._check(child, now, "")
                        if self.failure is None and child.due(now):
                            child.restart_at = None
                            child.start()
                    if self.learner.proc.is_alive():
                        got = query_status(session, self.cfg.name, timeout=1.0)
                        if got:
                            status = got
                            bar.update(status)
                    # half a second, or less: a child's exit (its process sentinel) ends the wait at once
                    alive = [c.proc.sentinel for c in (self.learner, *self.actors.values())
                             if c.proc is not None and c.proc.is_alive()]
                    if alive:
                        wait_for_exits(alive, timeout=0.5)
                    else:
                        time.sleep(0.5)
        finally:
            self._shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        final = read_final_status(self.run_dir) or status
        exitcode = self.learner.proc.exitcode if self.learner and self.learner.proc else None
        if exitcode not in (None, 0) and final.get("stop_reason") in (None, StopReason.STOP_REQUESTED.value):
            final["stop_reason"] = StopReason.FAILED.value  # died without saying why: its log does
        final.update(run_dir=str(self.run_dir), wall_s=time.monotonic() - self._t0, interrupted=self.interrupted,
                     learner_exitcode=exitcode, failure=self.failure,
                     learner_restarts=self.learner.restarts if self.learner else 0,
                     actor_restarts={name: c.restarts for name, c in self.actors.items() if c.restarts},
                     supervisor_events=self.events)
        write_final_status(self.run_dir, final)
        return RunResult.from_status(final)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if not self.interrupted:
            log.warning("%s: stopping the run (final checkpoint first)", signal.Signals(signum).name)
        self.interrupted = True

    def _shutdown(self) -> None:
        """Every child ends: the learner first (SIGTERM: it writes the final checkpoint and status), then
        the actors (SIGTERM); what is still alive after its grace time is killed. None is left behind."""
        learner = self.learner.proc if self.learner else None
        if learner is not None and learner.is_alive():
            learner.terminate()
            learner.join(timeout=LEARNER_GRACE_S)
        actors = [c.proc for c in self.actors.values() if c.proc is not None]
        for proc in actors:
            if proc.is_alive():
                proc.terminate()
        deadline = time.monotonic() + ACTOR_GRACE_S
        for proc in [learner, *actors]:
            if proc is not None:
                proc.join(timeout=max(0.1, deadline - time.monotonic()))
        for proc in [learner, *actors]:
            if proc is not None and proc.is_alive():
                proc.kill()
                proc.join(timeout=5)


def train_distributed(cfg: RunConfig, zenoh_config: str | None = None, progress: bool | None = None) -> RunResult:
    if cfg.two_core:
        cfg = two_core_settings(cfg)
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    return Supervisor(cfg, run_dir, zenoh_config, progress).run()

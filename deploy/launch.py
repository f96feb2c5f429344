"""`zenav train`: one learner and N actors as separate processes on this machine, supervised.

The learner listens on loopback; actors connect to it. The supervisor restarts an actor that
dies (with a log line), stops the run cleanly if the learner dies, shows one progress display
fed by the learner's status queryable, and on Ctrl-C or the end of the budget stops everything,
leaves no process behind, and prints where the run directory is.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing as mp
import signal
import time
from pathlib import Path
from typing import Any

from deploy.progress import TrainProgress
from deploy.runconfig import RunConfig, default_run_dir

log = logging.getLogger("zenav.launch")

SPAWN = mp.get_context("spawn")  # Zenoh's rule: never fork a process that may hold a session


def two_core_settings(cfg: RunConfig) -> RunConfig:
    """The local two-core mode: one learner + one actor, one torch thread each, the small profile."""
    return dataclasses.replace(
        cfg, actors=1, profile="small", two_core=True,
        algo_overrides={**cfg.algo_overrides, "threads": 1},
    )


class Supervisor:
    def __init__(self, cfg: RunConfig, run_dir: Path, zenoh_config: str | None = None, progress: bool | None = None) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.zenoh_config = zenoh_config
        self.progress = progress
        self.stop = SPAWN.Event()
        self.learner: Any = None
        self.actors: dict[str, Any] = {}
        self.restarts: dict[str, int] = {}
        self.events: list[str] = []

    def _start_learner(self) -> None:
        from deploy.processes import learner_main

        self.learner = SPAWN.Process(
            target=learner_main, name="zenav-learner",
            args=(self.cfg.to_dict(), str(self.run_dir), [self.cfg.listen], [], self.zenoh_config),
            kwargs={"stop": self.stop, "console_level": logging.WARNING},
        )
        self.learner.start()

    def _start_actor(self, index: int) -> None:
        from deploy.processes import actor_main

        actor_id = f"actor-{index}"
        restarts = self.restarts.get(actor_id, 0)
        proc = SPAWN.Process(
            target=actor_main, name=f"zenav-{actor_id}",
            args=(actor_id, [self.cfg.listen], self.cfg.name, self.cfg.envs_per_actor,
                  self.cfg.seed + 1000 * (index + 1) + 100_000 * restarts, self.zenoh_config),
            kwargs={"env": dataclasses.asdict(self.cfg.env_config()), "steps_per_publish": self.cfg.steps_per_publish,
                    "threads": 1, "stop": self.stop, "log_file": str(self.run_dir / "logs" / f"{actor_id}.log"),
                    "console_level": logging.WARNING},
        )
        proc.start()
        self.actors[actor_id] = proc

    def _note(self, message: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {message}")
        log.warning(message)

    def run(self) -> dict[str, Any]:
        import zenoh

        from deploy.zenoh_transport import make_config, query_status

        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(json.dumps(self.cfg.to_dict(), indent=1))
        n_actors = self.cfg.resolved_actors()
        max_steps, max_seconds = self.cfg.budget()
        interrupted = False
        previous = signal.signal(signal.SIGINT, lambda *_: self.stop.set())
        status: dict[str, Any] = {}
        t0 = time.monotonic()
        try:
            self._start_learner()
            for i in range(n_actors):
                self._start_actor(i)
            # the supervisor's own session, a client of the learner, only asks for status
            with zenoh.open(make_config("peer", [], [self.cfg.listen], self.zenoh_config)) as session, \
                    TrainProgress(max_steps, max_seconds, enabled=self.progress) as bar:
                while True:
                    if self.stop.is_set():
                        interrupted = True
                        break
                    if not self.learner.is_alive():
                        break
                    for actor_id, proc in list(self.actors.items()):
                        if not proc.is_alive() and not self.stop.is_set():
                            self.restarts[actor_id] = self.restarts.get(actor_id, 0) + 1
                            self._note(f"{actor_id} exited with code {proc.exitcode}; restarting it (restart {self.restarts[actor_id]})")
                            self._start_actor(int(actor_id.split("-")[1]))
                    got = query_status(session, self.cfg.name, timeout=1.0)
                    if got:
                        status = got
                        bar.update(status)
                    time.sleep(0.5)
                if self.learner.is_alive() or interrupted:
                    self.stop.set()
                # the learner writes its final checkpoint and status itself; give it time to
                self.learner.join(timeout=120)
        finally:
            self.stop.set()
            self._shutdown()
            signal.signal(signal.SIGINT, previous)
        final_path = self.run_dir / "final_status.json"
        final = json.loads(final_path.read_text()) if final_path.exists() else status
        final.update(run_dir=str(self.run_dir), wall_s=time.monotonic() - t0, interrupted=interrupted,
                     learner_exitcode=self.learner.exitcode if self.learner else None,
                     actor_restarts=dict(self.restarts), supervisor_events=self.events)
        final_path.write_text(json.dumps(final, indent=1, default=str))
        return final

    def _shutdown(self) -> None:
        """Every child ends: politely (the stop event), then SIGTERM, then SIGKILL. None is left behind."""
        procs = [p for p in [self.learner, *self.actors.values()] if p is not None]
        deadline = time.monotonic() + 30
        for proc in procs:
            proc.join(timeout=max(0.1, deadline - time.monotonic()))
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5)


def train_distributed(cfg: RunConfig, zenoh_config: str | None = None, progress: bool | None = None) -> dict[str, Any]:
    if cfg.two_core:
        cfg = two_core_settings(cfg)
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    return Supervisor(cfg, run_dir, zenoh_config, progress).run()

"""The learning curve: success rate of the greedy policy on the evaluation map, every N env steps.

It uses the same protocol (start and goals for a map) and the same episode loop as `zenav eval`
(zenav.actors.evaluate), so a point on the curve and a final evaluation measure the same thing.

With an `executor` (the learner process passes a one-worker process pool, `eval_process_pool`)
the episodes run in that process, so an evaluation never holds the learner's GIL (64 episodes on
`validation` take ~7 s of one core, which a thread in the learner process took from its
updates). The worker runs at a lower priority (`EVAL_NICE`): where the learner and the actors keep
every core busy (the default `zenav train` on two cores) the evaluation takes the time they leave
rather than a fair share of theirs, so it finishes later in wall clock and training loses less.
A curve point still belongs to the policy and env step count it was asked for.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FuturesTimeout
from concurrent.futures.process import BrokenProcessPool
from collections.abc import Callable
from typing import Any

import numpy as np

from zenav.actors.evaluate import protocol, run_episodes
from zenav.actors.policy import Policy
from zenav.common.maps import load_map
from zenav.common.sim import EnvConfig
from zenav.common.types import WeightsMessage

log = logging.getLogger("zenav.eval")

EVAL_TIMEOUT_S = 600.0
"""An evaluation in the worker process that takes longer than this counts as a hung worker."""
EVAL_NICE = 10
"""How much the evaluation worker lowers its scheduling priority (os.nice; Linux's weight for nice 10
is about a tenth of nice 0's)."""


class GreedyEvaluator:
    """Runs the map's start/goal protocol with the greedy policy and logs `eval/*` metrics."""

    def __init__(self, env_cfg: EnvConfig, eval_map: str, every: int, episodes: int, seed: int,
                 executor: Executor | None = None, on_best: Callable[[WeightsMessage, int, float], None] | None = None,
                 target: float | None = None, on_target: Callable[[int, float], None] | None = None) -> None:
        self.every = every
        self.executor = executor
        """Where the episodes run (None: in the calling thread)."""
        self.on_best = on_best
        """Called with (policy, env steps, success rate) whenever an evaluation is at least as good as every
        earlier one (so among equals the latest): the learner keeps that policy as run_dir/best.pt."""
        self.target = target
        self.on_target = on_target
        """Called with (env steps, success rate) after an evaluation of at least `target` (and after
        `on_best`, so best.pt already holds that policy): the run's `stop_at_success`."""
        self.best: tuple[int, float] | None = None
        """(env steps, success rate) of the best evaluation so far."""
        self.env_cfg = dataclasses.replace(env_cfg, map=eval_map)
        self.map = load_map(eval_map)
        self.start, self.goals, _ = protocol(self.map, episodes, seed, self.env_cfg)
        self.next_at = self.every
        self.last: float | None = None
        self.history: list[tuple[int, float]] = []
        self._lock = threading.Lock()

    def due(self, env_steps: int) -> bool:
        return self.every > 0 and env_steps >= self.next_at

    def run(self, msg: WeightsMessage, env_steps: int, logger: Any | None) -> float:
        self.next_at = env_steps + self.every
        outcomes = None
        if self.executor is not None:
            try:
                future = self.executor.submit(_episodes, msg, self.env_cfg, self.map, self.start, self.goals)
                outcomes, returns = future.result(timeout=EVAL_TIMEOUT_S)
            except (BrokenProcessPool, FuturesTimeout) as err:  # the worker died (a signal, memory) or hangs
                log.warning("evaluation process unavailable (%s); evaluating in the learner process from now on",
                            str(err) or type(err).__name__)
                self.executor.shutdown(wait=False, cancel_futures=True)
                self.executor = None
        if outcomes is None:
            outcomes, returns = _episodes(msg, self.env_cfg, self.map, self.start, self.goals)
        rate = outcomes.count("success") / len(outcomes)
        with self._lock:
            self.last = rate
            self.history.append((env_steps, rate))
            improved = self.best is None or rate >= self.best[1]
            if improved:
                self.best = (env_steps, rate)
        if improved and self.on_best is not None:
            try:
                self.on_best(msg, env_steps, rate)
            except Exception:  # keeping the best policy must never stop the learning curve
                log.exception("could not keep the best policy")
        if self.target is not None and rate >= self.target - 1e-9 and self.on_target is not None:
            self.on_target(env_steps, rate)
        if logger is not None:
            logger.log(env_steps, **{
                "eval/success_rate": rate,
                "eval/collision_rate": outcomes.count("collision") / len(outcomes),
                "eval/return": float(np.mean(returns)),
                "eval/policy_version": msg.version,
            })
        log.info("eval on %s at %d env steps (policy v%d): success %.1f%%", self.map.name, env_steps, msg.version, 100 * rate)
        return rate


def _episodes(msg: WeightsMessage, env_cfg: EnvConfig, nav_map: Any, start: Any, goals: np.ndarray) -> tuple[list[str], list[float]]:
    """The outcomes and returns of the protocol's episodes (picklable: runs in the evaluation process too)."""
    records = run_episodes(Policy.from_weights(msg), env_cfg, nav_map, start, goals, seed=0)
    return [r["outcome"] for r in records], [float(r["return"]) for r in records]


def _worker_setup(parent: int) -> None:
    """The evaluation worker: one torch thread, EVAL_NICE lower priority; Ctrl-C is the learner's to handle (it
    shuts the pool down), and the worker exits by itself when the learner is gone (a kill -9 leaves no orphan
    behind)."""
    import os
    import signal
    import time

    import torch

    torch.set_num_threads(1)
    try:
        os.nice(EVAL_NICE)
    except (AttributeError, OSError):  # no os.nice on this platform: the evaluation runs at the learner's priority
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch_parent() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch_parent, daemon=True, name="watch-learner").start()


def eval_process_pool() -> ProcessPoolExecutor:
    """One spawned worker process (one torch thread) for the learner's evaluations."""
    import multiprocessing as mp

    import os

    return ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), initializer=_worker_setup,
                               initargs=(os.getpid(),))

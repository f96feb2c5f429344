"""`zenav train --transport inproc`: the actor and the learner in one process, taking turns.

The same builder as the process mains (roles/build.py) and the learner's own budget loop
(`Learner.run`); only the transport differs: the in-process hub instead of Zenoh sessions.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from pathlib import Path

from zenav.actors.actor import Actor
from zenav.deploy.roles.build import actor_config, best_status, build_learner, prepare_torch
from zenav.deploy.roles.progress import TrainProgress
from zenav.deploy.roles.results import RunResult, write_final_status
from zenav.deploy.runconfig import RunConfig, default_run_dir
from zenav.deploy.transport.inproc import InprocHub
from zenav.common.types import StopReason

log = logging.getLogger("zenav.train")


def train_inproc(cfg: RunConfig, progress: bool | None = None) -> RunResult:
    """Train to the budget; Ctrl-C stops cleanly with a checkpoint (stop reason `interrupted`)."""
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg.write(run_dir)
    algo_cfg = cfg.algo_config()
    prepare_torch(algo_cfg.threads, learner_device=algo_cfg.device)

    hub = InprocHub(cfg.name)  # the in-process transport: frames still go through the codec
    stream, weight_pub, credit_pub = hub.learner_side()  # learner: experience in, weights and credits out
    sink, weight_src = hub.actor_side("actor-0")  # actor: experience out, weights in
    parts = build_learner(cfg, run_dir, stream, weight_pub, credit_pub)
    learner, evaluator = parts.learner, parts.evaluator
    learner.resume()
    actor = Actor(actor_config(cfg, "actor-0", cfg.seed), sink, weight_src)
    learner.start()  # publishes weights version 0 (the warm-up policy)
    actor.start()

    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set()) if threading.current_thread() is threading.main_thread() else None
    t0 = time.monotonic()
    max_steps, max_seconds = cfg.budget()
    try:
        with TrainProgress(max_steps, max_seconds, enabled=progress) as bar:
            last_draw = [0.0]

            def between_steps() -> None:
                actor.step(credit_timeout=0.0)  # never block: the learner runs in this same thread
                if evaluator is not None and evaluator.due(learner.env_steps) and learner.updates > 0:
                    evaluator.run(parts.algorithm.weights_message(learner.version, delivered=True), learner.env_steps, parts.logger)
                now = time.monotonic()
                if now - last_draw[0] > 0.5:
                    last_draw[0] = now
                    bar.update({**learner.status(), "eval_success_rate": evaluator.last if evaluator else None})

            learner.run(stop, between_steps=between_steps, stop_reason=StopReason.INTERRUPTED)
        if evaluator is not None and learner.updates > 0:
            evaluator.run(parts.algorithm.weights_message(learner.version, delivered=True), learner.env_steps, parts.logger)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        actor.close()
        parts.algorithm.close()  # SAC's policy process under split_update
        parts.logger.close()
        for part in (sink, weight_src, stream, weight_pub, credit_pub):
            part.close()
    status = learner.status()
    status.update(run_dir=str(run_dir), wall_s=time.monotonic() - t0,
                  eval_success_rate=evaluator.last if evaluator else None,
                  eval_history=evaluator.history if evaluator else [], eval_best=best_status(evaluator, run_dir))
    write_final_status(run_dir, status)
    return RunResult.from_status(status)

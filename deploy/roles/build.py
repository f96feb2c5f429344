"""One builder: the learner and the actor wired from a RunConfig, for every layout.

The in-process run (roles/inproc_run.py) and the process mains (roles/processes.py) both call
these functions with their own transport ends, so a component is built the same way whether its
peers are in the same thread or on another machine. Each connection is named where it is made.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zenav.actors.actor import ActorConfig
from zenav.actors.greedy_eval import GreedyEvaluator
from zenav.common.types import ACT_DIM, OBS_DIM, CreditPublisher, TransitionStream, WeightPublisher
from zenav.deploy.runconfig import RunConfig
from zenav.learner.algorithms import Algorithm, flush_denormals, make_algorithm
from zenav.learner.metrics_log import MetricsLogger
from zenav.learner.replay import make_replay
from zenav.learner.service import Learner


def prepare_torch(threads: int, learner_device: str | None = None) -> None:
    """Per-process torch settings, before the first torch op: `threads` intra-op threads with one
    inter-op thread (0: torch's default), and for a learner on the CPU, denormals flushed (Adam's
    state decays into them and slows updates ~1.6x; the intra-op threads inherit the flag)."""
    import torch

    if learner_device == "cpu":
        flush_denormals()
    if threads > 0:
        torch.set_num_threads(threads)
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # only allowed once per process, before any parallel work
            pass


def env_meta(cfg: RunConfig) -> dict[str, Any]:
    """What every weights message carries besides the network: the env settings, so remote actors need no config."""
    return {"env": dataclasses.asdict(cfg.env_config())}


@dataclass
class LearnerParts:
    learner: Learner
    algorithm: Algorithm
    logger: MetricsLogger
    evaluator: GreedyEvaluator | None
    """The learning curve's evaluator, None when eval_every_steps is 0."""


def build_learner(cfg: RunConfig, run_dir: Path, stream: TransitionStream, weights: WeightPublisher,
                  credits: CreditPublisher) -> LearnerParts:
    """The learner of a run: its algorithm, replay buffer, budget, metrics and evaluator."""
    algo_cfg = cfg.algo_config()
    max_steps, max_seconds = cfg.budget()
    service_cfg = dataclasses.replace(cfg.learner, max_env_steps=max_steps, max_seconds=max_seconds)
    algorithm = make_algorithm(algo_cfg)
    logger = MetricsLogger(run_dir)  # metrics.jsonl + TensorBoard events in run_dir
    learner = Learner(
        algo_cfg, service_cfg, algorithm,
        make_replay(algo_cfg, OBS_DIM, ACT_DIM, seed=cfg.seed),  # uniform or prioritized, n-step discounts or not
        stream,  # actors' transitions and episodes in
        weights,  # policy weights out to the actors
        credits,  # flow control out to the actors
        logger, run_dir,
        run_config={"env": dataclasses.asdict(cfg.env_config()), "run": cfg.to_dict()},
    )
    evaluator = (GreedyEvaluator(cfg.env_config(), cfg.eval_map, cfg.eval_every_steps, cfg.eval_episodes, cfg.seed)
                 if cfg.eval_every_steps > 0 else None)
    return LearnerParts(learner, algorithm, logger, evaluator)


def actor_config(cfg: RunConfig, actor_id: str, seed: int) -> ActorConfig:
    """The settings of one of this run's actors (the local layouts know the env; remote actors take it from the weights)."""
    return ActorConfig(actor_id=actor_id, num_envs=cfg.envs_per_actor, seed=seed,
                       steps_per_publish=cfg.steps_per_publish, env=cfg.env_config())


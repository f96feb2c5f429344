"""One builder: the learner and the actor wired from a RunConfig, for every layout.

The in-process run (roles/inproc_run.py) and the process mains (roles/processes.py) both call
these functions with their own transport ends, so a component is built the same way whether its
peers are in the same thread or on another machine. Each connection is named where it is made.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from zenav.actors.actor import ActorConfig
from zenav.actors.greedy_eval import GreedyEvaluator
from zenav.common.types import ACT_DIM, OBS_DIM, CreditPublisher, TransitionStream, WeightPublisher
from zenav.deploy.runconfig import RunConfig
from zenav.learner.metrics_log import MetricsLogger
from zenav.learner.replay import make_replay

if TYPE_CHECKING:  # torch's modules, imported where a learner is built: the supervisor and the actors never load torch
    from zenav.learner.algorithms import Algorithm
    from zenav.learner.service import Learner


def prepare_torch(threads: int, learner_device: str | None = None) -> None:
    """Per-process torch settings, before the first torch op: `threads` intra-op threads with one
    inter-op thread (0: torch's default), and for a learner on the CPU, denormals flushed (Adam's
    state decays into them and slows updates ~1.6x; the intra-op threads inherit the flag)."""
    import torch

    from zenav.learner.algorithms import flush_denormals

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
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.service import Learner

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
    evaluator = None
    if cfg.eval_every_steps > 0:
        evaluator = GreedyEvaluator(cfg.env_config(), cfg.eval_map, cfg.eval_every_steps, cfg.eval_episodes, cfg.seed,
                                    on_best=lambda msg, steps, rate: learner.keep_best(msg, steps, rate, cfg.eval_map),
                                    target=cfg.stop_at_success,
                                    on_target=lambda steps, rate: learner.reach_target(
                                        f"{rate:.1%} on {cfg.eval_map} at {steps:,} env steps >= stop_at_success "
                                        f"{cfg.stop_at_success}"))
        evaluator.best = kept_best(run_dir, cfg.eval_map)  # a resumed run only replaces it with a better one
    return LearnerParts(learner, algorithm, logger, evaluator)


def kept_best(run_dir: Path, eval_map: str) -> tuple[int, float] | None:
    """(env steps, success rate) of the run's best.pt if it was chosen on `eval_map`, else None."""
    from zenav.common.policy_file import PolicyFileError, read_checkpoint

    path = Path(run_dir) / "best.pt"
    if not path.is_file():
        return None
    try:
        counters = read_checkpoint(path).get("counters") or {}
    except PolicyFileError:
        return None  # torn or foreign: the next evaluation writes a good one
    return chosen_on(counters, eval_map)


def chosen_on(counters: dict[str, Any], eval_map: str) -> tuple[int, float] | None:
    """(env steps, success rate) at which a best.pt with these counters was chosen, if it was chosen on `eval_map`."""
    if counters.get("eval_map") != eval_map or "eval_success_rate" not in counters:
        return None
    return int(counters.get("evaluated_at_env_steps", 0)), float(counters["eval_success_rate"])


def actor_config(cfg: RunConfig, actor_id: str, seed: int) -> ActorConfig:
    """The settings of one of this run's actors (the local layouts know the env; remote actors take it from the weights)."""
    return ActorConfig(actor_id=actor_id, num_envs=cfg.envs_per_actor, seed=seed,
                       steps_per_publish=cfg.steps_per_publish, env=cfg.env_config())


def best_status(evaluator: GreedyEvaluator | None, run_dir: Path) -> dict[str, Any] | None:
    """The final status's `eval_best`: where the best policy on the evaluation map is kept, and how good it was."""
    if evaluator is None or evaluator.best is None:
        return None
    return {"env_steps": evaluator.best[0], "success_rate": evaluator.best[1], "path": str(Path(run_dir) / "best.pt")}

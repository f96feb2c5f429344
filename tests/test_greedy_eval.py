"""The learning curve's evaluator: in the calling thread and in its own process, the same numbers."""

from __future__ import annotations

import os

from zenav.actors.greedy_eval import EVAL_NICE, GreedyEvaluator, eval_process_pool
from zenav.common.sim import EnvConfig
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config


class Log:
    def __init__(self) -> None:
        self.rows: list[tuple[int, dict]] = []

    def log(self, step: int, **values) -> None:
        self.rows.append((step, values))


def test_an_evaluation_in_its_own_process_gives_what_the_thread_gives_runs_niced_and_survives_a_dead_worker():
    msg = make_algorithm(algo_config("sac", "small", hidden=(16, 16), seed=3)).weights_message(7)
    env = EnvConfig(map="empty", reward="dense", max_steps=60)
    here = GreedyEvaluator(env, "empty", every=100, episodes=8, seed=0)
    pool = eval_process_pool()
    try:
        there = GreedyEvaluator(env, "empty", every=100, episodes=8, seed=0, executor=pool)
        log_here, log_there = Log(), Log()
        assert here.run(msg, 100, log_here) == there.run(msg, 100, log_there)
        assert log_here.rows == log_there.rows and log_there.rows[0][1]["eval/policy_version"] == 7
        assert there.next_at == 200 and there.history == here.history
        assert pool.submit(os.nice, 0).result() == min(19, os.nice(0) + EVAL_NICE)  # the worker yields to training
        for process in pool._processes.values():  # the worker dies (kill -9, out of memory...)
            process.kill()
            process.join(10)
        assert there.run(msg, 200, log_there) == here.run(msg, 200, log_here)  # evaluated in the caller instead
        assert there.executor is None
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def test_the_best_evaluation_so_far_is_handed_on_latest_among_equals_and_a_failing_keeper_is_survived(monkeypatch):
    from zenav.actors import greedy_eval

    rates = iter([0.5, 0.25, 0.5, 0.75, 0.75])  # four goals: 2, 1, 2, 3, 3 reached
    monkeypatch.setattr(greedy_eval, "_episodes", lambda *a: (
        (lambda r: (["success"] * int(4 * r) + ["timeout"] * (4 - int(4 * r)), [0.0] * 4))(next(rates))))
    kept: list[tuple[int, int, float]] = []

    def keep(msg, steps, rate):
        kept.append((msg.version, steps, rate))
        if steps == 500:
            raise OSError("disk full")  # the learning curve goes on regardless

    msg = make_algorithm(algo_config("sac", "small", hidden=(16, 16))).weights_message(1)
    evaluator = GreedyEvaluator(EnvConfig(map="empty"), "empty", every=100, episodes=4, seed=0, on_best=keep)
    for steps in (100, 200, 300, 400, 500):
        evaluator.run(msg, steps, None)
    assert kept == [(1, 100, 0.5), (1, 300, 0.5), (1, 400, 0.75), (1, 500, 0.75)]  # not 200: worse
    assert evaluator.best == (500, 0.75) and len(evaluator.history) == 5

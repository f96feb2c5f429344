"""The learning curve's evaluator: in the calling thread and in its own process, the same numbers."""

from __future__ import annotations

from zenav.actors.greedy_eval import GreedyEvaluator, eval_process_pool
from zenav.common.sim import EnvConfig
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config


class Log:
    def __init__(self) -> None:
        self.rows: list[tuple[int, dict]] = []

    def log(self, step: int, **values) -> None:
        self.rows.append((step, values))


def test_an_evaluation_in_its_own_process_gives_what_the_thread_gives_and_survives_a_dead_worker():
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
        for process in pool._processes.values():  # the worker dies (kill -9, out of memory...)
            process.kill()
            process.join(10)
        assert there.run(msg, 200, log_there) == here.run(msg, 200, log_here)  # evaluated in the caller instead
        assert there.executor is None
    finally:
        pool.shutdown(wait=False, cancel_futures=True)

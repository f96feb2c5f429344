"""The learning-rate anneal (`AlgoConfig.lr_anneal_updates`): the schedule, the steps it scales in every
algorithm and in a split update's policy process, resumes, and the SB3 peer's copy of it."""

from __future__ import annotations

import functools
import pickle

import pytest

from zenav.deploy.bench.solve import peer_settings
from zenav.deploy.bench.solve_sb3 import TOTAL_TIMESTEPS, annealed_rate
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import ConfigError

from test_algorithms import ALGOS, make_batch, one_thread, params, small  # noqa: F401 (one_thread: autouse)

pytestmark = pytest.mark.timeout(120)


def _rates(algorithm) -> dict[str, float]:
    return {name: optimizer.param_groups[0]["lr"] for name, optimizer in algorithm._optimizers().items()}


def _largest_step(before, after) -> float:
    return max(float((new - old).abs().max()) for old, new in zip(before, after, strict=True))


def test_the_scale_falls_linearly_to_its_floor_and_stays_there():
    cfg = small("sac", lr_anneal_updates=10, lr_anneal_to=0.1)
    assert [round(cfg.lr_scale(n), 12) for n in (0, 5, 10, 11, 1000)] == [1.0, 0.55, 0.1, 0.1, 0.1]
    assert small("sac").lr_scale(10**9) == 1.0  # off by default: constant rates


@pytest.mark.parametrize("overrides", [{"lr_anneal_updates": -1}, {"lr_anneal_to": 0.0}, {"lr_anneal_to": 1.5}])
def test_a_bad_anneal_is_a_config_error(overrides):
    with pytest.raises(ConfigError, match="lr_anneal"):
        small("sac", **overrides)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_optimiser_follows_the_schedule_by_update(algo):
    algorithm = make_algorithm(small(algo, lr_anneal_updates=4, lr_anneal_to=0.5))
    base = _rates(algorithm)
    for step in range(6):
        metrics = algorithm.update(make_batch(step))
        # update number `step` ran at the scale of the `step` updates before it: 1, 0.875, 0.75, 0.625, 0.5, 0.5
        assert metrics["lr_scale"] == pytest.approx(1.0 - 0.125 * min(step, 4))
        assert _rates(algorithm) == pytest.approx({name: rate * metrics["lr_scale"] for name, rate in base.items()})
    constant = make_algorithm(small(algo))
    rates = _rates(constant)
    assert "lr_scale" not in constant.update(make_batch(0)) and _rates(constant) == rates


@pytest.mark.parametrize("algo", ALGOS)
def test_an_annealed_adam_step_is_the_annealed_rate(algo):
    # Adam's first step moves each weight by lr * |g| / (|g| + eps): the largest move is the rate itself
    algorithm = make_algorithm(small(algo, lr_anneal_updates=100, lr_anneal_to=0.25))
    algorithm.num_updates = 500  # past the anneal: a quarter of the critics' rate
    before = params(algorithm.qf)
    algorithm.update(make_batch(0))
    assert _largest_step(before, params(algorithm.qf)) == pytest.approx(0.25 * algorithm.config.critic_lr, rel=1e-3)


def test_a_loaded_state_runs_at_the_rates_of_its_update_count_under_this_config():
    trained = make_algorithm(small("sac", lr_anneal_updates=10, lr_anneal_to=0.1))
    for step in range(5):
        trained.update(make_batch(step))
    resumed = make_algorithm(small("sac", lr_anneal_updates=10, lr_anneal_to=0.1, actor_lr=2e-3))
    resumed.load_state_dict(trained.state_dict())
    # 5 updates in: 0.55 of this config's rates (the actor's changed from 1e-3 to 2e-3 on resume)
    assert _rates(resumed) == pytest.approx({"actor_optimizer": 2e-3 * 0.55, "qf_optimizer": 1e-3 * 0.55,
                                             "alpha_optimizer": 1e-3 * 0.55})
    constant = make_algorithm(small("sac"))
    constant.load_state_dict(trained.state_dict())  # a run that turns the anneal off gets its full rates back
    assert _rates(constant) == pytest.approx({"actor_optimizer": 1e-3, "qf_optimizer": 1e-3, "alpha_optimizer": 1e-3})


def test_the_policy_process_of_a_split_update_steps_at_the_learners_scale():
    sac = make_algorithm(small("sac", split_update=True, lr_anneal_updates=100, lr_anneal_to=0.25))
    try:
        sac.num_updates = 500  # past the anneal
        actor = params(sac.actor)
        sac.update(make_batch(0))
        state = sac.state_dict()  # the policy process's actor after its one step
        assert _largest_step(actor, params(sac.actor)) == pytest.approx(0.25 * sac.config.actor_lr, rel=1e-3)
        assert state["actor_optimizer"]["param_groups"][0]["lr"] == pytest.approx(0.25 * sac.config.actor_lr)
        assert state["alpha_optimizer"]["param_groups"][0]["lr"] == pytest.approx(0.25 * sac.config.alpha_lr)
    finally:
        sac.close()


def test_the_sb3_peer_anneals_by_the_same_schedule():
    settings = peer_settings(["--lr-anneal-updates", "1000", "--lr-anneal-to", "0.2"])
    assert (settings["lr_anneal_updates"], settings["lr_anneal_to"]) == (1000, 0.2)
    assert "lr_anneal_updates" not in peer_settings([])  # older constant-rate records keep matching their settings
    schedule = functools.partial(annealed_rate, 1e-3, 1000, 1000, 0.2)
    pickle.loads(pickle.dumps(schedule))  # SB3's save pickles the schedule with the model
    def at(env_steps: int) -> float:
        return schedule(1.0 - env_steps / TOTAL_TIMESTEPS)  # what SB3 passes
    assert at(0) == pytest.approx(1e-3) and at(1000) == pytest.approx(1e-3)  # the warm-up makes no updates
    assert at(1500) == pytest.approx(1e-3 * 0.6, rel=1e-6) and at(10**6) == pytest.approx(2e-4)

"""Unit tests of the SAC / TD3 / DDPG updates (small profile, one thread), parametrised per algorithm."""

from __future__ import annotations

import dataclasses
import io
import time

import numpy as np
import pytest
import torch

from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample
from zenav.learner.algorithms import SAC, TD3, BadBatchError, DivergenceError, make_algorithm
from zenav.learner.config import AlgoConfig, algo_config

ALGOS = ["sac", "td3", "ddpg"]
BATCH = 64


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_batch(seed: int = 0, size: int = BATCH) -> ReplaySample:
    rng = np.random.default_rng(seed)
    return ReplaySample(
        obs=rng.uniform(-1, 1, (size, OBS_DIM)).astype(np.float32),
        actions=rng.uniform(-1, 1, (size, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(0, 1, size).astype(np.float32),
        next_obs=rng.uniform(-1, 1, (size, OBS_DIM)).astype(np.float32),
        terminations=(rng.random(size) < 0.2).astype(np.float32),
    )


def small(algo: str, **overrides) -> AlgoConfig:
    return algo_config(algo, "small", **{"hidden": (64, 64), "batch_size": BATCH, **overrides})


def params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# -- config ------------------------------------------------------------------------------------


def test_table1_values():
    sac, td3, ddpg = algo_config("sac"), algo_config("td3"), algo_config("ddpg")
    assert (sac.actor_lr, sac.critic_lr, sac.target_entropy) == (3e-4, 3e-4, -3.0)
    assert (td3.actor_lr, td3.critic_lr) == (1e-4, 1e-3) == (ddpg.actor_lr, ddpg.critic_lr)
    assert (td3.policy_noise, td3.noise_clip, td3.policy_delay) == (0.2, 0.5, 2)
    assert (ddpg.policy_noise, ddpg.policy_delay, ddpg.n_critics, td3.n_critics) == (0.0, 1, 1, 2)
    for cfg in (sac, td3, ddpg):
        assert (cfg.hidden, cfg.batch_size, cfg.gamma, cfg.tau, cfg.buffer_size) == ((800, 600), 256, 0.99, 0.005, 10**6)
    assert AlgoConfig(algo="td3").critic_lr == 1e-3  # direct construction (TOML) gets the same table
    assert (sac.alpha_lr, sac.prioritized, sac.n_step) == (3e-4, False, 1)  # the paper: uniform replay, one-step targets
    fast = algo_config("sac", "small")  # zenav train's fast SAC: smaller networks, rates 1e-3, prioritized replay, 3-step returns
    assert (fast.hidden, fast.batch_size, fast.actor_lr, fast.critic_lr, fast.alpha_lr, fast.prioritized, fast.n_step) == (
        (128, 128), 128, 1e-3, 1e-3, 1e-3, True, 3)
    small_td3 = algo_config("td3", "small")  # other algorithms keep Table 1's rates and uniform replay at small
    assert (small_td3.hidden, small_td3.actor_lr, small_td3.critic_lr, small_td3.prioritized, small_td3.n_step) == (
        (128, 128), 1e-4, 1e-3, False, 1)
    assert algo_config("sac", "small", n_step=1).n_step == 1
    assert algo_config("sac", "small", prioritized=False, actor_lr=3e-4).actor_lr == 3e-4  # explicit settings win
    assert algo_config("td3", critic_lr=5e-4).critic_lr == 5e-4


@pytest.mark.parametrize("kwargs", [{"algo": "ppo"}, {"algo": "sac", "profile": "huge"}, {"algo": "sac", "device": "tpu"},
                                    {"algo": "sac", "learning_rate": 1.0}, {"algo": "sac", "tau": 0.0}])
def test_bad_config_names(kwargs):
    with pytest.raises(ValueError, match="valid|known|tau"):
        algo_config(**kwargs)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error when CUDA is absent")
def test_cuda_unavailable_is_a_clear_error():
    with pytest.raises(ValueError, match="cuda"):
        make_algorithm(small("sac", device="cuda"))


# -- learning ----------------------------------------------------------------------------------


@pytest.mark.parametrize("bf16", [False, True], ids=["fp32", "bf16"])
@pytest.mark.parametrize("algo", ALGOS)
def test_critic_loss_decreases_on_a_fixed_batch(algo, bf16):
    # a small SAC temperature keeps the sampled entropy bonus from dominating the target's noise
    algorithm = make_algorithm(small(algo, bf16=bf16, critic_lr=1e-3, initial_alpha=0.01))
    batch = make_batch()
    batch.rewards[:] = 2.0 * batch.obs[:, 0] + batch.actions[:, 1]  # learnable, so the loss can fall well below its start
    losses = [algorithm.update(batch)["critic_loss"] for _ in range(40)]
    assert np.mean(losses[-5:]) < 0.5 * losses[0], losses
    assert algorithm.num_updates == 40


@pytest.mark.parametrize("algo", ALGOS)
def test_metrics(algo):
    algorithm = make_algorithm(small(algo))
    metrics = {}
    for _ in range(2):
        metrics = algorithm.update(make_batch())
    expected = {"critic_loss", "actor_loss", "q_mean"} | ({"alpha", "alpha_loss", "entropy"} if algo == "sac" else set())
    assert set(metrics) == expected
    assert all(isinstance(value, float) and np.isfinite(value) for value in metrics.values())


@pytest.mark.parametrize("algo", ALGOS)
def test_target_networks_move_by_exactly_tau(algo):
    algorithm = make_algorithm(small(algo, tau=0.01))
    batch = make_batch()
    if algo == "td3":
        algorithm.update(batch)  # the first TD3 step leaves the targets alone
    with torch.no_grad():  # targets well away from the online nets, so a wrong rate shows
        for target in algorithm.qf_target.parameters():
            target.add_(0.5)
    target_before = params(algorithm.qf_target)
    algorithm.update(batch)
    expected = [(1 - 0.01) * old + 0.01 * new for old, new in zip(target_before, params(algorithm.qf))]
    for got, want, old in zip(params(algorithm.qf_target), expected, target_before):
        torch.testing.assert_close(got, want, rtol=0, atol=2e-7)
        assert not torch.equal(got, old)
    if algo != "sac":
        online = params(algorithm.actor)
        assert all(not torch.equal(t, o) for t, o in zip(params(algorithm.actor_target), online))


def test_td3_actor_and_targets_update_every_second_critic_step():
    algorithm = make_algorithm(small("td3"))
    batch = make_batch()
    for step in range(1, 5):
        actor, actor_target, qf_target, qf = (params(m) for m in (algorithm.actor, algorithm.actor_target,
                                                                 algorithm.qf_target, algorithm.qf))
        metrics = algorithm.update(batch)
        delayed = step % 2 == 0
        assert ("actor_loss" in metrics) == delayed
        assert same(actor, params(algorithm.actor)) != delayed
        assert same(actor_target, params(algorithm.actor_target)) != delayed
        assert same(qf_target, params(algorithm.qf_target)) != delayed
        assert not same(qf, params(algorithm.qf))  # the critics learn every step


def test_ddpg_has_one_critic_and_updates_its_actor_every_step():
    algorithm = make_algorithm(small("ddpg"))
    assert algorithm.qf.n_critics == 1 and make_algorithm(small("td3")).qf.n_critics == 2
    assert all("actor_loss" in algorithm.update(make_batch()) for _ in range(2))


@pytest.mark.parametrize("target_entropy, falls", [(-3.0, True), (5.0, False)])
def test_sac_alpha_moves_toward_the_target_entropy(target_entropy, falls):
    algorithm = make_algorithm(small("sac", target_entropy=target_entropy))
    assert isinstance(algorithm, SAC)
    alphas, entropies = [], []
    for _ in range(5):
        metrics = algorithm.update(make_batch())
        alphas.append(metrics["alpha"])
        entropies.append(metrics["entropy"])
    assert all(e > target_entropy for e in entropies) == falls  # the initial policy is broad, not 5 nats broad
    assert (alphas[-1] < 1.0) == falls and all(np.diff(alphas) < 0) == falls


@pytest.mark.parametrize("algo", ALGOS)
def test_terminations_stop_bootstrapping(algo):
    """Where every transition terminated, next_obs cannot change the critic update; where none did, it must."""
    base = make_batch()
    other_next = base._replace(next_obs=make_batch(seed=9).next_obs)
    for terminal, should_match in ((1.0, True), (0.0, False)):
        results = []
        for batch in (base, other_next):
            algorithm = make_algorithm(small(algo))
            algorithm.update(batch._replace(terminations=np.full(BATCH, terminal, np.float32)))
            results.append(params(algorithm.qf))
        assert same(*results) == should_match


# -- determinism and checkpoints ---------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_same_seed_same_weights(algo):
    def train(seed):
        algorithm = make_algorithm(small(algo, seed=seed))
        for step in range(4):
            algorithm.update(make_batch(step))
        return params(algorithm.actor) + params(algorithm.qf)

    assert same(train(3), train(3))
    assert not same(train(3), train(4))


def test_a_cpu_learner_flushes_denormals():
    """Adam state decays into denormals, and x86 computes on them slowly (a trained SAC: 31 vs 50 updates/s)."""
    torch.set_flush_denormal(False)  # as a fresh process starts (earlier tests built algorithms)
    tiny = torch.full((8,), 1e-39)  # a denormal float32
    assert (tiny * 1.0 != 0).all()
    make_algorithm(small("sac"))
    assert (tiny * 1.0 == 0).all() and (torch.full((8,), 1e-30) * 1.0 != 0).all()  # only below float32's normal range


def test_bench_times_a_trained_checkpoint_and_counts_its_denormals(tmp_path):
    from zenav.deploy.bench.learner import _bench_checkpoint
    from zenav.learner.checkpoint import load_checkpoint, save_checkpoint

    cfg = small("td3")
    algorithm = make_algorithm(cfg)
    for step in range(3):
        algorithm.update(make_batch(step))
    moments = [state["exp_avg"] for state in algorithm.qf_optimizer.state.values()]
    total = sum(m.numel() for group in (algorithm.actor_optimizer, algorithm.qf_optimizer)
                for state in group.state.values() for m in state.values() if m.numel() > 1)  # fmt: skip
    torch.set_flush_denormal(False)
    moments[0].view(-1)[:100] = 1e-39  # as decayed first moments of dead units look
    path = save_checkpoint(tmp_path / "latest.pt", algorithm=algorithm, counters={"updates": 3},
                           config={"algo": dataclasses.asdict(cfg)})
    records = _bench_checkpoint(str(path), load_checkpoint(path), seconds=0.3)
    assert [r["lever"] for r in records] == ["trained_state_flush_denormal_off", "trained_state_flush_denormal_on"]
    assert all(r["per_s"] > 0 and r["denormal_share_at_load"] == pytest.approx(100 / total) for r in records)
    assert (torch.full((2,), 1e-39) * 1.0 == 0).all()  # flushing is left on, as a CPU Algorithm sets it


@pytest.mark.parametrize("algo", ALGOS)
def test_state_dict_round_trip(algo):
    cfg = small(algo)
    original = make_algorithm(cfg)
    for step in range(3):
        original.update(make_batch(step))
    buffer = io.BytesIO()
    torch.save(original.state_dict(), buffer)
    buffer.seek(0)
    restored = make_algorithm(small(algo, seed=cfg.seed + 7))  # different init: everything must come from the state
    restored.load_state_dict(torch.load(buffer, weights_only=False))
    assert restored.num_updates == 3
    obs = make_batch(5).obs
    np.testing.assert_array_equal(original.greedy_action(obs), restored.greedy_action(obs))
    batch = make_batch(6)
    assert original.update(batch) == restored.update(batch)  # same noise draws, same optimiser moments
    assert same(params(original.actor) + params(original.qf_target), params(restored.actor) + params(restored.qf_target))


def test_loading_another_algorithms_state_is_refused():
    td3 = make_algorithm(small("td3"))
    assert isinstance(td3, TD3)
    with pytest.raises(ValueError, match="td3"):
        make_algorithm(small("sac")).load_state_dict(td3.state_dict())
    with pytest.raises(ValueError, match="hidden"):
        make_algorithm(small("td3", hidden=(32, 32))).load_state_dict(td3.state_dict())
    with pytest.raises(ValueError, match="match"):
        make_algorithm(small("td3"), obs_dim=OBS_DIM + 1).load_state_dict(td3.state_dict())
    with pytest.raises(ValueError, match="critic_layer_norm"):
        make_algorithm(small("td3", critic_layer_norm=True)).load_state_dict(td3.state_dict())
    normed = make_algorithm(small("sac", critic_layer_norm=True))
    make_algorithm(small("sac", critic_layer_norm=True)).load_state_dict(normed.state_dict())  # its own kind loads


# -- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize("field, value", [("obs", np.nan), ("rewards", np.inf), ("next_obs", -np.inf), ("actions", np.nan)])
@pytest.mark.parametrize("algo", ALGOS)
def test_non_finite_batch_is_refused_untouched(algo, field, value):
    algorithm = make_algorithm(small(algo))
    batch = make_batch()
    getattr(batch, field)[3] = value
    before = params(algorithm.actor) + params(algorithm.qf) + params(algorithm.qf_target)
    with pytest.raises(BadBatchError, match=field):
        algorithm.update(batch)
    assert same(before, params(algorithm.actor) + params(algorithm.qf) + params(algorithm.qf_target))
    assert algorithm.num_updates == 0


def test_badly_shaped_batch_is_refused():
    batch = make_batch()
    with pytest.raises(BadBatchError, match="shape"):
        make_algorithm(small("sac")).update(batch._replace(obs=batch.obs[:, :10]))


@pytest.mark.parametrize("algo", ALGOS)
def test_divergence_is_reported(algo):
    algorithm = make_algorithm(small(algo))
    batch = make_batch()
    batch.rewards[:] = 3e38  # finite, but its squared error overflows float32
    with pytest.raises(DivergenceError, match="critic loss"):
        algorithm.update(batch)


@pytest.mark.parametrize("algo", ALGOS)
def test_greedy_action_shapes(algo):
    algorithm = make_algorithm(small(algo))
    actions = algorithm.greedy_action(make_batch().obs)
    assert actions.shape == (BATCH, ACT_DIM) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0)
    assert algorithm.greedy_action(make_batch().obs[0]).shape == (ACT_DIM,)


# -- the averaged policy (policy_average) ---------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_the_averaged_actor_follows_each_actor_step_by_the_polyak_rate(algo):
    rate = 0.25
    algorithm = make_algorithm(small(algo, policy_average=rate))
    start = {k: v.clone() for k, v in algorithm.actor.state_dict().items()}
    assert all(torch.equal(start[k], v) for k, v in algorithm.actor_average.state_dict().items())  # starts at the actor
    expected = dict(start)
    delay = algorithm.config.policy_delay
    for step in range(1, 2 * delay + 1):
        algorithm.update(make_batch(step))
        if step % delay == 0:  # TD3 moves its actor (and so the average) every policy_delay updates only
            expected = {k: (1 - rate) * expected[k] + rate * algorithm.actor.state_dict()[k] for k in expected}
        for k, v in algorithm.actor_average.state_dict().items():
            torch.testing.assert_close(v, expected[k], rtol=0, atol=1e-6)
    online, delivered = algorithm.weights_message(3), algorithm.weights_message(3, delivered=True)
    assert all(np.array_equal(online.state[k], algorithm.actor.state_dict()[k].numpy()) for k in online.state)
    assert all(np.allclose(delivered.state[k], expected[k].numpy(), atol=1e-6) for k in delivered.state)
    assert not all(np.array_equal(online.state[k], delivered.state[k]) for k in online.state)
    assert not algorithm.actor_average.training or not any(p.requires_grad for p in algorithm.actor_average.parameters())


def test_without_averaging_the_delivered_policy_is_the_online_one():
    algorithm = make_algorithm(small("sac"))
    algorithm.update(make_batch(1))
    assert algorithm.actor_average is None
    online, delivered = algorithm.weights_message(1), algorithm.weights_message(1, delivered=True)
    assert all(np.array_equal(online.state[k], delivered.state[k]) for k in online.state)


def test_the_average_is_checkpointed_and_an_older_checkpoint_starts_it_at_the_actor():
    averaged = make_algorithm(small("sac", policy_average=0.5))
    for step in range(3):
        averaged.update(make_batch(step))
    restored = make_algorithm(small("sac", policy_average=0.5))
    restored.load_state_dict(averaged.state_dict())
    for a, b in zip(averaged.actor_average.parameters(), restored.actor_average.parameters()):
        assert torch.equal(a, b)
    plain = make_algorithm(small("sac"))
    plain.update(make_batch(0))
    turned_on = make_algorithm(small("sac", policy_average=0.5))
    turned_on.load_state_dict(plain.state_dict())  # no actor_average saved: it starts at the saved actor
    for a, b in zip(turned_on.actor_average.parameters(), plain.actor.parameters()):
        assert torch.equal(a, b)
    with pytest.raises(Exception, match="policy_average"):
        small("sac", policy_average=1.0)
    with pytest.raises(Exception, match="policy_average"):
        small("sac", policy_average=-0.1)


# -- SAC's parallel update (the actor's branch in a second thread) ------------------------------


def _frozen(optimizer: torch.optim.Optimizer) -> None:
    """A learning rate of 0: Adam's step leaves its parameters exactly as they were."""
    for group in optimizer.param_groups:
        group["lr"] = 0.0


@pytest.mark.parametrize("parallel", [False, True])
def test_a_parallel_update_steps_each_branch_from_the_parameters_the_update_began_with(parallel):
    """Parallel: the actor's step against the critics as they were (a learner whose critics cannot move gives
    the same actor) and the critics' target from the actor as it was (likewise). Sequential, as SB3 and
    CleanRL: the actor steps against the just-updated critics, so freezing the critics changes it (the
    critics' step comes first there, so it reads the actor as it was in both)."""
    def run(freeze: str | None) -> SAC:
        sac = make_algorithm(small("sac", seed=5, parallel_update=parallel))
        sac.update(make_batch(0))  # moments and a first move, so the second step's branches differ
        if freeze == "critics":
            _frozen(sac.qf_optimizer)
        elif freeze == "actor":
            _frozen(sac.actor_optimizer)
            _frozen(sac.alpha_optimizer)
        sac.update(make_batch(1))
        return sac

    both, critics_frozen, actor_frozen = run(None), run("critics"), run("actor")
    assert not same(params(both.qf), params(critics_frozen.qf))  # the freezing took hold
    assert not same(params(both.actor), params(actor_frozen.actor))
    assert same(params(both.actor), params(critics_frozen.actor)) == parallel
    assert same(params(both.qf), params(actor_frozen.qf))


def test_a_parallel_update_is_reproducible_bit_for_bit():
    """The branches race for the cores, never for state: same seed and batches, same weights after 30 updates."""
    def train(seed: int) -> list[torch.Tensor]:
        sac = make_algorithm(small("sac", seed=seed, parallel_update=True))
        for step in range(30):
            sac.update(make_batch(step % 4))
        return params(sac.actor) + params(sac.qf) + params(sac.qf_target) + [sac.log_alpha.detach().clone()]

    assert same(train(3), train(3))
    assert not same(train(3), train(4))


def test_a_parallel_update_learns_a_fixed_batch_and_moves_its_targets_by_tau():
    sac = make_algorithm(small("sac", parallel_update=True))
    batch = make_batch()
    losses = [sac.update(batch)["critic_loss"] for _ in range(60)]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5])
    before, online_before = params(sac.qf_target), params(sac.qf)
    metrics = sac.update(batch)
    assert set(metrics) == {"critic_loss", "actor_loss", "q_mean", "alpha", "alpha_loss", "entropy"}
    online = params(sac.qf)
    for target, old, new in zip(params(sac.qf_target), before, online, strict=True):
        torch.testing.assert_close(target, old + sac.config.tau * (new - old))
    assert not same(online, online_before)


def test_a_parallel_checkpoint_resumes_bit_for_bit_and_a_sequential_one_loads():
    original = make_algorithm(small("sac", parallel_update=True))
    for step in range(3):
        original.update(make_batch(step))
    buffer = io.BytesIO()
    torch.save(original.state_dict(), buffer)
    buffer.seek(0)
    restored = make_algorithm(small("sac", seed=9, parallel_update=True))
    restored.load_state_dict(torch.load(buffer, weights_only=False))
    batch = make_batch(6)
    assert original.update(batch) == restored.update(batch)  # both generators restored
    assert same(params(original.actor) + params(original.qf), params(restored.actor) + params(restored.qf))
    sequential = make_algorithm(small("sac"))
    sequential.update(make_batch(0))
    switched = make_algorithm(small("sac", parallel_update=True))
    switched.load_state_dict(sequential.state_dict())  # no actor branch generator there: it keeps its own seed
    assert same(params(switched.actor), params(sequential.actor)) and switched.num_updates == 1
    switched.update(batch)


def test_a_critic_branch_that_fails_waits_for_the_actor_branch(monkeypatch):
    """No branch may still be running once update has raised: the actor's step has finished by then."""
    sac = make_algorithm(small("sac", parallel_update=True))
    sac.update(make_batch(0))
    actor_before = params(sac.actor)
    started = []

    def slow_actor_step(*args):
        started.append(True)
        time.sleep(0.2)
        return SAC._actor_step(sac, *args)

    def failing_critic_step(*args):
        while not started:
            time.sleep(0.001)
        raise DivergenceError("SAC critic loss is nan: injected")

    monkeypatch.setattr(sac, "_actor_step", slow_actor_step)
    monkeypatch.setattr(sac, "_critic_step", failing_critic_step)
    with pytest.raises(DivergenceError, match="injected"):
        sac.update(make_batch(1))
    assert not same(params(sac.actor), actor_before)  # the actor's branch had finished its step


def test_parallel_update_is_for_sac_only():
    with pytest.raises(ValueError, match="parallel_update is for SAC"):
        algo_config("td3", "small", parallel_update=True)


def test_the_scalar_adam_step_is_torchs_adam_and_shares_its_state():
    """adam_step_scalar against torch's fused Adam over 300 steps of random gradients (a learning
    rate changed half way, as an anneal does), then the two states swapped: each optimiser goes on
    from the other's state dict as from its own."""
    from zenav.learner.algorithms import adam_step_scalar, make_optimizer

    rng = np.random.default_rng(3)
    grads = rng.normal(0, 1, 300) * np.exp(rng.uniform(-6, 2, 300))  # gradients over eight decades
    ours, theirs = torch.tensor(-1.2, requires_grad=True), torch.tensor(-1.2, requires_grad=True)
    opt_ours, opt_theirs = make_optimizer([ours], 3e-4), make_optimizer([theirs], 3e-4)
    for i, g in enumerate(grads):
        if i == 150:
            for opt in (opt_ours, opt_theirs):
                opt.param_groups[0]["lr"] = 1e-3
        adam_step_scalar(opt_ours, ours, float(g))
        theirs.grad = torch.tensor(float(g))
        opt_theirs.step()
        # float32 parameters: each step may round one ulp apart, a random walk of ~1e-6 over 300 steps of ~1e-3
        assert ours.item() == pytest.approx(theirs.item(), abs=1e-5), i
    assert ours.item() != pytest.approx(-1.2, abs=1e-3)  # it moved: 300 steps of ~lr each
    for key in ("step", "exp_avg", "exp_avg_sq"):
        assert opt_ours.state[ours][key].dtype == opt_theirs.state[theirs][key].dtype
        # torch's kernel computes in float32: gradients up to ~20 leave the moments ~1e-6 apart
        assert opt_ours.state[ours][key].item() == pytest.approx(opt_theirs.state[theirs][key].item(), rel=1e-5)
    # swapped: torch's step from our state, ours from torch's, the same gradient for both
    a, b = torch.tensor(ours.item(), requires_grad=True), torch.tensor(ours.item(), requires_grad=True)
    opt_a, opt_b = make_optimizer([a], 1e-3), make_optimizer([b], 1e-3)
    opt_a.load_state_dict(opt_ours.state_dict())
    opt_b.load_state_dict(opt_theirs.state_dict())
    a.grad = torch.tensor(0.5)
    opt_a.step()
    adam_step_scalar(opt_b, b, 0.5)
    assert opt_a.state[a]["step"].item() == opt_b.state[b]["step"].item() == 301
    assert a.item() == pytest.approx(b.item(), abs=1e-6)


def test_the_scalar_adam_step_refuses_what_it_does_not_do():
    from zenav.learner.algorithms import adam_step_scalar

    p, q = torch.tensor(0.0, requires_grad=True), torch.tensor(0.0, requires_grad=True)
    with pytest.raises(ValueError, match="only the one-element"):
        adam_step_scalar(torch.optim.Adam([p, q]), p, 1.0)
    with pytest.raises(ValueError, match="only the one-element"):  # another tensor, equal in value
        adam_step_scalar(torch.optim.Adam([q]), p, 1.0)
    with pytest.raises(ValueError, match="weight decay"):
        adam_step_scalar(torch.optim.Adam([p], weight_decay=0.1), p, 1.0)
    assert p.item() == 0.0

"""Unit tests of the shared networks and the actor-side Policy, parametrised per algorithm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.distributions import Normal

from zenav.common.networks import DeterministicActor, FusedCritic, GaussianActor, build_actor, build_critic
from zenav.actors.policy import Policy, actor_shapes, uniform_actions
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import algo_config

ALGOS = ["sac", "td3", "ddpg"]
HIDDEN = (32, 24)
K = 64


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def observations(seed: int = 0, count: int = K) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (count, OBS_DIM)).astype(np.float32)


def make_batch(seed: int, size: int = 64) -> ReplaySample:
    rng = np.random.default_rng(seed)
    return ReplaySample(observations(seed, size), rng.uniform(-1, 1, (size, ACT_DIM)).astype(np.float32),
                        rng.normal(0, 1, size).astype(np.float32), observations(seed + 100, size),
                        (rng.random(size) < 0.2).astype(np.float32))


def trained(algo: str, updates: int = 2):
    algorithm = make_algorithm(algo_config(algo, "small", hidden=HIDDEN, batch_size=64))
    for step in range(updates):
        algorithm.update(make_batch(step))
    return algorithm


# -- networks ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n_critics", [1, 2, 3])
def test_fused_critic_equals_separate_critics(n_critics):
    critic = FusedCritic(OBS_DIM, ACT_DIM, HIDDEN, n_critics)
    obs, actions = torch.randn(10, OBS_DIM), torch.rand(10, ACT_DIM) * 2 - 1
    fused = critic(obs, actions)
    assert fused.shape == (n_critics, 10)
    x = torch.cat([obs, actions], -1)
    for i in range(n_critics):
        h = x
        for layer, (weight, bias) in enumerate(zip(critic.weights, critic.biases)):
            h = h @ weight[i] + bias[i, 0]
            h = torch.relu(h) if layer < len(HIDDEN) else h
        torch.testing.assert_close(fused[i], h.squeeze(-1))
    torch.testing.assert_close(critic(obs, actions, first_only=True), fused[:1])
    assert not torch.equal(critic.weights[0][0], critic.weights[0][-1]) or n_critics == 1  # independent inits


def test_layer_norm_critic_equals_separate_linear_layernorm_relu_stacks():
    critic = FusedCritic(OBS_DIM, ACT_DIM, HIDDEN, 2, layer_norm=True)
    with torch.no_grad():  # gains and shifts away from 1 and 0, different per critic
        for gain, shift in zip(critic.norm_gains, critic.norm_shifts):
            gain.uniform_(0.5, 1.5), shift.uniform_(-0.3, 0.3)
    obs, actions = torch.randn(10, OBS_DIM), torch.rand(10, ACT_DIM) * 2 - 1
    fused = critic(obs, actions)
    for i in range(2):
        h = torch.cat([obs, actions], -1)
        for layer, (weight, bias) in enumerate(zip(critic.weights, critic.biases)):
            h = h @ weight[i] + bias[i, 0]
            if layer < len(HIDDEN):
                norm = torch.nn.LayerNorm(HIDDEN[layer])
                with torch.no_grad():
                    norm.weight.copy_(critic.norm_gains[layer][i, 0]), norm.bias.copy_(critic.norm_shifts[layer][i, 0])
                h = torch.relu(norm(h))
        torch.testing.assert_close(fused[i], h.squeeze(-1))
    torch.testing.assert_close(critic(obs, actions, first_only=True), fused[:1])
    # a hidden layer's output is normalised: scaling the first layer's weights and bias changes nothing
    with torch.no_grad():
        critic.weights[0].mul_(7.0), critic.biases[0].mul_(7.0)
    torch.testing.assert_close(critic(obs, actions), fused, atol=1e-4, rtol=1e-4)
    assert len(list(FusedCritic(OBS_DIM, ACT_DIM, HIDDEN, 2).parameters())) == 2 * (len(HIDDEN) + 1)


def test_fused_critic_gradients_stay_per_critic():
    critic = FusedCritic(OBS_DIM, ACT_DIM, HIDDEN, 2)
    critic(torch.randn(8, OBS_DIM), torch.randn(8, ACT_DIM))[0].sum().backward()
    assert critic.weights[1].grad[0].abs().sum() > 0 and torch.all(critic.weights[1].grad[1] == 0)


def test_gaussian_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = GaussianActor(OBS_DIM, ACT_DIM, HIDDEN)
    obs = torch.randn(50, OBS_DIM)
    actions, log_prob = actor.sample(obs, torch.Generator().manual_seed(1))
    mean, log_std = actor(obs)
    pre_tanh = torch.atanh(actions.clamp(-1 + 1e-6, 1 - 1e-6))
    expected = Normal(mean, log_std.exp()).log_prob(pre_tanh).sum(-1) - torch.log1p(-actions.pow(2) + 1e-12).sum(-1)
    torch.testing.assert_close(log_prob, expected, atol=1e-3, rtol=1e-4)
    assert torch.all(actions.abs() < 1)
    assert torch.all((log_std >= -5.0) & (log_std <= 2.0))


@pytest.mark.parametrize("algo", ALGOS)
def test_builders(algo):
    actor = build_actor(algo, OBS_DIM, ACT_DIM, HIDDEN)
    assert isinstance(actor, GaussianActor if algo == "sac" else DeterministicActor)
    assert build_critic(algo, OBS_DIM, ACT_DIM, HIDDEN).n_critics == (1 if algo == "ddpg" else 2)
    out = actor.greedy(torch.randn(4, OBS_DIM))
    assert out.shape == (4, ACT_DIM) and torch.all(out.abs() <= 1)
    with pytest.raises(ValueError, match="valid"):
        build_actor("ppo", OBS_DIM, ACT_DIM, HIDDEN)


# -- policy ------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_matches_the_learner_greedy_actions(algo):
    algorithm = trained(algo)
    msg = algorithm.weights_message(3)
    assert msg.version == 3 and msg.meta["algo"] == algo
    assert all(isinstance(a, np.ndarray) and a.dtype == np.float32 for a in msg.state.values())
    policy = Policy.from_weights(msg)
    assert policy.version == 3
    obs = observations()
    np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), algorithm.greedy_action(obs),
                               rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_load_swaps_in_newer_weights(algo):
    algorithm = trained(algo, updates=1)
    policy = Policy.from_weights(algorithm.weights_message(1))
    obs = observations()
    before = policy.act(obs, "greedy", np.random.default_rng(0))
    for step in range(3):
        algorithm.update(make_batch(step))
    policy.load(algorithm.weights_message(2))
    after = policy.act(obs, "greedy", np.random.default_rng(0))
    assert policy.version == 2 and not np.array_equal(before, after)
    np.testing.assert_allclose(after, algorithm.greedy_action(obs), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_explore_and_greedy(algo):
    policy = Policy.from_weights(trained(algo).weights_message(0))
    obs = observations()
    greedy = policy.act(obs, "greedy", np.random.default_rng(0))
    explore = policy.act(obs, "explore", np.random.default_rng(0))
    for actions in (greedy, explore):
        assert actions.shape == (K, ACT_DIM) and actions.dtype == np.float32
        assert np.all(np.abs(actions) <= 1.0)
    assert not np.allclose(greedy, explore)
    np.testing.assert_array_equal(greedy, policy.act(obs, "greedy", np.random.default_rng(5)))  # no randomness
    np.testing.assert_array_equal(explore, policy.act(obs, "explore", np.random.default_rng(0)))  # seeded stream
    if algo != "sac":  # Gaussian noise of std exploration_noise around the greedy action
        spread = np.std(policy.act(np.repeat(obs[:1], 4000, 0), "explore", np.random.default_rng(1)), axis=0)
        assert np.all(np.abs(spread - 0.1) < 0.02) or np.any(np.abs(greedy[0]) > 0.8)
    with pytest.raises(ValueError, match="mode"):
        policy.act(obs, "random", np.random.default_rng(0))


def test_policy_rebuilds_for_another_architecture_and_leaves_threads_alone():
    torch.set_num_threads(1)
    policy = Policy.from_weights(trained("td3").weights_message(1))
    sac = trained("sac")
    policy.load(sac.weights_message(2))
    obs = observations(1)
    assert policy.algo == "sac"
    np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), sac.greedy_action(obs), atol=1e-6)
    assert torch.get_num_threads() == 1


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("hidden", [(8,), (16, 12, 8)])
def test_the_numpy_policy_is_the_torch_network(algo, hidden):
    """The actors' numpy forward pass against the learner's torch module, greedy and exploring alike."""
    assert actor_shapes(algo, OBS_DIM, ACT_DIM, hidden) == {
        name: tuple(t.shape) for name, t in build_actor(algo, OBS_DIM, ACT_DIM, hidden).state_dict().items()}
    msg = make_algorithm(algo_config(algo, "small", hidden=hidden, seed=3)).weights_message(1)
    policy = Policy.from_weights(msg)
    network = policy.torch_network()
    obs = observations(7)
    with torch.inference_mode():
        greedy = network.greedy(torch.from_numpy(obs)).numpy()
        out = network(torch.from_numpy(obs))
    np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), greedy, rtol=1e-5, atol=1e-6)
    noise = np.random.default_rng(4).standard_normal((K, ACT_DIM), dtype=np.float32)
    if algo == "sac":  # tanh(mean + std * noise), the noise drawn from the actor's own stream
        expected = np.tanh(out[0].numpy() + np.exp(out[1].numpy()) * noise)
    else:
        expected = np.clip(out.numpy() + noise * np.float32(msg.meta["exploration_noise"]), -1, 1)
    np.testing.assert_allclose(policy.act(obs, "explore", np.random.default_rng(4)), expected, rtol=1e-5, atol=1e-6)
    assert all(not array.flags.writeable for array in policy.state.values())  # its own frozen copy
    msg.state[next(iter(msg.state))][...] = 0.0  # the message's arrays reused by the caller: the policy keeps its own
    np.testing.assert_allclose(policy.act(obs, "greedy", np.random.default_rng(0)), greedy, rtol=1e-5, atol=1e-6)


def test_an_actor_process_never_imports_torch():
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "import zenav.actors.actor, zenav.deploy.roles.processes, zenav.deploy.transport.zenoh\n"
            "from zenav.actors.policy import Policy, actor_shapes\n"
            "from zenav.common.types import WeightsMessage\n"
            "rng = np.random.default_rng(0)\n"
            "state = {k: rng.standard_normal(s).astype(np.float32) for k, s in actor_shapes('sac', 25, 2, (16, 16)).items()}\n"
            "meta = {'algo': 'sac', 'obs_dim': 25, 'act_dim': 2, 'hidden': [16, 16]}\n"
            "policy = Policy.from_weights(WeightsMessage(1, state, meta))\n"
            "zenav.deploy.roles.processes.limit_blas_threads(1)\n"
            "assert policy.act(np.zeros((4, 25), np.float32), 'explore', rng).shape == (4, 2)\n"
            "print('torch' in sys.modules)\n")  # fmt: skip
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_zenav_trains_supervisor_and_the_children_it_spawns_load_without_torch():
    """A spawned actor unpickles its target from the supervisor's module, so that module (and the CLI, the
    spawn's main module) must not import torch: it cost every actor start, and every restart, seconds."""
    import subprocess
    import sys

    code = "import sys, zenav.deploy.cli, zenav.deploy.roles.supervisor\nprint('torch' in sys.modules)\n"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_a_policy_without_weights_says_so():
    with pytest.raises(RuntimeError, match="no weights"):
        Policy("sac", OBS_DIM, ACT_DIM, HIDDEN, 0.1).act(observations(), "greedy", np.random.default_rng(0))


def test_policy_rejects_bad_weights():
    msg = trained("td3").weights_message(1)
    with pytest.raises(ValueError, match="meta"):
        Policy.from_weights(msg._replace(meta={"algo": "td3"}))
    state = dict(msg.state)
    state.pop(next(iter(state)))
    with pytest.raises(ValueError, match="fit"):
        Policy.from_weights(msg._replace(state=state))


def test_uniform_warm_up_actions():
    policy = Policy.from_weights(trained("sac").weights_message(0))
    actions = policy.uniform(K, np.random.default_rng(0))
    assert actions.shape == (K, ACT_DIM) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0) and actions.min() < -0.9 and actions.max() > 0.9
    np.testing.assert_array_equal(actions, uniform_actions(K, ACT_DIM, np.random.default_rng(0)))


@pytest.mark.parametrize("algo", ALGOS)
def test_bf16_autocast_keeps_outputs_in_fp32(algo):
    """Q-values and action means leave their networks in fp32, so bf16 rounding never hits the TD error."""
    critic, actor = build_critic(algo, OBS_DIM, ACT_DIM, HIDDEN), build_actor(algo, OBS_DIM, ACT_DIM, HIDDEN)
    with torch.no_grad():
        critic.biases[-1].fill_(150.0)  # Q of order 100: bf16 would round it to steps of 0.5
    obs, actions = torch.randn(16, OBS_DIM), torch.rand(16, ACT_DIM) * 2 - 1
    with torch.autocast("cpu", torch.bfloat16):
        q_values, greedy = critic(obs, actions), actor.greedy(obs)
    assert q_values.dtype == torch.float32 and greedy.dtype == torch.float32
    torch.testing.assert_close(q_values, critic(obs, actions), atol=0.05, rtol=0)
    assert not torch.all(torch.remainder(q_values, 0.125) == 0)  # not bf16-rounded values

"""Actor and critic networks shared by the learner and the actors (paper §4.1, Table 1).

- `GaussianActor` (SAC): ReLU trunk, mean and log-std heads, tanh-squashed samples with the
  tanh change-of-variables correction in the log-probability.
- `DeterministicActor` (TD3, DDPG): ReLU trunk, tanh output.
- `FusedCritic`: N Q-networks evaluated as ONE batched network (weights stacked along a
  leading critic axis, one `torch.baddbmm` per layer), so SAC's and TD3's twin critics cost one
  kernel per layer instead of two. DDPG builds it with N = 1. Optionally with layer norm after
  each hidden layer (`AlgoConfig.critic_layer_norm`; off in the paper).

Actions are normalised to [-1, 1] (the env scales them to v and w), so no action rescaling here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from zenav.common.types import LOG_STD_MAX, LOG_STD_MIN  # noqa: F401 (SAC's log-std bounds, shared with actors/policy.py)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None = None) -> nn.Sequential:
    """Linear+ReLU layers of the given widths, then a plain Linear to `out_dim` if given."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    if out_dim is not None:
        layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def full_precision(layer: nn.Module, features: torch.Tensor) -> torch.Tensor:
    """Apply an output layer in fp32 even under bf16 autocast.

    Q-values of order 100 (goal reward 200) would be rounded to steps of about 0.5 in bf16, below
    the TD errors being learned; the output layers are tiny, so fp32 there costs nothing.
    """
    with torch.autocast(features.device.type, enabled=False):
        return layer(features.float())


class DeterministicActor(nn.Module):
    """TD3/DDPG policy: obs -> hidden ReLU layers -> tanh action in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, hidden)
        self.fc_mu = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(full_precision(self.fc_mu, self.trunk(obs)))

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward(obs)


class GaussianActor(nn.Module):
    """SAC policy: a tanh-squashed diagonal Gaussian with state-dependent mean and log-std."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, hidden)
        self.fc_mean = nn.Linear(hidden[-1], act_dim)
        self.fc_logstd = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of the pre-squash Gaussian, log-std smoothly bounded to [LOG_STD_MIN, LOG_STD_MAX]."""
        features = self.trunk(obs)
        mean = full_precision(self.fc_mean, features)
        log_std = torch.tanh(full_precision(self.fc_logstd, features))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1.0)
        return mean, log_std

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised squashed sample and its log-probability (B,), tanh-corrected."""
        mean, log_std = self.forward(obs)  # fp32 even under bf16 autocast, as is the log-prob below
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        return squash(mean, log_std, noise)

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.forward(obs)[0])


def squash(mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """tanh(mean + std * noise) and its log-probability under the squashed Gaussian."""
    pre_tanh = mean + log_std.exp() * noise
    action = torch.tanh(pre_tanh)
    gaussian_log_prob = -0.5 * noise.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
    # change of variables: log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), numerically stable
    log_det = 2.0 * (math.log(2.0) - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))
    return action, (gaussian_log_prob - log_det).sum(-1)


class FusedCritic(nn.Module):
    """`n_critics` Q(s, a) networks as one batched network: forward returns (n_critics, B).

    Layer i holds `weights[i]` of shape (n_critics, d_in, d_out) and `biases[i]` (n_critics, 1,
    d_out); each critic is initialised like its own nn.Linear stack would be.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], n_critics: int = 2,
                 layer_norm: bool = False) -> None:
        super().__init__()
        self.n_critics = n_critics
        self.layer_norm = layer_norm
        dims = [obs_dim + act_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per critic
            self.weights.append(nn.Parameter(torch.empty(n_critics, d_in, d_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n_critics, 1, d_out).uniform_(-bound, bound)))
        # layer norm's per-critic gain and shift after each hidden layer, before the ReLU (as in
        # RLPD and BRO); the gain starts at 1 and the shift at 0, like nn.LayerNorm
        self.norm_gains = nn.ParameterList([nn.Parameter(torch.ones(n_critics, 1, d)) for d in hidden] if layer_norm else [])
        self.norm_shifts = nn.ParameterList([nn.Parameter(torch.zeros(n_critics, 1, d)) for d in hidden] if layer_norm else [])

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, first_only: bool = False) -> torch.Tensor:
        """Q-values (n_critics, B) in fp32; with `first_only`, only critic 1's, as (1, B) (TD3's actor loss)."""
        n = 1 if first_only else self.n_critics
        x = torch.cat([obs, actions], dim=-1)
        h = x.unsqueeze(0).expand(n, *x.shape)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            if first_only:  # a slice only when needed: its backward costs a full-size zero fill
                weight, bias = weight[:1], bias[:1]
            if i < last and self.layer_norm:
                gain, shift = self.norm_gains[i], self.norm_shifts[i]
                if first_only:
                    gain, shift = gain[:1], shift[:1]
                h = torch.baddbmm(bias, h, weight)
                h = torch.relu(torch.addcmul(shift, nn.functional.layer_norm(h, h.shape[-1:]), gain))
            elif i < last:
                h = torch.relu(torch.baddbmm(bias, h, weight))
            else:  # the Q output in fp32, as a multiply and a sum over the last hidden layer
                # (a batched matmul with one output column ran ~7x slower than the same FLOPs: 45 us)
                with torch.autocast(h.device.type, enabled=False):
                    h = (h.float() * weight.transpose(1, 2)).sum(-1) + bias.squeeze(-1)
        return h


def build_actor(algo: str, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> GaussianActor | DeterministicActor:
    """The actor network of `algo`: Gaussian for SAC, deterministic for TD3 and DDPG."""
    if algo == "sac":
        return GaussianActor(obs_dim, act_dim, hidden)
    if algo in ("td3", "ddpg"):
        return DeterministicActor(obs_dim, act_dim, hidden)
    raise ValueError(f"unknown algo {algo!r}; valid: sac, td3, ddpg")


def build_critic(algo: str, obs_dim: int, act_dim: int, hidden: Sequence[int], layer_norm: bool = False) -> FusedCritic:
    """Twin fused critics for SAC and TD3, a single one for DDPG (with layer norm in the hidden layers if asked)."""
    if algo not in ("sac", "td3", "ddpg"):
        raise ValueError(f"unknown algo {algo!r}; valid: sac, td3, ddpg")
    return FusedCritic(obs_dim, act_dim, hidden, n_critics=1 if algo == "ddpg" else 2, layer_norm=layer_norm)

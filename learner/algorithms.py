"""SAC, TD3 and DDPG updates (paper §3.4, Table 1), one straight-line `update` per algorithm.

Names follow CleanRL (`qf1_target`, `next_q_value`, `terminations`) so the three diff cleanly.
DDPG is TD3 with its tricks off (Stable-Baselines3's `ddpg.py`): one critic, no target-policy
smoothing, no delay; `algo_config("ddpg")` sets those values and `DDPG` reuses `TD3.update`.

Bootstrapping uses `terminations` only: a truncated transition still bootstraps from its real
next observation (the replay sample carries no truncation flag on purpose).

Two options of AlgoConfig (off in the paper profile; prioritized replay on for the small profile's SAC): n-step returns (`n_step`), where a sample carries a
discount per row (gamma^m of an m-step row) that replaces gamma in the target; and prioritized
replay (`prioritized`), where it carries importance weights that weight each row's squared TD
error in the critic loss, and `update` returns the rows' new |TD error| as "td_errors". A sample
without those fields takes exactly the one-step, unweighted path of before.

Speed levers (measured by `zenav bench learner`): the twin critics are one fused batched
network (`common.networks.FusedCritic`); Adam is the fused kernel; each network runs once per
input per step; actor losses backpropagate into the actor's parameters only (`backward(inputs=)`)
rather than computing critic weight gradients that would be thrown away; optional bf16 autocast
for matmuls with fp32 master weights and fp32 losses; gradients are freed with set_to_none; with
`AlgoConfig.compile`, each loss computation (`_critic_graph`, `_actor_graph`: pure functions of
their tensors, the update's random draws made before them) runs as a `torch.compile`d graph.

Every random draw of an update (SAC's samples, TD3's smoothing noise) comes from the
algorithm's own torch.Generator, seeded from `AlgoConfig.seed` and saved in `state_dict`, so a
resumed run continues bit-for-bit and the global torch RNG is never touched.
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import logging
import math
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from typing import Any

import numpy as np
import torch
from torch import nn

from zenav.common.networks import DeterministicActor, FusedCritic, GaussianActor, build_actor, build_critic, squash
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample, WeightsMessage
from zenav.learner.config import AlgoConfig
from zenav.learner.split import PolicyStep, load_policy_state, policy_state


log = logging.getLogger("zenav.learner")

_CORE_FIELDS = ("obs", "actions", "rewards", "next_obs", "terminations")
"""The ReplaySample fields every batch has (the others are None unless n-step or prioritized replay is on)."""


class BadBatchError(ValueError):
    """A replay batch with NaN/inf values or wrong shapes; the update is refused before any change."""


class DivergenceError(RuntimeError):
    """A loss became NaN or inf: training has diverged (raised before that loss's optimiser step)."""


@torch.no_grad()
def polyak_update(target: Iterable[torch.Tensor], online: Iterable[torch.Tensor], tau: float) -> None:
    """target <- target + tau * (online - target), in one foreach kernel.

    Under no_grad: the online parameters require grad, so outside it autograd records the in-place
    lerp and chains every update's node onto the target tensors, a graph that grows without end
    (measured: ~5.4 KB of learner RSS per SAC update, 18.7 MB/min in a two-core run)."""
    torch._foreach_lerp_(list(target), list(online), tau)


def make_optimizer(params: Iterable[torch.Tensor], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one kernel for all parameters; supported on CPU and CUDA)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def adam_step_scalar(optimizer: torch.optim.Adam, param: torch.Tensor, grad: float) -> None:
    """One Adam step on the one-element `param` with gradient `grad`, in Python floats, on `optimizer`'s
    own state (its `step`, `exp_avg`, `exp_avg_sq`, created as Adam creates them), so its state dict,
    its checkpoints and a later `optimizer.step()` go on from it unchanged.

    Adam's arithmetic (PyTorch's, without weight decay, amsgrad or maximize): m = b1 m + (1 - b1) g,
    v = b2 v + (1 - b2) g^2, p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps). For SAC's
    temperature, a scalar, `optimizer.step()` is almost all fixed overhead: the temperature's step, its
    loss included, took 214 us with it and 63 us with this (one thread, seven interleaved windows of
    2 000 steps, 2026-12-25). The results equal torch's float32 kernel's to float32 rounding (this
    computes in float64).
    """
    groups = optimizer.param_groups
    if len(groups) != 1 or len(groups[0]["params"]) != 1 or groups[0]["params"][0] is not param or param.numel() != 1:
        raise ValueError("adam_step_scalar takes an optimiser of one group holding only the one-element param")
    group = groups[0]
    if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
        raise ValueError("adam_step_scalar does Adam without weight decay, amsgrad or maximize")
    state = optimizer.state[param]
    if not state:  # as Adam's first step makes them (a float32 step tensor for the fused kernel)
        state["step"] = torch.zeros((), dtype=torch.float32, device=param.device)
        state["exp_avg"] = torch.zeros_like(param, memory_format=torch.preserve_format)
        state["exp_avg_sq"] = torch.zeros_like(param, memory_format=torch.preserve_format)
    beta1, beta2 = group["betas"]
    lr, eps = float(group["lr"]), group["eps"]
    step = state["step"].item() + 1
    m = beta1 * state["exp_avg"].item() + (1 - beta1) * grad
    v = beta2 * state["exp_avg_sq"].item() + (1 - beta2) * grad * grad
    value = param.item() - lr / (1 - beta1 ** step) * m / (math.sqrt(v) / math.sqrt(1 - beta2 ** step) + eps)
    with torch.no_grad():
        state["step"].fill_(step)
        state["exp_avg"].fill_(m)
        state["exp_avg_sq"].fill_(v)
        param.fill_(value)


def flush_denormals() -> None:
    """Flush denormal floats to zero on this thread (FTZ/DAZ); values above 1.2e-38 are unchanged.

    Adam's moments for weights with zero gradients (dead ReLU units) decay geometrically through the
    denormal range, and x86 computes on denormals very slowly: 19% of a 30k-env-step SAC checkpoint's
    optimizer state was denormal and its update ran at 31 instead of 50 per second. The setting is
    per thread and OpenMP workers inherit it when they are created, so a learner process calls this
    before its first torch operation; `Algorithm` also calls it, which covers the calling thread.
    """
    torch.set_flush_denormal(True)


class _Graph:
    """`fn` as a `torch.compile`d graph (`enabled`), else `fn` itself.

    `fn` must be a pure function of its arguments (no random draws, no optimiser steps), so that
    when compiling fails (no C++ compiler, an unsupported operator) the same call can be made again
    eagerly: it is, with one warning, and `fn` stays eager from then on. An error of the computation
    itself is raised again by that eager call, as it would have been without compiling."""

    def __init__(self, fn: Callable[..., Any], enabled: bool, name: str) -> None:
        self.fn = fn
        self.name = name
        self.compiled: Callable[..., Any] | None = None
        if enabled:
            import torch._inductor.config as inductor_config
            inductor_config.compile_threads = 1  # compile in this process: no worker pool to outlive it
            self.compiled = torch.compile(fn, dynamic=False)

    def __call__(self, *args: Any) -> Any:
        if self.compiled is not None:
            try:
                return self.compiled(*args)
            except Exception as err:  # noqa: BLE001 - any failure to compile: the eager call below decides
                log.warning("torch.compile of %s failed, running it eagerly from now on: %s: %s",
                            self.name, type(err).__name__, str(err).splitlines()[0] if str(err) else "")
                self.compiled = None
        return self.fn(*args)


def _resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("AlgoConfig.device is 'cuda' but torch.cuda.is_available() is False; use device='cpu'")
    return torch.device(name)


def _check_finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise DivergenceError(f"{name} is {value}: training diverged (check reward scale and learning rates)")
    return value


class Algorithm:
    """What the learner drives: `update(batch)` repeatedly; `weights_message(v)` to publish the actor.

    Call order: `make_algorithm(cfg)`, optionally `load_state_dict(saved)`, then any mix of
    `update`, `weights_message`, `greedy_action` and `state_dict`.
    """

    name: str = ""
    config: AlgoConfig
    num_updates: int

    def __init__(self, cfg: AlgoConfig, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        if cfg.algo != self.name:
            raise ValueError(f"{type(self).__name__} needs AlgoConfig(algo={self.name!r}), got {cfg.algo!r}")
        self.config = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.device = _resolve_device(cfg.device)
        if self.device.type == "cpu":
            flush_denormals()
        self.num_updates = 0
        with torch.random.fork_rng(devices=[]):  # seeded init that leaves the global RNG as it was
            torch.manual_seed(cfg.seed)
            self.actor: GaussianActor | DeterministicActor = build_actor(cfg.algo, obs_dim, act_dim, cfg.hidden)
            self.qf: FusedCritic = build_critic(cfg.algo, obs_dim, act_dim, cfg.hidden, cfg.critic_layer_norm)
        self.actor.to(self.device)
        self.qf.to(self.device)
        self.qf_target = _frozen_copy(self.qf)
        # the delivered policy when policy_average > 0: a Polyak average of the actor's iterates
        self.actor_average = _frozen_copy(self.actor) if cfg.policy_average > 0 else None
        self.actor_optimizer = make_optimizer(self.actor.parameters(), cfg.actor_lr)
        self.qf_optimizer = make_optimizer(self.qf.parameters(), cfg.critic_lr)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed + 1)

    # -- the update ---------------------------------------------------------------------------

    def update(self, batch: ReplaySample) -> dict[str, Any]:
        """One gradient step on a numpy batch; returns scalar metrics, and for a batch with importance
        weights (prioritized replay) also "td_errors": the (B,) float32 numpy |TD error| per row, the
        new priorities (the mean over the critics of |Q_i(s, a) - target|)."""
        raise NotImplementedError

    def _autocast(self) -> AbstractContextManager[Any]:
        """bf16 matmuls when configured; a fresh context per phase, since autocast caches weight casts."""
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16)

    def _tensors(self, batch: ReplaySample) -> tuple[torch.Tensor, ...]:
        """The batch's five core fields as float32 tensors on the device, after shape and NaN/inf checks."""
        arrays = {name: np.asarray(getattr(batch, name), dtype=np.float32) for name in _CORE_FIELDS}
        size = arrays["rewards"].shape[0] if arrays["rewards"].ndim == 1 else -1
        expected = {"obs": (size, self.obs_dim), "actions": (size, self.act_dim), "rewards": (size,),
                    "next_obs": (size, self.obs_dim), "terminations": (size,)}
        for name, shape in expected.items():
            if arrays[name].shape != shape or size < 1:
                raise BadBatchError(f"replay batch field {name} has shape {arrays[name].shape}, expected {shape}")
            if not np.isfinite(arrays[name]).all():
                raise BadBatchError(f"replay batch field {name} contains NaN or inf; update refused")
        return tuple(torch.from_numpy(arrays[name]).to(self.device) for name in _CORE_FIELDS)

    def _optional(self, batch: ReplaySample) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(discounts, weights) as (B,) tensors, each None where the batch has none; BadBatchError if malformed."""
        size = np.shape(batch.rewards)[0]
        tensors: list[torch.Tensor | None] = []
        for name in ("discounts", "weights"):
            value = getattr(batch, name, None)
            if value is None:
                tensors.append(None)
                continue
            array = np.asarray(value, dtype=np.float32)
            if array.shape != (size,) or not np.isfinite(array).all():
                raise BadBatchError(f"replay batch field {name} has shape {array.shape} or holds NaN/inf; update refused")
            tensors.append(torch.from_numpy(array).to(self.device))
        return tensors[0], tensors[1]

    def _target(self, rewards: torch.Tensor, terminations: torch.Tensor, discounts: torch.Tensor | None,
                next_value: torch.Tensor) -> torch.Tensor:
        """r + discount * (1 - terminated) * next_value: gamma^m per row for n-step rows, else gamma."""
        if discounts is None:  # the one-step target exactly as before n-step returns existed
            return rewards + (1.0 - terminations) * self.config.gamma * next_value
        return rewards + discounts * (1.0 - terminations) * next_value

    @staticmethod
    def _critic_loss(qf_a_values: torch.Tensor, next_q_value: torch.Tensor,
                     weights: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The summed per-critic MSE (importance-weighted per row under prioritized replay), the Q-values
        (detached, for the metrics) and, under prioritized replay, the new priorities |TD error| (mean
        over the critics, (B,))."""
        td = qf_a_values - next_q_value  # (n_critics, B)
        if weights is None:
            return td.pow(2).mean(dim=1).sum(), qf_a_values.detach(), None  # qf1_loss + qf2_loss
        return (td.pow(2) * weights).mean(dim=1).sum(), qf_a_values.detach(), td.detach().abs().mean(dim=0)

    @staticmethod
    def _critic_metrics(name: str, loss: torch.Tensor, qf_a_values: torch.Tensor,
                        td_errors: torch.Tensor | None) -> dict[str, Any]:
        """critic_loss (checked finite), q_mean and, under prioritized replay, td_errors as numpy."""
        metrics: dict[str, Any] = {"critic_loss": _check_finite(f"{name} critic loss", loss.item()),
                                   "q_mean": qf_a_values.mean().item()}
        if td_errors is not None:
            metrics["td_errors"] = td_errors.cpu().numpy()
        return metrics

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: list[torch.Tensor]) -> None:
        """Backpropagate `loss` into `params` only and take one optimiser step."""
        optimizer.zero_grad(set_to_none=True)
        loss.backward(inputs=params)
        optimizer.step()

    def _anneal_rates(self) -> float:
        """Every optimiser's learning rate for this update under `lr_anneal_updates` (its scale, 1.0 when off)."""
        scale = self.config.lr_scale(self.num_updates)
        if self.config.lr_anneal_updates:
            self.scale_rates(scale)
        return scale

    def _scale_metric(self, scale: float) -> dict[str, float]:
        """The update's "lr_scale" metric, where the rates anneal."""
        return {"lr_scale": scale} if self.config.lr_anneal_updates else {}

    def scale_rates(self, scale: float) -> None:
        """Set every optimiser's learning rate to its config's value times `scale`."""
        rates = self._learning_rates()
        for name, optimizer in self._optimizers().items():
            for group in optimizer.param_groups:
                group["lr"] = rates[name] * scale

    def close(self) -> None:
        """Release what the algorithm started (SAC's policy process or thread); a no-op for the others."""

    def _actor_stepped(self) -> None:
        """After every actor optimiser step: move the averaged actor towards it (policy_average)."""
        if self.actor_average is not None:
            polyak_update(self.actor_average.parameters(), self.actor.parameters(), self.config.policy_average)

    # -- acting and publishing ------------------------------------------------------------------

    def greedy_action(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (K, act_dim) float32 for observations (K, obs_dim) (or one (obs_dim,))."""
        obs_array = np.asarray(obs, dtype=np.float32)
        with torch.inference_mode():
            actions = self.actor.greedy(torch.from_numpy(obs_array.reshape(-1, self.obs_dim)).to(self.device))
        return actions.float().cpu().numpy().reshape(*obs_array.shape[:-1], self.act_dim)

    def weights_message(self, version: int, delivered: bool = False) -> WeightsMessage:
        """The actor network as flat float32 numpy arrays, with the meta that `Policy.from_weights` needs.

        `delivered`: the policy the run delivers instead of the one the actors explore with, which
        differ only under policy_average (then the averaged actor)."""
        actor = self.actor_average if delivered and self.actor_average is not None else self.actor
        state = {name: tensor.detach().float().cpu().numpy().copy() for name, tensor in actor.state_dict().items()}
        meta = {"algo": self.name, "profile": self.config.profile, "hidden": list(self.config.hidden),
                "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "exploration_noise": self.config.exploration_noise, "num_updates": self.num_updates,
                # actors compute n-step returns with these (an actor that never saw the config does it right)
                "n_step": self.config.n_step, "gamma": self.config.gamma}
        return WeightsMessage(version=int(version), state=state, meta=meta)

    # -- checkpoints ----------------------------------------------------------------------------

    def _modules(self) -> dict[str, nn.Module]:
        modules = {"actor": self.actor, "qf": self.qf, "qf_target": self.qf_target}
        if self.actor_average is not None:
            modules["actor_average"] = self.actor_average
        return modules

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_optimizer": self.actor_optimizer, "qf_optimizer": self.qf_optimizer}

    def _learning_rates(self) -> dict[str, float]:
        return {"actor_optimizer": self.config.actor_lr, "qf_optimizer": self.config.critic_lr}  # type: ignore[dict-item]

    def state_dict(self) -> dict[str, Any]:
        """A deep copy of everything needed to resume bit-for-bit (torch.save-able)."""
        state: dict[str, Any] = {
            "algo": self.name, "config": dataclasses.asdict(self.config),
            "obs_dim": self.obs_dim, "act_dim": self.act_dim, "num_updates": self.num_updates,
            "rng_state": self.generator.get_state(),
        }
        state.update({name: module.state_dict() for name, module in self._modules().items()})
        state.update({name: optimizer.state_dict() for name, optimizer in self._optimizers().items()})
        return copy.deepcopy(state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()` output; ValueError if it is another algorithm's or has other shapes.

        Learning rates come from this algorithm's config (so a resumed run may change them), annealed
        to the saved update count under `lr_anneal_updates`.
        """
        saved_algo = state.get("algo")
        if saved_algo != self.name:
            raise ValueError(f"checkpoint holds a {saved_algo!r} learner state, this learner is {self.name!r}")
        saved_config = state.get("config", {})
        saved_shape = (tuple(saved_config.get("hidden", ())), state.get("obs_dim"), state.get("act_dim"))
        own_shape = (tuple(self.config.hidden), self.obs_dim, self.act_dim)  # type: ignore[arg-type]
        if saved_shape != own_shape:
            raise ValueError(f"checkpoint networks (hidden, obs_dim, act_dim) = {saved_shape} do not match "
                             f"this learner's {own_shape}")
        saved_norm = bool(saved_config.get("critic_layer_norm", False))
        if saved_norm != self.config.critic_layer_norm:
            raise ValueError(f"checkpoint critics have critic_layer_norm={saved_norm}, this learner's "
                             f"{self.config.critic_layer_norm}")
        optional = {"actor_average"}  # a run that turns averaging on starts its average from the saved actor
        missing = [key for key in (*self._modules(), *self._optimizers(), "num_updates", "rng_state")
                   if key not in state and key not in optional]
        if missing:
            raise ValueError(f"checkpoint lacks {', '.join(missing)}")
        state = copy.deepcopy(state)
        for name, module in self._modules().items():
            module.load_state_dict(state[name] if name in state else state["actor"])
        for name, optimizer in self._optimizers().items():
            optimizer.load_state_dict(state[name])
        self.num_updates = int(state["num_updates"])
        self.scale_rates(self.config.lr_scale(self.num_updates))  # this config's rates, at the saved update count
        self.generator.set_state(state["rng_state"])


@torch.no_grad()
def _copy_parameters(target: nn.Module, source: nn.Module) -> None:
    """target's parameters and buffers <- source's, in one foreach kernel (the two are copies of one network)."""
    torch._foreach_copy_([*target.parameters(), *target.buffers()], [*source.parameters(), *source.buffers()])


def _frozen_copy(module: nn.Module) -> nn.Module:
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class SAC(Algorithm):
    """Soft Actor-Critic: twin critics, squashed-Gaussian actor, auto-tuned temperature (paper eq. 14-16)."""

    name = "sac"
    actor: GaussianActor

    def __init__(self, cfg: AlgoConfig, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        super().__init__(cfg, obs_dim, act_dim)
        self.log_alpha = torch.tensor(math.log(cfg.initial_alpha), device=self.device, requires_grad=True)
        self.alpha_optimizer = make_optimizer([self.log_alpha], cfg.alpha_lr)
        self._critic_graph = _Graph(self._critic_losses, cfg.compile, "SAC's critic loss")
        self._actor_graph = _Graph(self._actor_losses, cfg.compile, "SAC's actor loss")
        self._worker: concurrent.futures.ThreadPoolExecutor | None = None
        self._policy: PolicyStep | None = None
        if cfg.parallel_update or cfg.split_update:
            # the actor's branch draws from a generator of its own, so the two branches' draws do not race
            self.actor_generator = torch.Generator(device=self.device)
            self.actor_generator.manual_seed(cfg.seed + 2)
        if cfg.split_update:  # started now, so its start-up (importing torch) overlaps the learner's warm-up
            self._policy = PolicyStep(cfg, obs_dim, act_dim, self.actor, self.qf)
        if cfg.parallel_update:
            self._qf_view = _frozen_copy(self.qf)  # the critics as the step began, for the actor's branch
            self._actor_view = _frozen_copy(self.actor)  # the actor as the step began, for the critics' target
            self._worker = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="sac-actor-branch", initializer=flush_denormals)

    def update(self, batch: ReplaySample) -> dict[str, Any]:
        obs, actions, rewards, next_obs, terminations = self._tensors(batch)
        discounts, weights = self._optional(batch)
        scale = self._anneal_rates()
        if self._policy is not None:
            return self._split_update(obs, actions, rewards, next_obs, terminations, discounts, weights, scale)
        alpha = self.log_alpha.detach().exp()
        if self._worker is None:
            # the critics first, then the actor against the just-updated critics (SB3's and CleanRL's order)
            critic = self._critic_step(self.actor, obs, actions, rewards, next_obs, terminations, discounts, weights,
                                       alpha)
            actor = self._actor_step(self.qf, self.generator, obs, alpha)
        else:
            # both branches from the parameters the step began with: each reads the other's networks
            # through a copy taken here, so neither sees the other's optimiser step half done
            _copy_parameters(self._qf_view, self.qf)
            _copy_parameters(self._actor_view, self.actor)
            future = self._worker.submit(self._actor_step, self._qf_view, self.actor_generator, obs, alpha)
            try:
                critic = self._critic_step(self._actor_view, obs, actions, rewards, next_obs, terminations,
                                           discounts, weights, alpha)
            except BaseException:
                concurrent.futures.wait([future])  # no branch may still be running once update has returned
                raise
            actor = future.result()
        polyak_update(self.qf_target.parameters(), self.qf.parameters(), self.config.tau)
        return {**critic, **actor, **self._scale_metric(scale)}

    def _split_update(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, next_obs: torch.Tensor,
                      terminations: torch.Tensor, discounts: torch.Tensor | None,
                      weights: torch.Tensor | None, scale: float) -> dict[str, Any]:
        """The critics' step here, the actor's and temperature's in the policy process (learner/split.py),
        which sets its rates to the same `scale` for this batch."""
        policy = self._policy
        assert policy is not None
        if not policy.loaded:
            policy.load(self._policy_state(), self.actor, self.qf)
        policy.pull(self.actor, self.log_alpha)
        self._actor_stepped()  # the delivered average follows the actor once per update, as in the sequential step
        policy.submit(obs, scale)
        critic = self._critic_step(self.actor, obs, actions, rewards, next_obs, terminations, discounts, weights,
                                   self.log_alpha.detach().exp())
        policy.push(self.qf)
        polyak_update(self.qf_target.parameters(), self.qf.parameters(), self.config.tau)
        return {**critic, **policy.metrics(), **self._scale_metric(scale)}

    def _policy_state(self) -> dict[str, Any]:
        """What the policy process needs from this learner's state: the policy step's, and the critics."""
        return {**policy_state(self, self.actor_generator), "qf": self.qf.state_dict()}

    def _take_policy_state(self) -> None:
        """The policy process's actor, optimiser, temperature and generator states, into this learner's."""
        assert self._policy is not None
        if self._policy.loaded:  # else it holds nothing newer than this learner's own state
            load_policy_state(self, self.actor_generator, self._policy.state())

    def close(self) -> None:
        if self._policy is not None:
            self._policy.close()
        if self._worker is not None:
            self._worker.shutdown(wait=True)

    def _critic_step(self, actor: nn.Module, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                     next_obs: torch.Tensor, terminations: torch.Tensor, discounts: torch.Tensor | None,
                     weights: torch.Tensor | None, alpha: torch.Tensor) -> dict[str, Any]:
        """The critics' step: soft Bellman residual (eq. 15) against the min of the twin targets, the next
        actions drawn from `actor` with the algorithm's generator."""
        # the draw `actor.sample` makes, made here so that the loss below is a pure function
        noise = torch.randn((obs.shape[0], self.act_dim), generator=self.generator, device=self.device)
        qf_loss, qf_a_values, td_errors = self._critic_graph(actor, obs, actions, rewards, next_obs, terminations,
                                                             discounts, weights, alpha, noise)
        metrics = self._critic_metrics("SAC", qf_loss, qf_a_values, td_errors)
        self._step(self.qf_optimizer, qf_loss, list(self.qf.parameters()))
        self.num_updates += 1
        return metrics

    def _critic_losses(self, actor: nn.Module, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                       next_obs: torch.Tensor, terminations: torch.Tensor, discounts: torch.Tensor | None,
                       weights: torch.Tensor | None, alpha: torch.Tensor,
                       noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """`_critic_loss` of the critics against their soft target, the next actions `actor`'s squashed
        samples with standard normal `noise` (B, act_dim)."""
        with torch.no_grad(), self._autocast():
            next_state_actions, next_state_log_pi = squash(*actor(next_obs), noise)
            qf_next_target = self.qf_target(next_obs, next_state_actions).float()  # (2, B): qf1_target, qf2_target
            min_qf_next_target = qf_next_target.min(dim=0).values - alpha * next_state_log_pi
            next_q_value = self._target(rewards, terminations, discounts, min_qf_next_target)
        with self._autocast():
            qf_a_values = self.qf(obs, actions).float()  # (2, B): qf1_a_values, qf2_a_values
        return self._critic_loss(qf_a_values, next_q_value, weights)

    def _actor_step(self, qf: nn.Module, generator: torch.Generator, obs: torch.Tensor,
                    alpha: torch.Tensor) -> dict[str, Any]:
        """The actor's step, maximising min Q - alpha * log pi (eq. 16) under the critics `qf`, then the
        temperature's: alpha falls while the entropy -log pi is above the target, rises below it."""
        noise = torch.randn((obs.shape[0], self.act_dim), generator=generator, device=self.device)  # actor.sample's draw
        actor_loss, log_pi = self._actor_graph(qf, obs, alpha, noise)
        actor_loss_value = _check_finite("SAC actor loss", actor_loss.item())
        self._step(self.actor_optimizer, actor_loss, list(self.actor.parameters()))
        self._actor_stepped()

        with torch.no_grad():
            alpha_loss = (-self.log_alpha.exp() * (log_pi + self.config.target_entropy)).mean()
        alpha_loss_value = _check_finite("SAC alpha loss", alpha_loss.item())
        # d alpha_loss / d log_alpha is alpha_loss itself (d exp(x)/dx = exp(x)): no autograd over a scalar
        # graph (462 -> 236 us), and on the CPU Adam's step on the scalar in Python floats (214 -> 63 us,
        # adam_step_scalar); on a GPU the optimiser's own step, whose kernels queue without the scalar step's
        # four reads of device values (the losses' own .item() reads stay, for the divergence check)
        if self.log_alpha.is_cuda:
            self.log_alpha.grad = alpha_loss.reshape(self.log_alpha.shape)
            self.alpha_optimizer.step()
        else:
            adam_step_scalar(self.alpha_optimizer, self.log_alpha, alpha_loss_value)
        return {"actor_loss": actor_loss_value, "alpha": self.log_alpha.exp().item(), "alpha_loss": alpha_loss_value,
                "entropy": -log_pi.mean().item()}

    def _actor_losses(self, qf: nn.Module, obs: torch.Tensor, alpha: torch.Tensor,
                      noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor loss alpha * log pi - min Q under the critics `qf`, the actions squashed samples with
        standard normal `noise`, and log pi (B,)."""
        with self._autocast():
            pi, log_pi = squash(*self.actor(obs), noise)
            qf_pi = qf(obs, pi).float()
        min_qf_pi = qf_pi.min(dim=0).values
        return (alpha * log_pi - min_qf_pi).mean(), log_pi

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {**super()._optimizers(), "alpha_optimizer": self.alpha_optimizer}

    def _learning_rates(self) -> dict[str, float]:
        return {**super()._learning_rates(), "alpha_optimizer": self.config.alpha_lr}

    def state_dict(self) -> dict[str, Any]:
        if self._policy is not None:
            self._take_policy_state()
        state = super().state_dict()
        state["log_alpha"] = self.log_alpha.detach().clone()
        if self._worker is not None or self._policy is not None:
            state["actor_rng_state"] = self.actor_generator.get_state()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "log_alpha" not in state and state.get("algo") == self.name:
            raise ValueError("checkpoint lacks log_alpha")
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if (self._worker is not None or self._policy is not None) and "actor_rng_state" in state:
            self.actor_generator.set_state(state["actor_rng_state"])  # absent: saved by a sequential run
        if self._policy is not None:
            self._policy.loaded = False  # the policy process gets this state before the next update


class TD3(Algorithm):
    """TD3: twin critics, target-policy smoothing (0.2, clip 0.5), actor and targets every 2 critic steps."""

    name = "td3"
    actor: DeterministicActor

    def __init__(self, cfg: AlgoConfig, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        super().__init__(cfg, obs_dim, act_dim)
        self.actor_target = _frozen_copy(self.actor)
        self._critic_graph = _Graph(self._critic_losses, cfg.compile, f"{self.name.upper()}'s critic loss")
        self._actor_graph = _Graph(self._actor_loss, cfg.compile, f"{self.name.upper()}'s actor loss")

    def update(self, batch: ReplaySample) -> dict[str, Any]:
        cfg = self.config
        obs, actions, rewards, next_obs, terminations = self._tensors(batch)
        discounts, weights = self._optional(batch)
        scale = self._anneal_rates()

        # critics: clipped double-Q target (eq. 12-13) with smoothed target actions
        noise = torch.randn(actions.shape, generator=self.generator, device=self.device)
        qf_loss, qf_a_values, td_errors = self._critic_graph(obs, actions, rewards, next_obs, terminations, discounts,
                                                             weights, noise)
        metrics = {**self._critic_metrics(self.name.upper(), qf_loss, qf_a_values, td_errors), **self._scale_metric(scale)}
        self._step(self.qf_optimizer, qf_loss, list(self.qf.parameters()))
        self.num_updates += 1

        # delayed actor (eq. 11: maximise Q1(s, pi(s))) and target updates
        if self.num_updates % cfg.policy_delay == 0:
            actor_loss = self._actor_graph(obs)
            metrics["actor_loss"] = _check_finite(f"{self.name.upper()} actor loss", actor_loss.item())
            self._step(self.actor_optimizer, actor_loss, list(self.actor.parameters()))
            self._actor_stepped()
            polyak_update(self.actor_target.parameters(), self.actor.parameters(), cfg.tau)
            polyak_update(self.qf_target.parameters(), self.qf.parameters(), cfg.tau)
        return metrics

    def _critic_losses(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, next_obs: torch.Tensor,
                       terminations: torch.Tensor, discounts: torch.Tensor | None, weights: torch.Tensor | None,
                       noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """`_critic_loss` against the clipped double-Q target, the target actions smoothed by standard
        normal `noise` (B, act_dim) scaled by policy_noise and clipped to noise_clip."""
        cfg = self.config
        with torch.no_grad(), self._autocast():
            clipped_noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
            next_state_actions = (self.actor_target(next_obs).float() + clipped_noise).clamp(-1.0, 1.0)
            qf_next_target = self.qf_target(next_obs, next_state_actions).float()  # (n, B): qf1_target, qf2_target
            min_qf_next_target = qf_next_target.min(dim=0).values
            next_q_value = self._target(rewards, terminations, discounts, min_qf_next_target)
        with self._autocast():
            qf_a_values = self.qf(obs, actions).float()  # (n, B): qf1_a_values, qf2_a_values
        return self._critic_loss(qf_a_values, next_q_value, weights)

    def _actor_loss(self, obs: torch.Tensor) -> torch.Tensor:
        """-Q1(s, pi(s)), which the step backpropagates into the actor only."""
        with self._autocast():
            return -self.qf(obs, self.actor(obs), first_only=True).float().mean()

    def _modules(self) -> dict[str, nn.Module]:
        return {**super()._modules(), "actor_target": self.actor_target}


class DDPG(TD3):
    """DDPG: TD3's update with one critic, no smoothing noise and no delay (set by `algo_config("ddpg")`)."""

    name = "ddpg"


ALGORITHMS: dict[str, type[Algorithm]] = {"sac": SAC, "td3": TD3, "ddpg": DDPG}


def make_algorithm(cfg: AlgoConfig, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> Algorithm:
    """The learner algorithm that `cfg.algo` names, initialised from `cfg.seed` on `cfg.device`."""
    try:
        cls = ALGORITHMS[cfg.algo]
    except KeyError:
        raise ValueError(f"unknown algo {cfg.algo!r}; valid: {', '.join(ALGORITHMS)}") from None
    return cls(cfg, obs_dim, act_dim)

"""The actor: K simulated robots, a local copy of the policy, and a transition publisher.

It depends only on Protocols (common/types.py): a `WeightSource` for policy weights and a
`TransitionSink` for experience. The same class runs inside `zenav train --transport inproc`
(stepped in turn with the learner) and as its own process over Zenoh (`run`).

n-step returns (Ape-X) are computed here, before publishing, when the learner's weights ask for
n > 1 (meta "n_step" and "gamma", so a remote actor needs no algorithm config): `NStepReturns`.

Call order: `start()` (fetches the first weights, resets the envs), then `step()` as often as
wanted (or `run(stop_event)`), then `close()`.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
from gymnasium.vector import AutoresetMode

from zenav.common.config import from_dict
from zenav.common.env import NavVectorEnv
from zenav.actors.policy import Policy, PolicyLimits, return_settings, uniform_actions
from zenav.common.sim import EnvConfig
from zenav.common.types import ACT_DIM, OBS_DIM, EpisodeSummary, TransitionBatch, TransitionSink, WeightSource

log = logging.getLogger("zenav.actor")


@dataclass
class ActorConfig:
    actor_id: str = "actor-0"
    """Unique name of this actor within the run (used in key expressions)."""
    num_envs: int = 16
    """Robots stepped together by one vector-env call."""
    seed: int = 0
    """Seeds the envs and the exploration noise."""
    steps_per_publish: int = 4
    """Env steps gathered before one transitions frame is published (frame = num_envs x this)."""
    weights_timeout_s: float = 600.0
    """How long `start` waits for a learner to answer with weights."""
    max_env_steps: int | None = None
    """Stop after this many env steps of this actor (None: until stopped)."""
    env: EnvConfig | None = None
    """The env settings; None: take them from the learner's weights (meta "env"), so a remote actor needs no config."""
    max_policy_params: int = 4_000_000
    """Weights whose actor network would have more parameters are refused before anything is built."""
    max_hidden_width: int = 4096
    """... and so are hidden layers wider than this,"""
    max_hidden_layers: int = 8
    """... or more hidden layers than this (docs/THREATS.md)."""

    def policy_limits(self) -> PolicyLimits:
        """What this actor accepts from a weights message: its env's obs/act dims and the size caps."""
        obs_dim = OBS_DIM if self.env is None else self.env.num_sectors + 4
        return PolicyLimits(obs_dim=obs_dim, act_dim=ACT_DIM, max_layers=self.max_hidden_layers,
                            max_width=self.max_hidden_width, max_params=self.max_policy_params)


class _Episodes:
    """Per-robot running sums for the episode summaries."""

    def __init__(self, num_envs: int, terms: tuple[str, ...]) -> None:
        self.terms = terms
        self.returns = np.zeros(num_envs)
        self.term_sums = {name: np.zeros(num_envs) for name in terms}

    def add(self, reward: np.ndarray, info: dict) -> None:
        self.returns += reward
        for name in self.terms:
            self.term_sums[name] += info["reward_terms"][name]

    def finish(self, ids: np.ndarray, info: dict, steps: np.ndarray, version: int) -> list[EpisodeSummary]:
        done = []
        for i in ids:
            outcome = "success" if info["is_success"][i] else "collision" if info["collision"][i] else "timeout"
            done.append(EpisodeSummary(
                episode_return=float(self.returns[i]), length=int(steps[i]), outcome=outcome,
                path_length=float(info["path_length"][i]),
                reward_terms={name: float(self.term_sums[name][i]) for name in self.terms},
                policy_version=version,
            ))
            self.returns[i] = 0.0
            for name in self.terms:
                self.term_sums[name][i] = 0.0
        return done


Rows = tuple[np.ndarray, ...]
"""Transition columns: obs, actions, rewards, next_obs, terminations, truncations (and discounts for n-step rows)."""


class NStepReturns:
    """n-step returns (Ape-X) for K robots stepped in lockstep: each robot's last n (obs, action, reward).

    Each step's rows are (o_t, a_t, R = sum_{k<m} gamma^k r_(t+k), o_(t+m), terminated, truncated,
    discount gamma^m), m = n while the episode goes on. A robot whose episode ends (goal, collision or
    step limit) flushes every pending row at once, the one starting k steps before the end with m = k + 1,
    ending with the episode's flags: terminated rows do not bootstrap, truncated ones bootstrap from the
    real final observation. So every env step still gives exactly one row, only up to n - 1 steps later.
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = int(n), float(gamma)
        self.count: np.ndarray | None = None
        """Pending steps per robot (< n between steps); the newest sits in slot n - 1, the oldest in n - count."""

    def _allocate(self, obs: np.ndarray, actions: np.ndarray) -> None:
        k = obs.shape[0]
        self.obs = np.zeros((self.n, *obs.shape), dtype=np.float32)
        self.actions = np.zeros((self.n, *actions.shape), dtype=np.float32)
        self.rewards = np.zeros((self.n, k), dtype=np.float64)
        self.count = np.zeros(k, dtype=np.int64)

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, real_next: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray) -> Rows:
        """One step of all robots; returns the rows it completes (possibly none)."""
        if self.count is None:
            self._allocate(obs, actions)
        assert self.count is not None
        for window, new in ((self.obs, obs), (self.actions, actions), (self.rewards, rewards)):
            window[:-1] = window[1:]  # n is small: shifting beats ring-index bookkeeping
            window[-1] = new
        self.count += 1
        done = np.asarray(terminated | truncated, dtype=bool)
        full = (self.count == self.n) & ~done
        slots = np.arange(self.n)[:, None]
        emit = (done & (slots >= self.n - self.count)) | (full & (slots == 0))  # (n, K)
        rows = self._rows(emit, real_next, terminated, truncated)
        self.count[done] = 0
        self.count[full] -= 1
        return rows

    def drain(self, next_obs: np.ndarray) -> Rows:
        """Every pending row, cut short and bootstrapping from `next_obs` (the robots' current observations):
        a row of m < n steps is still a correct m-step target. For the end of a run or a change of n."""
        if self.count is None:
            return ()
        emit = np.arange(self.n)[:, None] >= self.n - self.count
        flags = np.zeros(self.count.shape, dtype=bool)
        rows = self._rows(emit, next_obs, flags, flags)
        self.count[:] = 0
        return rows

    def _rows(self, emit: np.ndarray, next_obs: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> Rows:
        returns = np.empty_like(self.rewards)
        acc = np.zeros(self.rewards.shape[1])
        for j in range(self.n - 1, -1, -1):  # R_j = r_j + gamma R_(j+1): the return from slot j to the newest step
            acc = self.rewards[j] + self.gamma * acc
            returns[j] = acc
        robot, slot = np.nonzero(emit.T)  # robot by robot, oldest row first
        discounts = np.power(self.gamma, self.n - slot).astype(np.float32)
        return (self.obs[slot, robot], self.actions[slot, robot], returns[slot, robot].astype(np.float32),
                np.asarray(next_obs)[robot], np.asarray(terminated)[robot], np.asarray(truncated)[robot], discounts)


class Actor:
    def __init__(self, cfg: ActorConfig, sink: TransitionSink, weights: WeightSource) -> None:
        self.cfg = cfg
        self.sink = sink
        self.weights = weights
        self.envs: NavVectorEnv | None = None
        self.rng = np.random.default_rng(cfg.seed + 7919)
        self.policy: Policy | None = None
        self.version = 0
        self.env_steps = 0
        self.episodes_done = 0
        self._episodes: _Episodes | None = None
        self._pending: list[Rows] = []
        self._returns: NStepReturns | None = None
        """n-step returns when the learner's weights ask for n > 1; None: one-step rows, as the paper."""
        self._obs: np.ndarray | None = None
        self._rate_t0 = time.monotonic()
        self._rate_steps = 0
        self.env_steps_per_s = 0.0
        self.limits = cfg.policy_limits()
        self.weights_refused: dict[str, int] = {}
        """Weights messages refused by this actor's limits, by reason (the first words of the error)."""

    def _refuse_weights(self, msg: object, err: ValueError) -> None:
        reason = str(err).split(":")[0][:80]
        self.weights_refused[reason] = self.weights_refused.get(reason, 0) + 1
        if self.weights_refused[reason] == 1:
            log.warning("%s: ignoring weights version %s (%s); counting further ones silently", self.cfg.actor_id,
                        getattr(msg, "version", "?"), str(err)[:300])

    def start(self) -> None:
        deadline = time.monotonic() + self.cfg.weights_timeout_s
        while True:  # a weights message this actor refuses is logged and ignored: wait for a good one
            msg = self.weights.fetch(max(0.0, deadline - time.monotonic()))
            if msg is None:
                raise TimeoutError(f"{self.cfg.actor_id}: no learner answered with weights within {self.cfg.weights_timeout_s:.0f} s")
            try:
                self.policy = Policy.from_weights(msg, self.limits)
                break
            except ValueError as err:
                self._refuse_weights(msg, err)
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"{self.cfg.actor_id}: no acceptable weights within {self.cfg.weights_timeout_s:.0f} s") from err
                time.sleep(0.2)
        self.version = msg.version
        self._set_returns(msg.meta)
        env_cfg = self.cfg.env
        if env_cfg is None:
            if "env" not in msg.meta:
                raise ValueError(f"{self.cfg.actor_id}: no env settings given and the learner's weights carry none")
            env_cfg = from_dict(EnvConfig, dict(msg.meta["env"]), "learner's env settings")
        self.env_cfg = env_cfg
        # SAME_STEP: each transition's real next observation comes with the step that ended the episode
        self.envs = NavVectorEnv(num_envs=self.cfg.num_envs, autoreset_mode=AutoresetMode.SAME_STEP, config=env_cfg)
        self._episodes = _Episodes(self.cfg.num_envs, self.envs.batch.reward_terms)
        self._obs, _ = self.envs.reset(seed=self.cfg.seed)
        log.info("%s: weights version %d, %d envs on map %s, reward %s", self.cfg.actor_id, msg.version,
                 self.cfg.num_envs, env_cfg.map, env_cfg.reward)

    def _refresh_weights(self) -> None:
        msg = self.weights.latest()  # the source decides what is newer (a restarted learner may count from 0 again)
        if msg is not None:
            assert self.policy is not None
            try:
                self.policy.load(msg, self.limits)
            except ValueError as err:  # a forged or broken message never ends the actor
                self._refuse_weights(msg, err)
                return
            self.version = msg.version
            self._set_returns(msg.meta)

    def _set_returns(self, meta: dict) -> None:
        """Follow the learner's n-step settings (checked with the weights); a change first sends what is pending."""
        n_step, gamma = return_settings(meta, self.limits)
        wanted = (n_step, gamma) if n_step > 1 else None
        if wanted == (None if self._returns is None else (self._returns.n, self._returns.gamma)):
            return
        self._drain_returns()
        self.flush()  # a frame's rows are all one-step or all carry discounts
        self._returns = NStepReturns(n_step, gamma) if n_step > 1 else None

    def _drain_returns(self) -> None:
        if self._returns is not None and self._obs is not None:
            self._pending.append(self._returns.drain(self._obs))

    def step(self, credit_timeout: float | None = None) -> int:
        """One env step of all robots (publishing when a frame is full); returns env steps done (0 if held back)."""
        if self.policy is None or self._obs is None or self.envs is None or self._episodes is None:
            raise RuntimeError("Actor.start() must be called before step()")
        if len(self._pending) + 1 >= self.cfg.steps_per_publish and not self.sink.wait_for_credit(credit_timeout):
            return 0  # flow control: the learner asks actors to wait
        self._refresh_weights()
        obs = self._obs
        k = self.cfg.num_envs
        # version 0 = the learner has not learned yet: the warm-up uses uniform random actions
        if self.version == 0:
            actions = uniform_actions(k, ACT_DIM, self.rng)
        else:
            actions = self.policy.act(obs, "explore", self.rng)
        next_obs, reward, terminated, truncated, info = self.envs.step(actions)
        real_next = next_obs
        done = terminated | truncated
        if done.any():  # SAME_STEP autoreset: the real last observation is in final_obs
            real_next = next_obs.copy()
            real_next[done] = info["final_obs"][done]
        rows = (obs, actions, reward.astype(np.float32), real_next, terminated, truncated)
        self._pending.append(rows if self._returns is None else self._returns.add(*rows))
        self._episodes.add(reward, info)
        if done.any():
            final = info["final_info"]
            summaries = self._episodes.finish(np.flatnonzero(done), final, final["steps"], self.version)
            self.episodes_done += len(summaries)
            self.sink.publish_episodes(summaries)
        self._obs = next_obs
        self.env_steps += k
        self._rate_steps += k
        if len(self._pending) >= self.cfg.steps_per_publish:
            self.flush()
        now = time.monotonic()
        if now - self._rate_t0 >= 2.0:
            self.env_steps_per_s = self._rate_steps / (now - self._rate_t0)
            self._rate_t0, self._rate_steps = now, 0
        return k

    def flush(self) -> None:
        cols = list(zip(*(rows for rows in self._pending if rows)))
        self._pending.clear()
        if not cols or sum(len(part) for part in cols[2]) == 0:  # n-step windows still filling: nothing to send
            return
        batch = TransitionBatch(
            obs=np.concatenate(cols[0]).astype(np.float32, copy=False).reshape(-1, OBS_DIM),
            actions=np.concatenate(cols[1]).astype(np.float32, copy=False).reshape(-1, ACT_DIM),
            rewards=np.concatenate(cols[2]),
            next_obs=np.concatenate(cols[3]).astype(np.float32, copy=False).reshape(-1, OBS_DIM),
            terminations=np.concatenate(cols[4]),
            truncations=np.concatenate(cols[5]),
            discounts=np.concatenate(cols[6]) if len(cols) > 6 else None,
        )
        self.sink.publish_transitions(batch, self.version)

    def run(self, stop: threading.Event) -> None:
        """Step until `stop` is set or the step budget is spent (blocking on flow control)."""
        if self.policy is None:
            self.start()
        budget = self.cfg.max_env_steps
        while not stop.is_set() and (budget is None or self.env_steps < budget):
            self.step(credit_timeout=0.5)
        self._drain_returns()  # the rows still in n-step windows go out cut short
        self.flush()

    def close(self) -> None:
        if self.envs is not None:
            self.envs.close()

"""The learner component: ingest -> replay -> rate-limited updates -> weights, credits, metrics, checkpoints.

Transport-agnostic: the stream of incoming batches, the weight and credit publishers
and the metrics logger come in through the constructor; the learner never opens a session, and
it does not close what it was given (the wiring that made them closes them).

Call order::

    learner = Learner(algo_cfg, service_cfg, algorithm, replay, stream, weights, credits, logger, run_dir)
    learner.resume()          # optional: continue from run_dir/latest.pt if there is one
    learner.run(stop_event)   # or learner.step() repeatedly (tests, a single-threaded loop)
    learner.status()          # any time, from any thread: JSON-able counters

Accounting: every transition received is either inserted into replay or dropped (non-finite row,
row outside the env's declared ranges, rows beyond the sender's share, or malformed batch), per
sender: `received == inserted + dropped`.

What a sender can do to the learner is bounded here (docs/THREATS.md): rows outside the
observation bounds of the run's env (`common.sim.observation_bounds`), actions outside [-1, 1]
or rewards beyond `max_abs_reward` (times n_step: an n-step return sums n rewards) are dropped, and so
are n-step rows whose discount is outside (0, 1]; a sender inserts at most what its credits allow
(the largest allowance published to it, or `newcomer_rows` before the first), so one sender
cannot take more than its share of replay whatever it sends; at most `max_senders` are tracked,
new ones are admitted at a bounded rate and silent ones are forgotten after `sender_timeout_s`
(status and the credits frame stay bounded). A non-finite loss skips that update; after
`divergence_skip_limit` in a row the algorithm is rolled back to the last good state kept in
memory, and only after `max_rollbacks` rollbacks does the learner stop as diverged.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zenav.common.config import ConfigError, from_dict
from zenav.common.policy_file import POLICY_KEY, policy_entry
from zenav.common.sim import EnvConfig, observation_bounds
from zenav.common.symmetry import check_mirror_symmetric, mirror_alternate_rows
from zenav.common.types import (OUTCOMES, CreditPublisher, EpisodeSummary, SenderRestart, StopReason, TransitionBatch, TransitionStream,
                          WeightPublisher, WeightsMessage)
from zenav.learner.algorithms import BadBatchError, DivergenceError
from zenav.learner.config import LearnerServiceConfig  # noqa: F401  (defined with AlgoConfig; imported from here too)
from zenav.learner.checkpoint import LATEST, CheckpointError, load_checkpoint, restore, save_checkpoint
from zenav.learner.metrics_log import MetricsLogger
from zenav.learner.ratelimit import SampleToInsertRatio
from zenav.learner.replay import ReplayBuffer

log = logging.getLogger(__name__)



@dataclass
class SenderStats:
    """What one actor sent us."""

    received: int = 0
    """Transitions received (inserted + dropped)."""
    inserted: int = 0
    dropped: int = 0
    """Non-finite rows and rows of malformed batches."""
    batches: int = 0
    rejected_batches: int = 0
    episodes: int = 0
    last_version: int = -1
    """Policy version of its newest batch; -1 before the first."""
    credit_resets: int = 0
    """Times the sender id came back as a new process (its credit count restarted from zero)."""
    beyond_budget: int = 0
    """Transitions that arrived after the step budget was spent (not inserted, not counted as received)."""
    out_of_range: int = 0
    """Rows dropped for values outside the env's declared observation, action or reward ranges."""
    over_share: int = 0
    """Rows dropped because the sender had sent beyond its credits (more than its share)."""


class Learner:
    """One learner: see the module docstring for the call order."""

    def __init__(
        self,
        algo_cfg: Any,
        service_cfg: LearnerServiceConfig,
        algorithm: Any,
        replay: ReplayBuffer,
        stream: TransitionStream,
        weights: WeightPublisher,
        credits: CreditPublisher | None,
        logger: MetricsLogger | None,
        run_dir: str | Path,
        clock: Callable[[], float] = time.monotonic,
        run_config: dict[str, Any] | None = None,
    ) -> None:
        self.algo_cfg = algo_cfg
        self.cfg = service_cfg
        self.algorithm = algorithm
        self.replay = replay
        self.stream = stream
        self.weights = weights
        self.credit_publisher = credits
        self.logger = logger
        self.run_dir = Path(run_dir)
        self.clock = clock
        self.run_config = dict(run_config or {})
        """Stored in every checkpoint beside the learner's own settings (the env settings, for evaluation)."""

        self.batch_size = int(algo_cfg.batch_size)
        self.samples_per_insert = float(service_cfg.samples_per_insert or self.batch_size)
        if service_cfg.min_replay_size is not None:
            self.min_replay_size = int(service_cfg.min_replay_size)
        else:
            self.min_replay_size = max(int(getattr(algo_cfg, "learning_starts", 0) or 0), self.batch_size)
        if self.min_replay_size > replay.capacity:
            raise ValueError(
                f"min_replay_size {self.min_replay_size} is larger than the replay capacity {replay.capacity}: "
                "the learner would never start"
            )
        self.limiter = self._new_limiter()
        self.n_step = int(getattr(algo_cfg, "n_step", 1))
        self.mirror = bool(getattr(algo_cfg, "mirror", False))
        if self.n_step > 1 and getattr(replay, "gamma", None) is None:
            raise ValueError(f"n_step {self.n_step} needs a replay buffer with a discount column "
                             "(zenav.learner.replay.make_replay, or ReplayBuffer(..., gamma=...))")

        self.version = 0
        self._published_updates = 0
        self.delivered: WeightsMessage | None = None
        """The newest published version of the policy the run delivers (what the learning curve evaluates)."""
        """`updates` when the current version's weights were taken."""
        """Policy version of the last weights published."""
        self.updates = 0
        self.env_steps = 0
        """Transitions received, inserted or not."""
        self.beyond_budget = 0
        """Transitions that arrived after the step budget was spent (ignored; the budget is exact)."""
        self.steps = 0
        self.rejected_batches = 0
        """Batches that could not be inserted at all (wrong shapes)."""
        self.bad_batches = 0
        """Replay samples the algorithm refused (BadBatchError)."""
        self.senders: dict[str, SenderStats] = {}
        self.episodes: deque[EpisodeSummary] = deque(maxlen=service_cfg.episode_window)
        self.episodes_total = 0
        self.outcome_totals: dict[str, int] = {}
        self.checkpoint_failures = 0
        """Checkpoint writes refused (a full disk, a read-only directory...) in this process."""
        self._checkpoint_error: str | None = None
        self.stop_reason: StopReason | None = None
        self._target_detail: str | None = None  # set by reach_target (the eval thread): ends the run as SOLVED
        self.stop_detail: str = ""
        """The reason in words, e.g. "max_env_steps 20000 reached" or the divergence's message."""
        self.last_checkpoint: Path | None = None

        self._lock = threading.Lock()
        self._started = False
        self._run_start = clock()
        self._last_checkpoint_t = clock()
        self._next_snapshot_s = float(service_cfg.snapshot_every_s)
        """Seconds into the run at which the next policy snapshot is due."""
        self.snapshots: list[Path] = []
        self._last_log_t = clock()
        self._last_log_updates = 0
        self._rate_marks: deque[tuple[float, int, int]] = deque(maxlen=11)  # (time, updates, env_steps), ~1 s apart
        self._train_sums: dict[str, float] = {}
        self._train_count = 0
        self._lag_sum = 0.0
        self._lag_rows = 0
        self._credit_received: dict[str, int] = {}
        """Transitions received per sender by this process within its credits (not restored on resume: new actors count from 0)."""
        self._last_credits: dict[str, int] = {}
        self._last_credits_t = -math.inf
        self._granted: dict[str, int] = {}
        """The largest allowance published to each sender by this process (what it may have sent)."""
        self._last_seen: dict[str, float] = {}
        self._identity = (socket.gethostname(), os.getpid())
        """This process as the actors' credit gates name it (the codec stamps host and pid)."""
        self._new_sender_tokens = float(service_cfg.new_senders_burst)
        self._tokens_t = clock()
        self._next_sweep = clock()
        self.evicted = SenderStats()
        """The totals of senders forgotten after sender_timeout_s (so the accounting still adds up)."""
        self.evicted_senders = 0
        self.refused_senders = 0
        """Batches from new senders not admitted (too many tracked, or arriving too fast)."""
        self.refused_sender_rows = 0
        self._obs_low, self._obs_high = self._observation_bounds()
        self.max_abs_reward = self._reward_bound()
        if self.mirror and (env := self._env_config()) is not None:
            check_mirror_symmetric(env, self.replay.obs_dim, self.replay.act_dim)  # ValueError: twins would be wrong
        self.diverged_updates = 0
        """Updates skipped for a non-finite loss."""
        self.rollbacks = 0
        self._consecutive_divergences = 0
        self._good_state: Any = None
        self._good_state_updates = -1

    def _env_config(self) -> EnvConfig | None:
        env = self.run_config.get("env")
        if not isinstance(env, dict):
            return None
        try:
            return from_dict(EnvConfig, env, "run config env")
        except (ConfigError, TypeError, ValueError) as err:
            log.warning("no observation bounds: the run config's env does not parse (%s)", err)
            return None

    def _observation_bounds(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The env's declared observation bounds (widened by range_tolerance), or None without an env or for other widths."""
        env = self._env_config()
        if env is None or env.num_sectors + 4 != self.replay.obs_dim:
            return None, None
        low, high = observation_bounds(env)
        tol = np.float32(self.cfg.range_tolerance)
        return low - tol, high + tol

    def _reward_bound(self) -> float:
        env = self._env_config()
        bound = float(self.cfg.max_abs_reward)
        if env is not None:
            bound = max(bound, 2 * abs(env.rewards.goal_reward), 2 * abs(env.rewards.collision_reward))
        # an n-step return sums up to n one-step rewards (gamma <= 1), so an honest one can be n times larger
        return bound * self.n_step

    def _new_limiter(self) -> SampleToInsertRatio:
        error_buffer = max(
            self.cfg.samples_per_insert_tolerance * self.samples_per_insert,
            2 * max(self.batch_size, self.samples_per_insert),  # the narrowest window that cannot deadlock
        )
        return SampleToInsertRatio(
            self.samples_per_insert,
            self.min_replay_size,
            error_buffer,
            batch_size=self.batch_size,
            credit_floor=self.cfg.credit_floor,
        )

    # ---- one iteration -------------------------------------------------------------------

    def start(self) -> None:
        """Publish the current weights (version 0 on a fresh run) so actors can begin; idempotent."""
        if self._started:
            return
        self._started = True
        now = self.clock()
        self._run_start = self._last_checkpoint_t = self._last_log_t = now
        self._rate_marks.append((now, self.updates, self.env_steps))
        self.publish_weights(self.version)

    def step(self) -> int:
        """Drain, update as the ratio allows, publish, log, checkpoint; returns the work done (items + updates).

        A non-finite loss skips its update (and repeated ones roll back, `_diverged`); DivergenceError is
        raised only when max_rollbacks are spent, and latest.pt is left as it was then.
        """
        self.start()
        items = self.stream.drain(self.cfg.max_items_per_step)
        with self._lock:
            for sender, policy_version, payload in items:
                self._ingest(sender, int(policy_version), payload)
            self._sweep()
        updates = self._train()
        self.steps += 1
        self._publish_credits()
        now = self.clock()
        if not self._rate_marks or now - self._rate_marks[-1][0] >= 1.0:
            self._rate_marks.append((now, self.updates, self.env_steps))
        if self.logger is not None and (
            self.updates - self._last_log_updates >= self.cfg.log_every or now - self._last_log_t >= self.cfg.log_every_s
        ):
            self.log_metrics()
        if self.cfg.checkpoint_every_s > 0 and now - self._last_checkpoint_t >= self.cfg.checkpoint_every_s:
            self.checkpoint()
        if self.cfg.snapshot_every_s > 0 and now - self._run_start >= self._next_snapshot_s:
            self.snapshot(now)
        return len(items) + updates

    def _in_range(self, batch: TransitionBatch) -> np.ndarray:
        """Rows whose observations, actions and rewards lie in the env's declared ranges (NaN rows count as in range:
        the replay buffer drops and counts those itself)."""
        with np.errstate(invalid="ignore", over="ignore"):
            tol = self.cfg.range_tolerance
            ok = ~(np.abs(batch.rewards) > self.max_abs_reward)
            ok &= ~(np.abs(batch.actions) > 1.0 + tol).any(axis=1)
            if batch.discounts is not None:  # gamma^m: a discount above 1 or at/below 0 is no honest m-step row
                discounts = np.asarray(batch.discounts)
                ok &= (discounts > 0.0) & (discounts <= 1.0)
            if self._obs_low is not None and self._obs_high is not None:
                for obs in (batch.obs, batch.next_obs):
                    ok &= ~((obs < self._obs_low) | (obs > self._obs_high)).any(axis=1)
        return ok

    def _admit(self, sender: str, payload: Any) -> bool:
        """A sender not tracked yet: admitted while there is room and the new-sender rate allows.

        A returning sender whose frame declares a sent count relative to this learner (SentBatch
        with our identity) is taken back at that count, so its credits stay right after it was forgotten."""
        if len(self._credit_received) >= self.cfg.max_senders:
            self._sweep()  # at most once a second: a flood of new ids stays cheap
        now = self.clock()
        self._new_sender_tokens = min(float(self.cfg.new_senders_burst),
                                      self._new_sender_tokens + max(0.0, now - self._tokens_t) * self.cfg.new_senders_per_s)
        self._tokens_t = now
        if len(self._credit_received) >= self.cfg.max_senders or self._new_sender_tokens < 1.0:
            return False
        self._new_sender_tokens -= 1.0
        declared = getattr(payload, "sent", None)
        own = getattr(payload, "credit_epoch", None) == self._identity
        self._credit_received[sender] = int(declared) if own and isinstance(declared, int) else 0
        return True

    def _sweep(self, force: bool = False) -> None:
        """Forget senders silent for sender_timeout_s (at most once a second unless `force`)."""
        now = self.clock()
        timeout = self.cfg.sender_timeout_s
        if timeout <= 0 or (not force and now < self._next_sweep):
            return
        self._next_sweep = now + 1.0
        gone = [sender for sender, seen in self._last_seen.items() if now - seen >= timeout]
        for sender in gone:
            stats = self.senders.pop(sender, None)
            if stats is not None:
                for name in ("received", "inserted", "dropped", "batches", "rejected_batches", "episodes",
                             "credit_resets", "out_of_range", "over_share"):
                    setattr(self.evicted, name, getattr(self.evicted, name) + getattr(stats, name))
            for table in (self._last_seen, self._credit_received, self._granted, self._last_credits):
                table.pop(sender, None)
            self.evicted_senders += 1
        if gone:
            forget = getattr(self.credit_publisher, "forget", None)
            if forget is not None:
                forget(gone)

    def _ingest(self, sender: str, policy_version: int, payload: Any) -> None:
        if sender not in self._credit_received and not isinstance(payload, SenderRestart) and not self._admit(sender, payload):
            self.refused_senders += 1
            rows = payload.size if isinstance(payload, TransitionBatch) else 0
            self.refused_sender_rows += rows
            self.env_steps += rows
            if self.refused_senders == 1:
                log.warning("dropping data from new sender %s: %d senders tracked or new ones arriving too fast; "
                            "counting further ones silently", sender[:64], len(self._credit_received))
            return
        self._last_seen[sender] = self.clock()
        stats = self.senders.setdefault(sender, SenderStats())
        if isinstance(payload, TransitionBatch) and self.cfg.max_env_steps is not None:
            # a step budget is exact: rows past it (frames already in flight) are not learned from nor counted
            room = max(0, self.cfg.max_env_steps - self.env_steps)
            if payload.size > room:
                stats.beyond_budget += payload.size - room
                self.beyond_budget += payload.size - room
                if room == 0:
                    return
                payload = payload.rows(slice(None, room))
        if isinstance(payload, TransitionBatch):
            rows = payload.size
            stats.received += rows
            before = self._credit_received.get(sender, 0)
            limit = self._granted.get(sender, self.cfg.newcomer_rows) + self.cfg.credit_overshoot_rows
            share = min(rows, max(0, limit - before))
            self._credit_received[sender] = before + share  # rows beyond its credits earn it no more credit
            stats.batches += 1
            self.env_steps += rows
            batch, over, out = payload, rows - share, 0
            try:
                in_range = self._in_range(batch)
                if share < rows:  # sent beyond its credits: only its share goes in
                    in_range[share:] = False
                out = share - int(in_range[:share].sum())
                if not in_range.all():
                    batch = batch.rows(in_range)
                accepted = self.replay.add(batch) if batch.size else 0
            except (ValueError, IndexError) as err:  # wrong shapes: the whole batch is dropped, never half-inserted
                accepted, over, out = 0, 0, 0
                stats.rejected_batches += 1
                self.rejected_batches += 1
                log.warning("dropped a malformed batch of %d rows from %s: %s", rows, sender, err)
            if over and not stats.over_share:
                log.warning("%s sent beyond its credits: %d rows over its share dropped; counting further ones silently", sender, over)
            if out and not stats.out_of_range:
                log.warning("%s sent %d rows outside the env's declared ranges; dropped, counting further ones silently", sender, out)
            stats.over_share += over
            stats.out_of_range += out
            stats.inserted += accepted
            stats.dropped += rows - accepted
            stats.last_version = max(stats.last_version, policy_version)
            self.limiter.record_insert(accepted)
            if accepted and policy_version <= self.version:
                self._lag_sum += (self.version - policy_version) * accepted
                self._lag_rows += accepted
        elif isinstance(payload, list):
            for episode in payload[: self.cfg.episode_window]:
                if not isinstance(episode, EpisodeSummary):
                    log.warning("ignored a non-episode item from %s: %r", sender, type(episode).__name__)
                    continue
                stats.episodes += 1
                self.episodes.append(episode)
                self.episodes_total += 1
                self.outcome_totals[episode.outcome] = self.outcome_totals.get(episode.outcome, 0) + 1
        elif isinstance(payload, SenderRestart):  # the new process's gate counts from zero: so do its credits
            self._credit_received[sender] = 0
            self._granted.pop(sender, None)
            stats.credit_resets += 1
        else:
            stats.rejected_batches += 1
            self.rejected_batches += 1
            log.warning("ignored an item of type %s from %s", type(payload).__name__, sender)

    def _keep_good_state(self) -> None:
        """Remember the algorithm's state in memory as the last good one (a deep copy)."""
        self._good_state = self.algorithm.state_dict()
        self._good_state_updates = self.updates

    def _diverged(self, err: DivergenceError) -> None:
        """A non-finite loss: skip the update; after divergence_skip_limit in a row, roll back to the last
        good state; after max_rollbacks rollbacks, stop as diverged (raises DivergenceError then)."""
        self.diverged_updates += 1
        self._consecutive_divergences += 1
        if self._consecutive_divergences == 1:
            log.warning("skipped update %d: %s", self.updates + 1, err)
        if self._consecutive_divergences < self.cfg.divergence_skip_limit:
            return
        if self._good_state is None or self.rollbacks >= self.cfg.max_rollbacks:
            kept = f"the last good checkpoint is {self.last_checkpoint}" if self.last_checkpoint else "no checkpoint was written yet"
            self.stop(StopReason.DIVERGED, f"diverged at update {self.updates + 1} after {self.rollbacks} rollbacks: {err}")
            raise DivergenceError(f"{self.algorithm.name} learner {self.stop_detail}; {kept}") from err
        self.algorithm.load_state_dict(self._good_state)
        self.rollbacks += 1
        self._consecutive_divergences = 0
        log.error("%d non-finite losses in a row (%s): rolled back to the state of update %d (rollback %d of at most %d)",
                  self.cfg.divergence_skip_limit, err, self._good_state_updates, self.rollbacks, self.cfg.max_rollbacks)
        self.publish_weights(self.version + 1)  # the actors act with the good weights again

    def _train(self) -> int:
        done = 0
        if self._good_state is None and self.limiter.can_update():
            self._keep_good_state()
        while done < self.cfg.max_updates_per_step and self.limiter.can_update():
            if self.cfg.max_updates is not None and self.updates >= self.cfg.max_updates:
                break
            sample = self.replay.sample(self.batch_size)
            if self.mirror:  # every second row as its mirror-image twin (common/symmetry.py)
                sample = mirror_alternate_rows(sample)
            self.limiter.record_update()  # the samples were drawn, whatever the update makes of them
            done += 1
            try:
                metrics = self.algorithm.update(sample)
                td_errors = metrics.pop("td_errors", None)  # prioritized replay: the rows' new priorities
            except BadBatchError as err:
                self.bad_batches += 1
                log.warning("skipped a bad replay sample (%d so far): %s", self.bad_batches, err)
                continue
            except DivergenceError as err:
                self._diverged(err)
                continue
            if not all(math.isfinite(float(value)) for value in metrics.values()):
                self._diverged(DivergenceError(f"non-finite training metrics {metrics}"))
                continue
            self._consecutive_divergences = 0
            if td_errors is not None and sample.indices is not None:
                self.replay.update_priorities(sample.indices, td_errors)
            self.updates += 1
            for key, value in metrics.items():
                self._train_sums[key] = self._train_sums.get(key, 0.0) + float(value)
            self._train_count += 1
            if self.updates % self.cfg.good_state_every == 0:
                self._keep_good_state()
            if self.updates % self.cfg.publish_every == 0:
                self.publish_weights(self.version + 1)
            if self.cfg.checkpoint_every_updates and self.updates % self.cfg.checkpoint_every_updates == 0:
                self.checkpoint()
        return done

    # ---- outputs ---------------------------------------------------------------------------

    def publish_weights(self, version: int) -> None:
        msg = self.algorithm.weights_message(version)
        self.weights.publish(msg)
        # what the learning curve evaluates: the delivered policy (the averaged actor under policy_average)
        self.delivered = (msg if getattr(self.algorithm, "actor_average", None) is None
                          else self.algorithm.weights_message(version, delivered=True))
        self.version = version
        self._published_updates = self.updates

    def _publish_credits(self) -> None:
        if self.credit_publisher is None or not self._credit_received:
            return
        with self._lock:  # an overshoot is borrowed from the next allowance, not added on top of it
            received = {sender: min(count, self._granted.get(sender, count)) for sender, count in self._credit_received.items()}
        credits = self.limiter.credits(received)
        if self.cfg.max_env_steps is not None and received:  # no actor is invited past the step budget
            share = math.ceil(max(0, self.cfg.max_env_steps - self.env_steps) / len(received))
            credits = {actor: min(credit, received.get(actor, 0) + share) for actor, credit in credits.items()}
        now = self.clock()
        if credits != self._last_credits or now - self._last_credits_t >= 1.0:  # resend a second later in case one was missed
            with self._lock:
                for sender, allowed in credits.items():
                    if allowed > self._granted.get(sender, -1):
                        self._granted[sender] = allowed
            self.credit_publisher.publish_credits(credits)
            self._last_credits, self._last_credits_t = credits, now

    def episode_stats(self) -> dict[str, float]:
        """Mean return, length and reward terms, and outcome rates, over the recent window."""
        if not self.episodes:
            return {}
        count = len(self.episodes)
        stats = {
            "return": float(np.mean([e.episode_return for e in self.episodes])),
            "length": float(np.mean([e.length for e in self.episodes])),
            "path_length": float(np.mean([e.path_length for e in self.episodes])),
        }
        for outcome in OUTCOMES:
            stats[f"{outcome}_rate"] = sum(e.outcome == outcome for e in self.episodes) / count
        terms: dict[str, list[float]] = {}
        for episode in self.episodes:
            for name, value in episode.reward_terms.items():
                terms.setdefault(name, []).append(float(value))
        for name, values in terms.items():
            stats[name] = float(np.mean(values))
        return stats

    def _rates(self) -> tuple[float, float]:
        """(updates/s, env steps/s) over the last ~10 s."""
        now = self.clock()
        if not self._rate_marks:
            return 0.0, 0.0
        t0, updates0, env0 = self._rate_marks[0]
        elapsed = now - t0
        if elapsed <= 0:
            return 0.0, 0.0
        return (self.updates - updates0) / elapsed, (self.env_steps - env0) / elapsed

    def log_metrics(self) -> None:
        """Log learner, training (means since the last log) and episode metrics at step = env steps."""
        now = self.clock()
        updates_per_s, env_steps_per_s = self._rates()
        scalars: dict[str, float] = {
            "learner/updates": self.updates,
            "learner/version": self.version,
            "learner/replay_size": len(self.replay),
            "learner/updates_per_s": updates_per_s,
            "learner/env_steps_per_s": env_steps_per_s,
            "learner/rejected_rows": sum(s.dropped for s in self.senders.values()),
            "learner/bad_batches": self.bad_batches,
            "learner/episodes": self.episodes_total,
        }
        if self._lag_rows:
            scalars["learner/policy_lag"] = self._lag_sum / self._lag_rows
        if self._train_count:
            scalars.update({f"train/{k}": v / self._train_count for k, v in self._train_sums.items()})
        scalars.update({f"episode/{k}": v for k, v in self.episode_stats().items()})
        if self.logger is not None:
            self.logger.log(self.env_steps, **scalars)
        self._train_sums, self._train_count, self._lag_sum, self._lag_rows = {}, 0, 0.0, 0
        self._last_log_t, self._last_log_updates = now, self.updates

    def status(self) -> dict[str, Any]:
        """JSON-able snapshot of the learner, safe to call from another thread (the status queryable)."""
        updates_per_s, env_steps_per_s = self._rates()
        with self._lock:
            senders = {
                sender: {**dataclasses.asdict(stats), "policy_lag": self.version - stats.last_version if stats.last_version >= 0 else None}
                for sender, stats in self.senders.items()
            }
            episodes = self.episode_stats()
            outcomes = dict(self.outcome_totals)
        return {
            "role": "learner",
            "algo": self.algorithm.name,
            "steps": self.steps,
            "updates": self.updates,
            "version": self.version,
            "env_steps": self.env_steps,
            "beyond_budget": self.beyond_budget,
            "updates_per_s": updates_per_s,
            "env_steps_per_s": env_steps_per_s,
            "elapsed_s": self.clock() - self._run_start,
            "replay": {"size": len(self.replay), "capacity": self.replay.capacity, "fill": len(self.replay) / self.replay.capacity},
            "ratio": {
                "samples_per_insert": self.samples_per_insert,
                "batch_size": self.batch_size,
                "min_replay_size": self.min_replay_size,
                "inserts": self.limiter.inserts,
                "insert_allowance": self.limiter.insert_allowance(),
                "can_update": self.limiter.can_update(),
            },
            "senders": senders,
            "episodes": {"total": self.episodes_total, "outcomes": outcomes, "recent": episodes},
            "recent_success_rate": episodes.get("success_rate"),
            "rejected_rows": sum(s["dropped"] for s in senders.values()),
            "rejected_batches": self.rejected_batches,
            "bad_batches": self.bad_batches,
            "out_of_range_rows": sum(s["out_of_range"] for s in senders.values()) + self.evicted.out_of_range,
            "over_share_rows": sum(s["over_share"] for s in senders.values()) + self.evicted.over_share,
            "evicted": {"senders": self.evicted_senders, **dataclasses.asdict(self.evicted)},
            "refused_senders": {"batches": self.refused_senders, "rows": self.refused_sender_rows},
            "divergence": {"skipped_updates": self.diverged_updates, "rollbacks": self.rollbacks,
                           "last_good_update": self._good_state_updates},
            "last_checkpoint": str(self.last_checkpoint) if self.last_checkpoint else None,
            "checkpoint_failures": self.checkpoint_failures,
            "stop_reason": None if self.stop_reason is None else self.stop_reason.value,
            "stop_detail": self.stop_detail,
        }

    # ---- checkpoints -----------------------------------------------------------------------

    def _counters(self) -> dict[str, Any]:
        return {
            "updates": self.updates,
            "env_steps": self.env_steps,
            "version": self.version,
            "steps": self.steps,
            "episodes_total": self.episodes_total,
            "outcome_totals": dict(self.outcome_totals),
            "rejected_batches": self.rejected_batches,
            "bad_batches": self.bad_batches,
            "senders": {sender: dataclasses.asdict(stats) for sender, stats in self.senders.items()},
            "limiter": self.limiter.state_dict(),
        }

    def checkpoint(self) -> Path | None:
        """Write run_dir/latest.pt (atomically); a refused or failed write is logged and the old file kept."""
        self._last_checkpoint_t = self.clock()
        if self.updates != self._published_updates:
            # the checkpoint holds the weights of the last update: give them a version of their own (and send
            # them out), so "version v" names one network in the learning curve, the checkpoint and the actors
            self.publish_weights(self.version + 1)
        config = {**self.run_config, "algo": dataclasses.asdict(self.algo_cfg), "service": dataclasses.asdict(self.cfg)}
        try:
            path = save_checkpoint(
                self.run_dir / LATEST,
                algorithm=self.algorithm,
                counters=self._counters(),
                config=config,
                replay=self.replay if self.cfg.save_replay else None,
            )
        except (CheckpointError, OSError) as err:
            # logged once per reason; training goes on and the next interval tries again
            if str(err) != self._checkpoint_error:
                log.error("checkpoint not written, keeping %s: %s", self.last_checkpoint, err)
            self._checkpoint_error = str(err)
            self.checkpoint_failures += 1
            return None
        if self._checkpoint_error is not None:
            log.warning("checkpoint written again after %d failed tries: %s", self.checkpoint_failures, path)
            self._checkpoint_error = None
        self.last_checkpoint = path
        return path

    def snapshot(self, now: float | None = None) -> Path | None:
        """Write the current greedy policy to run_dir/snapshots/s<seconds into the run>-u<updates>.pt (snapshot_every_s).

        The file holds the checkpoint's policy entry, the run config and the counters plus
        `wall_time` (time.time()) and `run_seconds`, so `load_policy` reads it like latest.pt."""
        now = self.clock() if now is None else now
        seconds = now - self._run_start
        every = self.cfg.snapshot_every_s
        self._next_snapshot_s = (math.floor(seconds / every) + 1) * every if every > 0 else math.inf
        if self.updates != self._published_updates:  # like a checkpoint: the weights get a version of their own
            self.publish_weights(self.version + 1)
        msg = self.algorithm.weights_message(self.version, delivered=True)
        counters = {**self._counters(), "wall_time": time.time(), "run_seconds": seconds}
        # the update count in the name too: a resumed run's clock starts again at 0 and must not overwrite
        path = self.run_dir / "snapshots" / f"s{int(round(seconds)):06d}-u{self.updates:09d}.pt"
        try:
            self._write_policy(path, msg, counters)
        except OSError as err:
            log.error("policy snapshot not written: %s", err)
            return None
        self.snapshots.append(path)
        return path

    def keep_best(self, msg: WeightsMessage, env_steps: int, success: float, eval_map: str) -> Path:
        """Write `msg`, the best policy on the evaluation map so far, to run_dir/best.pt (the learning
        curve's evaluator calls this, from its thread). The file reads like latest.pt in `zenav eval`
        and `zenav export`; its counters say when it was evaluated and how well."""
        counters = {**self._counters(), "wall_time": time.time(), "run_seconds": self.clock() - self._run_start,
                    "evaluated_at_env_steps": int(env_steps), "eval_map": eval_map, "eval_success_rate": float(success)}
        path = self.run_dir / "best.pt"
        self._write_policy(path, msg, counters)
        log.info("best policy so far on %s (%.1f%% at %d env steps, v%d) kept in %s",
                 eval_map, 100 * success, env_steps, msg.version, path)
        return path

    def _write_policy(self, path: Path, msg: WeightsMessage, counters: dict[str, Any]) -> None:
        """A policy file (the checkpoint's policy entry, counters and run config) written atomically."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{threading.get_ident()}.tmp")
        torch.save({POLICY_KEY: policy_entry(msg), "algo": self.algorithm.name, "counters": counters,
                    "config": {**self.run_config, "algo": dataclasses.asdict(self.algo_cfg)}}, tmp)
        os.replace(tmp, path)

    def resume(self, run_dir: str | Path | None = None) -> bool:
        """Continue from `run_dir/latest.pt` (default: this run's); False if there is none.

        Raises CheckpointError if it is for another algo or config. Without a saved replay buffer
        the ratio starts afresh, so the buffer refills to min_replay_size before updates resume.
        """
        path = Path(run_dir or self.run_dir) / LATEST
        if not path.exists():
            return False
        checkpoint = load_checkpoint(path)
        counters = restore(checkpoint, self.algorithm, self.replay)
        self.updates = int(counters["updates"])
        self.env_steps = int(counters["env_steps"])
        self.version = int(counters["version"])
        self._published_updates = self.updates  # the checkpoint's weights are this version's
        self.steps = int(counters.get("steps", 0))
        self.episodes_total = int(counters.get("episodes_total", 0))
        self.outcome_totals = dict(counters.get("outcome_totals", {}))
        self.rejected_batches = int(counters.get("rejected_batches", 0))
        self.bad_batches = int(counters.get("bad_batches", 0))
        known = {f.name for f in dataclasses.fields(SenderStats)}
        self.senders = {sender: SenderStats(**{k: v for k, v in stats.items() if k in known})
                        for sender, stats in counters.get("senders", {}).items()}
        self._last_seen = {sender: self.clock() for sender in self.senders}  # forgotten in turn if they stay silent
        self._good_state = None  # taken again from the restored state before the next update
        self.limiter = self._new_limiter()
        if checkpoint.get("replay") is not None:
            self.limiter.load_state_dict(counters["limiter"])
        self._last_log_updates = self.updates
        self.last_checkpoint = path
        log.info("resumed %s from %s at update %d, version %d", self.algorithm.name, path, self.updates, self.version)
        return True

    # ---- the loop --------------------------------------------------------------------------

    def budget_reached(self) -> tuple[StopReason, str] | None:
        """The budget this run has spent, or its eval target reached (with the reason in words), or None."""
        if self._target_detail is not None:
            return StopReason.SOLVED, self._target_detail
        if self.cfg.max_updates is not None and self.updates >= self.cfg.max_updates:
            return StopReason.MAX_UPDATES, f"max_updates {self.cfg.max_updates} reached"
        if self.cfg.max_env_steps is not None and self.env_steps >= self.cfg.max_env_steps:
            return StopReason.MAX_ENV_STEPS, f"max_env_steps {self.cfg.max_env_steps} reached"
        if self.cfg.max_seconds is not None and self.clock() - self._run_start >= self.cfg.max_seconds:
            return StopReason.MAX_SECONDS, f"max_seconds {round(self.cfg.max_seconds, 1):g} reached"
        return None

    def reach_target(self, detail: str) -> None:
        """End the run at the loop's next check: a greedy evaluation reached `stop_at_success` (`detail`
        says how). Safe to call from the evaluation thread; the loop does the stopping."""
        if self._target_detail is None:
            self._target_detail = detail
            log.info("eval target reached: %s; stopping", detail)

    def stop(self, reason: StopReason, detail: str = "") -> None:
        """Record why the run stops (the loop ends at its next check)."""
        self.stop_reason, self.stop_detail = reason, detail or reason.value

    def run(self, stop_event: threading.Event | None = None, between_steps: Callable[[], object] | None = None,
            stop_reason: StopReason = StopReason.STOP_REQUESTED) -> dict[str, Any]:
        """Loop `step()` until a budget is reached or `stop_event` is set; final log and checkpoint; returns status().

        The one budget loop of every layout: `between_steps` runs before each step (the in-process
        run steps its actor there); `stop_reason` is what a set `stop_event` means. On divergence,
        raises DivergenceError naming the last good checkpoint, which is left untouched.
        """
        stop_event = stop_event or threading.Event()
        self.start()
        try:
            while True:
                if stop_event.is_set():
                    self.stop(stop_reason)
                    break
                spent = self.budget_reached()
                if spent:
                    self.stop(*spent)
                    break
                if between_steps is not None:
                    between_steps()
                if self.step() == 0 and between_steps is None:
                    stop_event.wait(self.cfg.idle_wait_s)
        except DivergenceError as err:
            log.error("%s", err)
            if self.logger is not None:
                self.log_metrics()
                self.logger.flush()
            raise
        if self.logger is not None:
            self.log_metrics()
            self.logger.flush()
        self.checkpoint()
        log.info("learner stopped: %s", self.stop_detail)
        return self.status()

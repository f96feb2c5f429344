"""Learner settings: the algorithm's (`AlgoConfig`, the paper's Table 1 per algorithm) and the service's
(`LearnerServiceConfig`: pacing, publishing, checkpoints, budgets), typed dataclasses.

`LearnerServiceConfig` lives here, not in service.py, so the CLI can derive its flags without
importing torch; `zenav.learner.service` re-exports it.

Fields whose default depends on the algorithm (learning rates, TD3's smoothing noise and delay)
or on the profile (network size, batch, buffer, warm-up) default to None and are filled in by
`__post_init__` from the tables below, so `AlgoConfig(algo="td3")`, `algo_config("td3")` and a
TOML table `{algo = "td3"}` all give TD3's Table 1 values; any field set explicitly wins.

Profiles:
- ``paper``: Table 1 exactly: hidden [800, 600], batch 256, buffer 1e6 (the default of
  `zenav experiment`).
- ``small``: `zenav train`'s default, for quick local runs and tests: hidden (128, 128), batch 128,
  buffer 100_000, learning_starts 1_000. SAC there is the fast SAC `zenav bench solve` chose on the
  validation map: learning rates 1e-3, prioritized replay, 3-step returns and a 300 000-row replay (`_PER_PROFILE_ALGO`; the run adds one
  update per two env steps, zenav.deploy.runconfig). TD3 and DDPG keep Table 1's rates and uniform replay.

Two "levers" from Ape-X, neither in the paper, both on only for the small profile's SAC: `n_step`
returns (3 there, 1 everywhere else) and `prioritized` replay (Ape-X's alpha 0.6, beta 0.4).

`AlgoConfig.bf16` is off (fp32, what the paper ran); a run (zenav.deploy.runconfig.RunConfig)
at the paper profile turns it on by default where the hardware does bf16 matmuls natively (AMX /
AVX512-BF16 CPUs, CUDA), unless its [algo] table or `--bf16` says otherwise; at the small profile
it stays off (no faster there: `runconfig.bf16_by_default`). On, it runs the hidden-layer
matmuls in bf16 (2-2.5x faster updates at the paper profile on AMX CPUs, see `zenav bench
learner`) while master weights, optimiser state, output layers and losses stay fp32; on
Pendulum-v1 SAC (3 seeds) and TD3 reached the same returns with it on as off.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from zenav.common.config import ConfigError

ALGOS = ("sac", "td3", "ddpg")
PROFILES = ("paper", "small")
DEVICES = ("cpu", "cuda")
MAX_N_STEP = 100
"""Longest n-step return accepted: gamma^100 is 0.37 at gamma 0.99, past that the target is mostly
off-policy rewards (Ape-X uses 3)."""

# Table 1, per algorithm. DDPG is TD3 with its tricks off: no target smoothing, no delay, one critic.
_PER_ALGO: dict[str, dict[str, Any]] = {
    "ddpg": {"actor_lr": 1e-4, "critic_lr": 1e-3, "policy_noise": 0.0, "noise_clip": 0.0, "policy_delay": 1},
    "td3": {"actor_lr": 1e-4, "critic_lr": 1e-3, "policy_noise": 0.2, "noise_clip": 0.5, "policy_delay": 2},
    "sac": {"actor_lr": 3e-4, "critic_lr": 3e-4, "policy_noise": 0.0, "noise_clip": 0.0, "policy_delay": 1},
}
_PER_PROFILE: dict[str, dict[str, Any]] = {
    "paper": {"hidden": (800, 600), "batch_size": 256, "buffer_size": 1_000_000, "learning_starts": 5_000},
    "small": {"hidden": (128, 128), "batch_size": 128, "buffer_size": 100_000, "learning_starts": 1_000},
}
# The fast default of `zenav train` (SAC at the small profile), chosen with `zenav bench solve` on the
# validation map (docs/results/solve/): learning rates 1e-3 for actor, critic and temperature, proportional prioritized
# replay, 3-step returns and a 300 000-row replay (the twelfth screen).
# Every other algorithm and profile keeps Table 1's rates and uniform replay.
_PER_PROFILE_ALGO: dict[tuple[str, str], dict[str, Any]] = {
    ("small", "sac"): {"actor_lr": 1e-3, "critic_lr": 1e-3, "alpha_lr": 1e-3, "prioritized": True, "n_step": 3,
                       "buffer_size": 300_000},
}
_DEFAULTS_ELSEWHERE: dict[str, Any] = {"alpha_lr": 3e-4, "prioritized": False, "n_step": 1}
"""What alpha_lr, prioritized and n_step are outside the table above (SAC's Table 1 rate; uniform replay; one-step targets)."""


def table1_settings(algo: str, profile: str) -> dict[str, Any]:
    """Every field `_PER_PROFILE_ALGO` sets for (profile, algo), at the value it has without that table: Table 1's
    rates, uniform replay, one-step targets and the profile's own replay capacity for the small SAC, nothing
    elsewhere. `zenav experiment` pins them, so its grid compares the algorithms as Table 1 has them."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
    if profile not in PROFILES:
        raise ConfigError(f"unknown profile {profile!r}; valid: {', '.join(PROFILES)}")
    without = {**_DEFAULTS_ELSEWHERE, **_PER_ALGO[algo], **_PER_PROFILE[profile]}
    return {name: without[name] for name in _PER_PROFILE_ALGO.get((profile, algo), {})}


@dataclass
class AlgoConfig:
    """Settings of one SAC / TD3 / DDPG learner; build with `algo_config(algo, profile, **overrides)`."""

    algo: str = "sac"
    """Which algorithm: "sac", "td3" or "ddpg"."""
    profile: str = "paper"
    """Size profile: "paper" (Table 1) or "small" (fast local runs); fills the None fields below."""
    hidden: tuple[int, ...] | None = None  # Table 1
    """Hidden ReLU layer widths of actor and critics; paper (800, 600)."""
    actor_lr: float | None = None  # Table 1
    """Adam learning rate of the actor: DDPG/TD3 1e-4, SAC 3e-4 (Table 1); 1e-3 for SAC at the small profile."""
    critic_lr: float | None = None  # Table 1
    """Adam learning rate of the critic(s): DDPG/TD3 1e-3, SAC 3e-4 (Table 1); 1e-3 for SAC at the small profile."""
    alpha_lr: float | None = None
    """Adam learning rate of SAC's log-temperature (same as SAC's other rates)."""
    batch_size: int | None = None  # Table 1
    """Transitions per gradient step; paper 256."""
    gamma: float = 0.99  # Table 1
    """Discount factor."""
    tau: float = 0.005  # Table 1
    """Polyak rate of the target networks: target += tau * (online - target)."""
    buffer_size: int | None = None  # Table 1
    """Replay capacity in transitions; paper 1e6."""
    policy_noise: float | None = None  # Table 1
    """Std of TD3's target-policy smoothing noise; 0.2 for TD3, 0 (off) for DDPG."""
    noise_clip: float | None = None  # Table 1
    """Clip range of the smoothing noise; 0.5 for TD3."""
    policy_delay: int | None = None  # Table 1
    """Critic steps per actor and target update; 2 for TD3, 1 for DDPG and SAC."""
    target_entropy: float = -3.0  # Table 1
    """SAC's target policy entropy for the auto-tuned temperature."""
    initial_alpha: float = 1.0
    """SAC's temperature before tuning (SB3's and CleanRL's starting value)."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise TD3/DDPG actors add to their actions while exploring."""
    n_step: int | None = None
    """Steps per return in the critic target: r_t + ... + gamma^(n-1) r_(t+n-1) + gamma^n Q'(s_(t+n)).

    1 is the paper's one-step target (Table 1), the default everywhere but the small profile's SAC,
    which uses 3 (as Ape-X, Horgan et al. 2018). Actors compute the
    returns (they learn n and gamma from the weights' meta); an episode that ends inside the window
    gives its last rows fewer steps, each with its own discount gamma^m."""
    learning_starts: int | None = None
    """Warm-up transitions collected with uniform random actions before the first update."""
    prioritized: bool | None = None
    """Proportional prioritized replay (Schaul et al. 2016, as in Ape-X) instead of uniform sampling (the paper's)."""
    per_alpha: float = 0.6
    """How strongly priorities skew sampling: P(i) ~ (|TD error_i| + per_eps)^alpha; 0 is uniform (Ape-X: 0.6)."""
    per_beta: float = 0.4
    """Importance-sampling exponent at the first update, annealed linearly to 1 (full correction); Ape-X: 0.4."""
    per_beta_updates: int = 100_000
    """Updates over which per_beta rises to 1 (about the length of a small-profile run)."""
    per_eps: float = 1e-6
    """Added to |TD error| so no row's priority is zero (Ape-X and Schaul et al. use 1e-6)."""
    policy_average: float = 0.0
    """Polyak rate of an averaged copy of the actor, updated after every actor step: avg += rate * (actor - avg).

    0 (the paper's, and the default) keeps no average. Above 0, the averaged actor is the policy the
    run delivers (checkpoints' policy entry, snapshots, best.pt, the learning curve, `zenav eval` and
    `zenav export`), while the actors keep exploring with the online one. Weight averaging of
    iterates (Polyak and Juditsky 1992; Nikishin et al. 2018 for deep RL) damps the policy churn
    between evaluations; 1 / rate is about the number of updates averaged over."""
    lr_anneal_updates: int = 0
    """Updates over which every learning rate (actor, critics, temperature) falls linearly to
    `lr_anneal_to` times its value, then stays there.

    0 (the paper's, and the default) keeps the rates constant. The schedule follows the update count,
    as `per_beta_updates` does, so a resumed run continues it where it stood. A falling rate trades
    the late run's learning speed for smaller steps, aimed at a policy that churns between
    evaluations once it is near its plateau (Stable-Baselines3 takes a learning-rate schedule for
    the same purpose; its SAC peer in `zenav bench solve` gets the same one)."""
    lr_anneal_to: float = 0.1
    """The fraction of each learning rate that `lr_anneal_updates` ends at (0 < fraction <= 1)."""
    mirror: bool = False
    """Replay augmentation by the task's left-right mirror symmetry: every second row of each sampled
    batch is replaced by its mirror-image twin (sectors reversed, bearing, w and the action's w
    negated; the reward, ending and discount the same), a transition of the mirrored world (exact but
    for the map grid's rounding of the cells newly seen; `common/symmetry.py`). Off by default (the
    paper has none, and the sixteenth screen turned it down); any algorithm. The env must be
    symmetric: a lidar mounted at an angle is refused."""
    critic_layer_norm: bool = False
    """Layer norm (per-critic gain and shift) after each hidden layer of the critics, before the ReLU.

    Not in the paper (off there). Ball et al. 2023 (RLPD) and Nauman et al. 2024 (BRO) use it to keep
    critics stable at high learning rates and update ratios."""
    parallel_update: bool = False
    """SAC only: the actor's and temperature's step runs in a second thread beside the critics' step.

    Both branches start from the parameters the update began with (each reads the other's networks
    through a copy taken then), a simultaneous step of the three losses instead of the sequential one
    (critics, then the actor against the updated critics; SB3's and CleanRL's order). Off by default:
    it needs a second idle core, and it paid only at the paper's size, where the matrix products
    dominate (1.6x one thread's updates/s, 1.2x two threads'); at the small profile Python's side of
    each operator holds the GIL for most of an update (docs/SCALING.md)."""
    split_update: bool = False
    """SAC only, CPU only: the actor's and temperature's step runs in a process of its own beside the critics' step.

    A second process escapes the GIL that holds `parallel_update` back at the small profile. The
    actor steps against the critics as they were before the update's critics' step (or up to four
    steps older when the policy process falls behind; then the learner waits), and the critics'
    target uses the last actor and temperature that process published; every batch gets one step of
    each (`learner/split.py`). Not bit-reproducible: the lag depends on timing."""
    bf16: bool = False
    """Run matmuls under bf16 autocast (fp32 master weights, fp32 losses); ~2-4x faster on AMX CPUs (AMX / AVX512-BF16 CPUs and CUDA do bf16 natively)."""
    compile: bool = False
    """Run each update's loss computations (SAC's and TD3/DDPG's critic targets and losses, and their
    actor losses; forward and backward) as `torch.compile`d graphs: the same arithmetic with the small
    profile's per-operator overhead fused away. The first update of each process compiles (tens of
    seconds on two cores; later runs on the machine reuse inductor's cache); a machine where compiling
    fails (no C++ compiler) logs a warning and goes on eager. Numerically the same up to float rounding.
    Off here (the library's API, `zenav experiment`); `zenav train`'s small SAC turns it on on the CPU
    (`deploy.runconfig.compile_by_default`; the seventeenth screen, docs/results/solve/screen-compile-10min/)."""
    device: str = "cpu"
    """Torch device of the learner: "cpu" or "cuda" (an error if CUDA is not available)."""
    seed: int = 0
    """Seed of network initialisation and of the update noise (same seed -> same weights)."""
    threads: int = 0
    """torch.set_num_threads for the learner process (0: leave torch's default); applied by the process, not here."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algo {self.algo!r}; valid: {', '.join(ALGOS)}")
        if self.profile not in PROFILES:
            raise ConfigError(f"unknown profile {self.profile!r}; valid: {', '.join(PROFILES)}")
        if self.device not in DEVICES:
            raise ConfigError(f"unknown device {self.device!r}; valid: {', '.join(DEVICES)}")
        defaults = {**_DEFAULTS_ELSEWHERE, **_PER_ALGO[self.algo], **_PER_PROFILE[self.profile],
                    **_PER_PROFILE_ALGO.get((self.profile, self.algo), {})}
        for name, value in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        self.hidden = tuple(int(width) for width in self.hidden)  # type: ignore[union-attr]
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"hidden must be one or more positive widths, got {self.hidden}")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "batch_size", "buffer_size", "policy_delay"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.policy_average < 1.0:
            raise ConfigError(f"policy_average must be in [0, 1) (0: off), got {self.policy_average}")
        if self.lr_anneal_updates < 0 or not 0.0 < self.lr_anneal_to <= 1.0:
            raise ConfigError(f"need lr_anneal_updates >= 0 (0: constant rates) and 0 < lr_anneal_to <= 1, got "
                              f"lr_anneal_updates={self.lr_anneal_updates}, lr_anneal_to={self.lr_anneal_to}")
        if not (0.0 < self.tau <= 1.0 and 0.0 <= self.gamma <= 1.0):
            raise ConfigError(f"need 0 < tau <= 1 and 0 <= gamma <= 1, got tau={self.tau}, gamma={self.gamma}")
        for name in ("policy_noise", "noise_clip", "exploration_noise", "learning_starts", "threads"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("parallel_update", "split_update"):
            if getattr(self, name) and self.algo != "sac":
                raise ConfigError(f"{name} is for SAC (its actor and critic steps); {self.algo} has none")
        if self.split_update and self.parallel_update:
            raise ConfigError("split_update and parallel_update are two ways to run SAC's policy step beside its "
                              "critics' step (a process or a thread); choose one")
        if self.compile and self.parallel_update:  # two threads would trace and compile the graphs at once
            raise ConfigError("compile runs the update's losses as compiled graphs in one thread; parallel_update's "
                              "second thread is not supported with it (split_update, a process, is)")
        if self.split_update and self.device != "cpu":
            raise ConfigError(f"split_update shares CPU memory between two processes; it runs on device 'cpu', not "
                              f"{self.device!r}")
        if not 1 <= self.n_step <= MAX_N_STEP:
            raise ConfigError(f"n_step must be 1 (one-step targets) to {MAX_N_STEP}, got {self.n_step}")
        if self.n_step > 1 and self.gamma == 0:  # every row's discount gamma^m would be 0, which the learner refuses
            raise ConfigError("n_step > 1 needs gamma > 0")
        if not (self.per_alpha >= 0 and 0 <= self.per_beta <= 1):
            raise ConfigError(f"need per_alpha >= 0 and 0 <= per_beta <= 1, got per_alpha={self.per_alpha}, "
                              f"per_beta={self.per_beta}")
        if not (self.per_beta_updates >= 1 and self.per_eps > 0):
            raise ConfigError(f"need per_beta_updates >= 1 and per_eps > 0, got per_beta_updates={self.per_beta_updates}, "
                              f"per_eps={self.per_eps}")

    def lr_scale(self, updates: int) -> float:
        """The factor on every learning rate for the update after `updates` earlier ones (1.0 without annealing)."""
        if not self.lr_anneal_updates:
            return 1.0
        return 1.0 - (1.0 - self.lr_anneal_to) * min(1.0, updates / self.lr_anneal_updates)

    @property
    def n_critics(self) -> int:
        """Twin critics for SAC and TD3, one for DDPG."""
        return 1 if self.algo == "ddpg" else 2


WEIGHTS_EVERY = 50
"""Updates between weight broadcasts where `LearnerServiceConfig.weights_every` is left as None (the paper
profile and every algorithm but the small SAC)."""


@dataclass
class LearnerServiceConfig:
    """How the learner paces, publishes, logs, checkpoints and stops (the algorithm's own settings are AlgoConfig)."""

    samples_per_insert: float | None = None
    """Replay samples drawn per inserted transition (Reverb's unit); None: one batch per transition, i.e. one update per env step, except for `zenav train`'s small-profile SAC, where None means half a batch (one update per two env steps)."""
    samples_per_insert_tolerance: float = 1000.0
    """How far, in transitions, the data may run ahead of or behind that ratio before actors wait or updates wait."""
    min_replay_size: int | None = None
    """Transitions in replay before the first update; None: the algorithm's learning_starts (at least one batch)."""
    max_updates_per_step: int = 32
    """Upper bound on gradient updates in one `step()`, so ingest, weights and status stay responsive."""
    max_items_per_step: int = 256
    """Upper bound on stream items drained in one `step()`."""
    weights_every: int | None = None
    """Publish actor weights every this many updates (version 0 goes out at start); None: every
    `WEIGHTS_EVERY` = 50, except for `zenav train`'s small-profile SAC, where None means every 10
    (`FAST_SAC_WEIGHTS_EVERY`: chosen by `zenav bench solve`, the confirmation of 2026-12-22)."""
    checkpoint_every_s: float = 60.0
    """Write run_dir/latest.pt at least this often, in seconds (0: only by updates and at the end).

    A learner that dies loses at most this much training. Measured here: a checkpoint without the
    replay buffer takes ~0.1-0.3 s (13 MB at the paper profile), under 0.5% of a minute; with a full
    1e6-row buffer (`save_replay`) 3.8 s and 298 MB, so with it on choose ~300 s (about 1.3%)."""
    checkpoint_every_updates: int = 0
    """Also write it every this many updates (0: off)."""
    snapshot_every_s: float = 0.0
    """Keep the greedy policy every this many wall-clock seconds as run_dir/snapshots/s<seconds>-u<updates>.pt (0: off).

    A snapshot is the checkpoint's policy entry with the run's counters and clock (tens of kB at the
    small profile, ~1 ms to write), so `zenav eval --checkpoint` reads it and `zenav bench solve`
    evaluates the learning curve after the run, without an evaluation competing with training."""
    log_every: int = 500
    """Log metrics every this many updates."""
    log_every_s: float = 30.0
    """... and at least this often in seconds, so the warm-up and a throttled learner still show up."""
    episode_window: int = 100
    """Recent episodes the success / collision / timeout rates and mean return are taken over."""
    save_replay: bool = False
    """Put the replay buffer's filled rows in checkpoints (~214 MB at 1e6 transitions), for an exact resume."""
    max_updates: int | None = None
    """Stop after this many updates in total (a resumed run counts its earlier ones)."""
    max_env_steps: int | None = None
    """Stop after this many transitions received in total."""
    max_seconds: float | None = None
    """Stop after this many wall-clock seconds of this `run()` call."""
    idle_wait_s: float = 0.005
    """How long `run()` waits when a step found nothing to ingest and no update to do (no busy spin)."""
    credit_floor: int = 1
    """Smallest credit share an actor gets while there is any allowance (no actor starves on rounding)."""
    max_abs_reward: float = 1000.0
    """Rows with |reward| above this (or above twice the env's goal / collision reward, if larger), times n_step, are dropped."""
    range_tolerance: float = 1e-3
    """Slack on the observation bounds and the [-1, 1] action range before a row counts as out of range."""
    newcomer_rows: int = 1024
    """Rows a sender may insert before the first credits naming it went out (its first frames)."""
    credit_overshoot_rows: int = 256
    """Rows a sender may be beyond its allowance (its last frame may go over: the gate checks before a whole
    frame); rows further beyond are dropped and do not count toward its credits."""
    max_senders: int = 1024
    """Senders tracked at once; rows from further new ones are dropped until silent ones are forgotten."""
    new_senders_burst: int = 64
    """New senders admitted at once ..."""
    new_senders_per_s: float = 0.5
    """... and per second after that (a flood of made-up sender ids cannot fill replay)."""
    sender_timeout_s: float = 300.0
    """A sender silent this long is forgotten (its totals go to status' "evicted"); 0: never."""
    divergence_skip_limit: int = 5
    """Non-finite losses in a row that are skipped before the algorithm is rolled back to the last good state."""
    max_rollbacks: int = 10
    """Rollbacks before the learner stops as diverged (a run that cannot recover still ends)."""
    good_state_every: int = 1000
    """Keep the algorithm's state in memory as "last good" every this many updates (and at start)."""

    @property
    def publish_every(self) -> int:
        """The updates between weight broadcasts: `weights_every`, or `WEIGHTS_EVERY` when it is left as None."""
        return WEIGHTS_EVERY if self.weights_every is None else self.weights_every

    def __post_init__(self) -> None:
        for name in ("max_updates_per_step", "max_items_per_step", "weights_every", "log_every", "episode_window",
                     "max_senders", "divergence_skip_limit", "good_state_every"):
            if name == "weights_every" and self.weights_every is None:  # the default: resolved by publish_every
                continue
            if getattr(self, name) < 1:
                raise ConfigError(f"learner {name} must be at least 1, got {getattr(self, name)}")
        for name in ("min_replay_size", "max_updates", "max_env_steps"):  # None: off; a number: a real bound
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ConfigError(f"learner {name} must be at least 1 (or left out), got {getattr(self, name)}")
        for name in ("samples_per_insert", "max_seconds"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ConfigError(f"learner {name} must be positive (or left out), got {getattr(self, name)}")
        for name in ("samples_per_insert_tolerance", "log_every_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"learner {name} must be positive, got {getattr(self, name)}")
        for name in ("checkpoint_every_s", "checkpoint_every_updates", "snapshot_every_s", "idle_wait_s", "credit_floor"):
            if getattr(self, name) < 0:
                raise ConfigError(f"learner {name} must be >= 0, got {getattr(self, name)}")


def algo_config(algo: str, profile: str = "paper", **overrides: Any) -> AlgoConfig:
    """The Table 1 settings of `algo` ("sac" | "td3" | "ddpg") at `profile` ("paper" | "small"), with overrides.

    Unknown override names raise ConfigError (a ValueError) naming the valid ones.
    """
    known = {f.name for f in dataclasses.fields(AlgoConfig)} - {"algo", "profile"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigError(f"unknown AlgoConfig setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return AlgoConfig(algo=algo, profile=profile, **overrides)

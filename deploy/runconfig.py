"""One training run's settings: TOML tables and CLI flags land in one `RunConfig`.

    [run]      top-level fields below (algo, reward, map, budgets, actors...)
    [env]      common.sim.EnvConfig (and [env.slam], [env.rewards])
    [algo]     learner.config.AlgoConfig overrides (lr, batch_size, bf16, threads...)
    [learner]  learner.config.LearnerServiceConfig (ratio, weights_every, checkpoints...)
    [actor]    actors.actor.ActorConfig pacing (steps_per_publish, envs_per_actor)

One source of truth: a setting that two tables can name (`map` and `reward` in [run] and [env];
`algo`, `profile` and `seed` in [run] and [algo]; the budget as [run] steps / minutes and
[learner] max_env_steps / max_seconds) is what the run uses wherever it is given; given in both
tables with different values it is an error naming both (never one silently replacing the
other). Command-line flags come last and win over the file. The resolved values are written
back into every place that holds them, so config.json records what the run used.
Every name is checked against its allowed values and every number against its range at load
time, with the field and the allowed values in the message.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav.common.config import ConfigError, check_fields, from_dict, load_toml
from zenav.common import procedural
from zenav.common.maps import BUILTIN_MAPS
from zenav.common.sim import EnvConfig
from zenav.common.symmetry import check_mirror_symmetric
from zenav.common.types import ACT_DIM, OBS_DIM
from zenav.learner.config import WEIGHTS_EVERY, AlgoConfig, LearnerServiceConfig, algo_config, table1_settings

TABLES = ("run", "env", "algo", "learner", "actor")
ACTOR_KEYS = ("steps_per_publish", "envs_per_actor")
"""What an [actor] table may set."""

DEFAULT_RUN = "zenav"
"""The default run name: two commands on one machine meet without flags."""
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where a local learner listens and actors connect when no endpoint is given."""
FAST_SAC_UPDATES_PER_ENV_STEP = 0.5
"""`zenav train`'s default update-to-data ratio for SAC at the small profile (when [learner]
samples_per_insert is not given): one update per two env steps, so the actor, which has cores to
spare, feeds the learner fresher data (measured with `zenav bench solve`, docs/results/solve/).
One update per four env steps with a 300 000-row replay was ahead at 5 minutes (3 seeds,
docs/results/solve/screen-5min/) but behind on validation at 10 minutes, `make train`'s budget
(docs/results/solve/confirm-10min/), so the 10-minute default stays here. Every other algorithm
and profile keeps one update per env step unless the config says otherwise."""
FAST_SAC_WEIGHTS_EVERY = 10
"""`zenav train`'s default for the small-profile SAC's weight broadcasts (when [learner] weights_every is
not given): every 10 updates instead of `learner.config.WEIGHTS_EVERY` = 50, so the actors act with
a policy at most 10 updates old. Over seven 10-minute seeds each, interleaved with the default of
the day, it reached 95% on validation in 5 of 7 (median 515 s) against 2 of 7 (median beyond 10
minutes), with the median of the last three snapshots 88.5% against 88.0%
(docs/results/solve/confirm-weights-10min/ and screen-anneal-10min/). Every other algorithm and
profile keeps 50 (the paper-sized actor is 2 MB a broadcast)."""

FAST_SAC_MAP = "procedural:train+train+train+rooms+stubs"
"""`zenav train`'s default training world for the small-profile SAC (when the config and flags name no
map): `train` for three episodes in five, a new `rooms` world for the fourth and a new `stubs` world
(thin wall stubs with free ends, common/procedural.py) for the fifth, per env and episode. The rooms
share was adopted first: over five 10-minute seeds each, interleaved with the default of the day on
`train`, it reached 95% on validation sooner and sat higher on it at the end
(docs/results/solve/screen-mix-10min/); the stubs share then did the same against that mix
(docs/results/solve/screen-stubs-10min/). Every other algorithm and profile, `zenav experiment` and
`--profile paper` train on `train`."""


@dataclass
class RunConfig:
    name: str = DEFAULT_RUN
    """Run name: the Zenoh key prefix zenav/<name>/..."""
    algo: str = "sac"
    """sac | td3 | ddpg."""
    profile: str = "small"
    """Network/batch profile: paper (Table 1) or small."""
    reward: str = "dense"
    """sparse | slam | dense."""
    map: str = "train"
    """Training map."""
    eval_map: str = "validation"
    """Unseen map the greedy policy is evaluated on during training (the validation map; test maps at the end)."""
    eval_every_steps: int = 20_000
    """Evaluate the greedy policy every this many env steps (0: never)."""
    eval_episodes: int = 64
    """Episodes per evaluation (the map's fixed goal list)."""
    stop_at_success: float | None = None
    """End the run at the first greedy evaluation on eval_map whose success rate is at least this
    (0 < rate <= 1), that policy kept as best.pt; None: train for the whole budget. A stop decided on
    the validation map: evaluate the test maps afterwards."""
    actors: int = 0
    """Actor processes (0: one per free core, at least one)."""
    envs_per_actor: int = 16
    """Robots per actor (one vector-env call steps them all)."""
    steps: int | None = None
    """Budget in env steps (transitions); None: use minutes."""
    minutes: float | None = None
    """Budget in wall-clock minutes; None with steps None: 10 minutes."""
    seed: int = 0
    """Seeds everything; actor i uses seed + 1000 i."""
    run_dir: str | None = None
    """Where checkpoints and logs go (default runs/<name>-<algo>-<reward>-<time>)."""
    listen: str = DEFAULT_ENDPOINT
    """Learner endpoint (local runs listen on loopback)."""
    two_core: bool = False
    """The local two-core mode: one learner + one actor pinned to fit two cores, small profile."""
    env: EnvConfig = field(default_factory=EnvConfig)
    algo_overrides: dict[str, Any] = field(default_factory=dict)
    learner: LearnerServiceConfig = field(default_factory=LearnerServiceConfig)
    steps_per_publish: int = 4
    """Env steps per transitions frame of each actor."""
    restart_backoff_s: float = 0.5
    """`zenav train`'s supervisor: seconds before a dead child's first restart, doubled for each further
    restart of it within a minute (at most 10 s)."""
    max_restarts: int = 5
    """`zenav train`'s supervisor: restarts of one child within a minute that fail the run as crash-looping."""

    def algo_config(self) -> AlgoConfig:
        overrides = dict(self.algo_overrides)
        overrides.setdefault("bf16", bf16_by_default(self.profile, overrides.get("device", "cpu")))
        return algo_config(self.algo, self.profile, seed=self.seed, **overrides)

    def env_config(self) -> EnvConfig:
        return dataclasses.replace(self.env, map=self.map, reward=self.reward)

    def resolved_actors(self) -> int:
        if self.actors > 0:
            return self.actors
        return max(1, (os.cpu_count() or 2) - 1)

    def budget(self) -> tuple[int | None, float | None]:
        """(max env steps, max seconds)."""
        if self.steps is None and self.minutes is None:
            return None, 600.0
        return self.steps, None if self.minutes is None else self.minutes * 60.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def write(self, run_dir: Path) -> Path:
        """run_dir/config.json: the settings the run used (what `zenav learner --resume` reads back)."""
        path = Path(run_dir) / "config.json"
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def read(cls, run_dir: str | Path) -> RunConfig:
        """The settings `write` left in run_dir/config.json (ConfigError if it is not a run directory)."""
        path = Path(run_dir) / "config.json"
        if not path.is_file():
            raise ConfigError(f"{run_dir}: not a run directory (no config.json)")
        return from_dict(cls, json.loads(path.read_text()), str(path))


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def _open_on_the_cpu(key: str, algo_overrides: dict[str, Any]) -> bool:
    """What the small SAC's CPU defaults (split update, compiled graphs) share: `key` not given, no
    parallel update asked for (neither goes with it), the learner on the CPU."""
    return key not in algo_overrides and not algo_overrides.get("parallel_update") and \
        algo_overrides.get("device", "cpu") == "cpu"


def split_by_default(algo_overrides: dict[str, Any]) -> bool:
    """Whether `zenav train`'s small SAC takes the split update (SAC's policy step in a process of its own):
    where the config leaves it open, on the CPU, beside no parallel update, with two or more cores. It
    made ~1.6x the updates per second and reached 80% on validation sooner (docs/results/solve/
    screen-split-10min/); on one core the two processes would only take turns."""
    return _open_on_the_cpu("split_update", algo_overrides) and usable_cores() >= 2


def compile_by_default(algo_overrides: dict[str, Any]) -> bool:
    """Whether `zenav train`'s small SAC runs its update's loss computations as compiled graphs
    (`AlgoConfig.compile`): where the config leaves it open, on the CPU, beside no parallel update.
    It made more updates per second and passed the seventeenth screen and its confirmation seeds
    (docs/results/solve/screen-compile-10min/). A machine where compiling fails goes on eagerly."""
    return _open_on_the_cpu("compile", algo_overrides)


def bf16_by_default(profile: str, device: str) -> bool:
    """bf16 autocast by default at the paper profile where the hardware does bf16 natively; never at the small one.

    At (128, 128) and batch 128 an update is bound by per-operator overhead, not by its matrix
    products, so bf16 does not pay there: on an AVX512-BF16 CPU (2026-12-24, one thread, interleaved
    windows) the small SAC's update was 1.01-1.02x faster in fp32 and its split update 1.06-1.07x,
    while the paper profile's was 2.3x faster in bf16. `--bf16` still turns it on.
    """
    return profile == "paper" and bf16_is_fast(device)


def bf16_is_fast(device: str) -> bool:
    """Whether the hardware does bf16 matmuls natively (AMX / AVX512-BF16, or CUDA): the paper profile's bf16 default.

    There it is ~2x faster at the paper profile with the same learning (fp32 master weights and
    fp32 output layers and losses); elsewhere bf16 on a CPU is slower than fp32.
    """
    if device == "cuda":
        return True
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " amx_bf16" in flags or " avx512_bf16" in flags


def _one_value(run: dict[str, Any], key: str, table: dict[str, Any], table_name: str, table_key: str, where: str,
               convert=lambda v: v) -> None:
    """Move `table[table_key]` into `run[key]`; both given and different is an error naming both."""
    if table_key not in table:
        return
    given = table.pop(table_key)
    value = convert(given)
    if key in run and run[key] != value:
        raise ConfigError(f"{where}: [run] {key} = {run[key]!r} and [{table_name}] {table_key} = {given!r} disagree; "
                          f"they are one setting: give it once")
    run[key] = value


def validate_map(value: Any, field_name: str) -> None:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{field_name} must be a map name or file, got {value!r}")
    try:
        if procedural.parse(value) is not None:
            return  # a procedural family (checked by parse)
    except ValueError as err:
        raise ConfigError(f"{field_name} {value!r}: {err}") from None
    if value not in BUILTIN_MAPS and not Path(value).is_file():
        raise ConfigError(f"{field_name} {value!r}: not a built-in map ({', '.join(BUILTIN_MAPS)}), not procedural:<family> "
                          f"and no such map YAML file")


def validate_run_config(cfg: RunConfig) -> None:
    """Names against their allowed values, numbers against their ranges; ConfigError naming the field."""
    if not cfg.name or any(c in cfg.name for c in "/*?#$ "):
        raise ConfigError(f"name (the run name, a Zenoh key part) must be non-empty without / * ? # $ or spaces, got {cfg.name!r}")
    validate_map(cfg.map, "map")
    validate_map(cfg.eval_map, "eval_map")
    for name, low in (("eval_every_steps", 0), ("eval_episodes", 1), ("actors", 0), ("envs_per_actor", 1),
                      ("steps_per_publish", 1), ("seed", 0)):
        if getattr(cfg, name) < low:
            raise ConfigError(f"{name} must be >= {low}, got {getattr(cfg, name)}")
    if cfg.stop_at_success is not None:
        if not 0.0 < cfg.stop_at_success <= 1.0:
            raise ConfigError(f"stop_at_success must be in (0, 1] (a success rate), got {cfg.stop_at_success}")
        if cfg.eval_every_steps == 0:
            raise ConfigError("stop_at_success needs greedy evaluations: set eval_every_steps > 0 (--eval-every)")
    if cfg.max_restarts < 0:
        raise ConfigError(f"max_restarts must be >= 0, got {cfg.max_restarts}")
    if not 0.0 <= cfg.restart_backoff_s <= 60.0:
        raise ConfigError(f"restart_backoff_s must be in [0, 60] seconds, got {cfg.restart_backoff_s}")
    if cfg.steps is not None and cfg.steps < 1:
        raise ConfigError(f"steps must be >= 1, got {cfg.steps}")
    if cfg.minutes is not None and not cfg.minutes > 0:
        raise ConfigError(f"minutes must be > 0, got {cfg.minutes}")
    algo = cfg.algo_config()  # algo, profile, device and every [algo] value, with their own messages
    env = cfg.env_config()
    try:
        env.validate()
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"[env] {err}") from None
    if algo.mirror:
        try:
            check_mirror_symmetric(env, OBS_DIM, ACT_DIM)
        except ValueError as err:
            raise ConfigError(f"[algo] {err}") from None


def load_run_config(path: str | Path | None, *, algo_flags: dict[str, Any] | None = None,
                    learner_flags: dict[str, Any] | None = None, env_flags: dict[str, Any] | None = None,
                    table1: bool = False, **flags: Any) -> RunConfig:
    """Defaults, then the TOML file, then the flags that were given (None = not given).

    `table1`: every algorithm at any profile as Table 1 has it (rates, uniform replay, one-step targets, the
    profile's own replay capacity: `learner.config.table1_settings`) unless the file or a flag names a
    setting, and no fast-SAC update ratio (the experiment grid's comparisons).

    `flags` are RunConfig fields (plus `device`, `bf16` and `threads`, which go to [algo]);
    `algo_flags`, `learner_flags` and `env_flags` are [algo], [learner] and [env] keys from the command line.
    """
    data: dict[str, Any] = {}
    where = str(path) if path else "flags"
    if path is not None:
        raw = load_toml(path)
        unknown = sorted(set(raw) - set(TABLES))
        if unknown:
            raise ConfigError(f"{path}: unknown table(s) {', '.join(unknown)}; use [run], [env], [algo], [learner], [actor]")
        for table in TABLES:
            if table in raw and not isinstance(raw[table], dict):
                raise ConfigError(f"{path}: {table} must be a table [{table}], got {raw[table]!r}")
        data = dict(raw.get("run", {}))
        for key, table in (("env", "[env]"), ("learner", "[learner]"), ("algo_overrides", "[algo]")):
            if key in data:
                raise ConfigError(f"{path}: [run] {key} = {data[key]!r}: these settings go in their own table {table}")
        env = dict(raw.get("env", {}))
        algo = dict(raw.get("algo", {}))
        learner = dict(raw.get("learner", {}))
        actor = dict(raw.get("actor", {}))
        for key in ("map", "reward"):
            _one_value(data, key, env, "env", key, where)
        for key in ("algo", "profile", "seed"):
            _one_value(data, key, algo, "algo", key, where)
        _one_value(data, "steps", learner, "learner", "max_env_steps", where)
        _one_value(data, "minutes", learner, "learner", "max_seconds", where,
                   convert=lambda s: s / 60.0 if isinstance(s, (int, float)) and not isinstance(s, bool) else s)
        bad_actor = sorted(set(actor) - set(ACTOR_KEYS))
        if bad_actor:
            raise ConfigError(f"{path}: [actor] unknown setting(s) {', '.join(bad_actor)}; known: {', '.join(ACTOR_KEYS)}")
        for key in ACTOR_KEYS:
            _one_value(data, key, actor, "actor", key, where)
        data["env"] = env
        data["learner"] = learner
        data["algo_overrides"] = check_fields(AlgoConfig, algo, f"{where} [algo]")
    map_given = "map" in data or flags.get("map") is not None
    cfg = from_dict(RunConfig, data, where)
    changes = {k: v for k, v in flags.items() if v is not None}
    algo_changes = {k: changes.pop(k) for k in ("device", "bf16", "threads") if k in changes}
    algo_changes.update({k: v for k, v in (algo_flags or {}).items() if v is not None})
    changes = check_fields(RunConfig, changes, "flags")
    cfg = dataclasses.replace(cfg, **changes)
    if algo_changes:
        cfg.algo_overrides = {**cfg.algo_overrides, **check_fields(AlgoConfig, algo_changes, "flags")}
    for key in ("algo", "profile", "seed"):
        if key in cfg.algo_overrides:
            raise ConfigError(f"{where}: [algo] {key}: set it as the run's {key} (--{key} or [run] {key})")
    env_changes = {k: v for k, v in (env_flags or {}).items() if v is not None}
    if env_changes:
        for key in ("map", "reward"):
            if key in env_changes:
                raise ConfigError(f"flags: the env's {key} is the run's {key} (--{key})")
        cfg.env = dataclasses.replace(cfg.env, **check_fields(EnvConfig, env_changes, "flags"))
    learner_changes = {k: v for k, v in (learner_flags or {}).items() if v is not None}
    if learner_changes:
        cfg.learner = from_dict(LearnerServiceConfig, {**dataclasses.asdict(cfg.learner), **learner_changes}, "flags")
    if table1:  # every algorithm as Table 1 has it, whatever the profile (`zenav experiment` compares them)
        cfg.algo_overrides = {**table1_settings(cfg.algo, cfg.profile), **cfg.algo_overrides}
    elif cfg.profile == "small" and cfg.algo == "sac":
        if cfg.learner.samples_per_insert is None:
            batch = cfg.algo_config().batch_size
            cfg.learner = dataclasses.replace(cfg.learner, samples_per_insert=FAST_SAC_UPDATES_PER_ENV_STEP * batch)
        if split_by_default(cfg.algo_overrides):
            cfg.algo_overrides = {**cfg.algo_overrides, "split_update": True}
        if compile_by_default(cfg.algo_overrides):
            cfg.algo_overrides = {**cfg.algo_overrides, "compile": True}
        if cfg.learner.weights_every is None:
            cfg.learner = dataclasses.replace(cfg.learner, weights_every=FAST_SAC_WEIGHTS_EVERY)
        if not map_given:
            cfg.map = FAST_SAC_MAP
    if cfg.learner.weights_every is None:  # everything else: the service's default, written out for config.json
        cfg.learner = dataclasses.replace(cfg.learner, weights_every=WEIGHTS_EVERY)
    validate_run_config(cfg)
    # one source of truth: the resolved values everywhere they are held, so config.json records what runs
    max_steps, max_seconds = cfg.budget()
    cfg.env = dataclasses.replace(cfg.env, map=cfg.map, reward=cfg.reward)
    cfg.learner = dataclasses.replace(cfg.learner, max_env_steps=max_steps, max_seconds=max_seconds)
    return cfg


def default_run_dir(cfg: RunConfig) -> Path:
    import time

    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.name}-{cfg.algo}-{cfg.reward}-{stamp}"

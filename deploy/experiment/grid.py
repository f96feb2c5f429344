"""`zenav experiment`: the paper's grid (§5), algorithms x rewards x seeds: train, evaluate, report.

Every config trains on the `train` map (`train_map`: any other map, e.g. `procedural:mixed`) with the
same settings (profile, budget, shared TOML), its greedy learning curve on `validation`; each finished
config's policy is then evaluated once on the unseen test maps (`eval_maps`: sparse, cluttered, rooms by
default), and one report covers them all. Which policy (`test_policy`): `final`, the last checkpoint
(latest.pt), or `best`, the one the learning curve rated highest on the validation map (best.pt: early
stopping decided on validation alone, never on a test map). The layout under `out/`:

    experiment.json                       the manifest: settings and each config's state (resumable)
    runs/<algo>-<reward>-s<seed>/         training run dirs (latest.pt, metrics.jsonl, final_status.json)
    eval/<map>/<algo>-<reward>-s<seed>/   evaluation dirs (episodes.json, summary.json, meta.json); -best
                                          after the name for test_policy best
    report/report.md                      experiment/report.py: write_report + the sections across training seeds
    report/seeds.md                       experiment/seed_report.py alone (seed_*.csv/.json, figures/profile_*.png)
    data/<algo>-<reward>-s<seed>/         compact, committable data (experiment/seed_data.py), per config as it
                                          finishes: summary.json, metrics.jsonl.gz, eval-<map>.csv.gz (--data DIR
                                          puts it elsewhere); `zenav report --from-data DIR` rebuilds seeds.md

Decisions: the experiment sets map = train_map, eval_map = validation, algo, reward, seed, profile, the
budget and save_replay = true (checkpoints carry the replay buffer, so resuming or raising the
budget continues exactly) over whatever the shared TOML says; everything else comes from the TOML. Every
evaluation uses seed 0 (EVAL_SEED), so all configs see the same goals and lidar noise.

Resuming: a config whose training finished is never retrained, an evaluation that is already
written for the current checkpoint (same policy version, episodes, readable files) is never
redone, and the report is only rebuilt when an evaluation changed. A training run cut off mid-way
continues from its latest.pt (train_inproc and learner_main call Learner.resume when run_dir
holds one) or, without one, starts again in a clean run dir. An env-steps budget counts the
resumed steps (the checkpoint's counters); a minutes budget gets what is left of it, where a
killed attempt is credited with the time up to its last checkpoint (latest.pt's mtime).
A rerun with a larger budget (steps and/or minutes raised, nothing else changed) continues every trained
config from its latest.pt to the new budget, one learning curve across both attempts, and redoes its
evaluations; a lower budget or any other change is refused (the checkpoints are past it or differ).

Seeds: `write_report` has one row per evaluation directory and, when several share a config,
labels them `SAC-Dense [sac-dense-s0]`, so its tables and tests are per seed; the sections added
at the end of report.md aggregate across the seeds: seed_aggregate (mean/std and pooled Wilson), then
experiment/seed_report.py over the compact data (IQM and mean with stratified-bootstrap intervals,
probability of improvement, performance profiles, steps to 90 % and churn on the validation map,
McNemar and jerk tests per seed with Holm's correction). Seeds per config: `seeds`, or per pattern
`seeds_for` (`--seeds-for 'sac-*=0-4'`, or a seed plan TOML, `load_seed_plan`).
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import datetime as _dt
import hashlib
import json
import shutil
import statistics
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from zenav.common.config import ConfigError
from zenav.common.rewards import REWARD_NAMES
from zenav.learner.config import ALGOS, PROFILES

TRAIN_MAP = "train"
"""Every config trains here (§5.1)."""
LEARNING_CURVE_MAP = "validation"
"""The greedy learning curve during training is drawn on the validation map: no decision during training
looks at a test map (the committed 80k/160k results predate it and used sparse)."""
EVAL_MAPS = ("sparse", "cluttered", "rooms")
"""The unseen test maps (§5.1, Figure 7, and the harder `rooms`), each evaluated once per final checkpoint."""
EVAL_SEED = 0
"""Seed of every evaluation (lidar noise): the same for all configs, so their episodes pair up."""
TRANSPORTS = ("zenoh", "inproc")
MANIFEST = "experiment.json"
MANIFEST_VERSION = 1
TEST_POLICIES = ("final", "best")
"""Which policy of a trained config the test maps evaluate: its last checkpoint, or best.pt (chosen on validation)."""
MIN_RESUME_SECONDS = 1.0
"""A minutes budget with less than this left counts as spent."""


BUDGET_KEYS = ("steps", "minutes")
"""Settings a rerun may raise on an existing dir (the trained configs then continue); lowering is refused."""


def _is_raise(old: Any, new: Any) -> bool:
    """A budget that grows (a finite one may not become unlimited or appear from nothing)."""
    return old is not None and new is not None and new > old


class ExperimentError(ConfigError):
    """An experiment that cannot run as asked (bad names, no budget, settings that differ from out/'s)."""


@dataclass
class ExperimentSpec:
    """What `zenav experiment` runs; the CLI flags land here one to one."""

    out: Path
    """Experiment directory (resumable: rerun with the same settings to continue)."""
    algos: tuple[str, ...] = ALGOS
    """Learning algorithms, a subset of sac, td3, ddpg."""
    rewards: tuple[str, ...] = REWARD_NAMES
    """Reward functions, a subset of sparse, slam, dense."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds; each (algo, reward) trains once per seed (unless seeds_for names other seeds for it)."""
    seeds_for: tuple[tuple[str, tuple[int, ...]], ...] = ()
    """Per-config seeds: (pattern, seeds) pairs, the first pattern (fnmatch on "algo-reward", e.g. "sac-*",
    "*-dense") that matches a config gives its seeds; a config no pattern matches trains `seeds`."""
    data: Path | None = None
    """Compact results folder (experiment/seed_data.py), written config by config; None: out/data."""
    profile: str = "paper"
    """Network/batch profile: paper (Table 1: the experiment's default) or small."""
    minutes: float | None = None
    """Training budget per config in wall-clock minutes."""
    steps: int | None = None
    """Training budget per config in env steps (with minutes too: whichever comes first)."""
    episodes: int = 64  # §4.2
    """Evaluation episodes per test map."""
    config: str | None = None
    """A TOML ([run], [env], [algo], [learner], [actor]) applied to every config."""
    transport: str = "zenoh"
    """zenoh: learner + actor processes (roles/supervisor.py); inproc: one process (roles/inproc_run.py)."""
    actors: int | None = None
    """Actor processes per config (zenoh); None: the TOML's or one per free core."""
    train_map: str = TRAIN_MAP
    """Where every config trains (a built-in map, a map file, `procedural:<family>`, an `X-dynamic` map)."""
    eval_maps: tuple[str, ...] = EVAL_MAPS
    """The test maps, each evaluated once per final checkpoint. Not one of the settings a rerun must repeat:
    a rerun that names more maps evaluates the trained configs on the new ones as well."""
    eval_env: tuple[tuple[str, Any], ...] = ()
    """Env settings every test-map evaluation uses instead of the checkpoint's (`zenav eval --env`), e.g.
    (("accel_limits", True),): every policy driven with the robot's acceleration limits. Recorded with each
    evaluation; a rerun with other values redoes the evaluations, not the training."""
    test_policy: str = "final"
    """The policy the test maps evaluate: "final" (latest.pt, the end of the budget) or "best" (best.pt, the
    learning curve's highest success on the validation map, the latest among equals: early stopping chosen
    on validation). Like eval_env, not a setting a rerun must repeat: a rerun with the other value redoes
    the evaluations (into eval/<map>/<name>-best for best), not the training."""
    listen: str | None = None
    """The learners' Zenoh endpoint (zenoh transport); None: the TOML's or the default. Not a setting of
    the results: two experiments on one machine (disjoint configs, one data folder) need two ports."""

    def validate(self) -> None:
        """Raise ExperimentError with the reason when the spec cannot run."""
        for kind, names, known in (("algo", self.algos, ALGOS), ("reward", self.rewards, REWARD_NAMES)):
            if not names:
                raise ExperimentError(f"no {kind}s given; choose from {', '.join(known)}")
            unknown = [n for n in names if n not in known]
            if unknown:
                raise ExperimentError(f"unknown {kind}(s) {', '.join(map(repr, unknown))}; choose from {', '.join(known)}")
        for pattern, seeds in (("", self.seeds), *self.seeds_for):
            where = f" for {pattern!r}" if pattern else ""
            if not seeds:
                raise ExperimentError(f"no seeds given{where}")
            if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
                raise ExperimentError(f"seeds must be integers >= 0, got {list(seeds)}{where}")
            if pattern and not any(fnmatch.fnmatchcase(f"{a}-{r}", pattern) for a in ALGOS for r in REWARD_NAMES):
                raise ExperimentError(f"seed pattern {pattern!r} matches no config (algo-reward, e.g. sac-dense, sac-*, *-dense)")
        if self.profile not in PROFILES:
            raise ExperimentError(f"unknown profile {self.profile!r}; choose from {', '.join(PROFILES)}")
        if self.transport not in TRANSPORTS:
            raise ExperimentError(f"unknown transport {self.transport!r}; choose from {', '.join(TRANSPORTS)}")
        if self.minutes is None and self.steps is None:
            raise ExperimentError("no training budget: give minutes (--budget-minutes M) or steps (--steps N) per config")
        if self.minutes is not None and not self.minutes > 0:
            raise ExperimentError(f"minutes must be > 0, got {self.minutes}")
        if self.steps is not None and self.steps < 1:
            raise ExperimentError(f"steps must be >= 1, got {self.steps}")
        if self.actors is not None and self.actors < 1:
            raise ExperimentError(f"actors must be >= 1, got {self.actors}")
        if self.episodes < 1:
            raise ExperimentError(f"episodes must be >= 1, got {self.episodes}")
        if self.test_policy not in TEST_POLICIES:
            raise ExperimentError(f"unknown test policy {self.test_policy!r}; choose from {', '.join(TEST_POLICIES)}")
        from zenav.common.maps import load_map

        if not self.eval_maps:
            raise ExperimentError("no test maps given (--eval-maps)")
        if len(set(self.eval_maps)) != len(self.eval_maps):
            raise ExperimentError(f"a test map is named twice: {', '.join(self.eval_maps)}")
        if self.eval_env:
            from zenav.actors.evaluate import EvalError, eval_env_config

            try:
                eval_env_config({"env": {}}, self.eval_maps[0], dict(self.eval_env))
            except EvalError as err:
                raise ExperimentError(f"--eval-env: {err}") from None
        for map_name in self.eval_maps:
            try:
                goals = load_map(map_name).goals
            except (ValueError, OSError, KeyError) as err:
                raise ExperimentError(f"test map {map_name!r}: {err}") from None
            if goals is not None and self.episodes > len(goals):
                raise ExperimentError(f"map {map_name} ships {len(goals)} goals; asked for {self.episodes} episodes")
        if self.config is not None and not Path(self.config).is_file():
            raise ExperimentError(f"{self.config}: no such config file")

    def seeds_of(self, algo: str, reward: str) -> tuple[int, ...]:
        """The training seeds of one config: the first matching seeds_for pattern's, else `seeds`."""
        for pattern, seeds in self.seeds_for:
            if fnmatch.fnmatchcase(f"{algo}-{reward}", pattern):
                return tuple(seeds)
        return tuple(self.seeds)

    def grid(self) -> list[ConfigKey]:
        """Every (algo, reward, seed), duplicates dropped, in the given order."""
        return [ConfigKey(a, r, s) for a in dict.fromkeys(self.algos) for r in dict.fromkeys(self.rewards)
                for s in dict.fromkeys(self.seeds_of(a, r))]  # fmt: skip

    @property
    def data_dir(self) -> Path:
        return Path(self.out) / "data" if self.data is None else Path(self.data)

    def settings(self) -> dict[str, Any]:
        """What every config of one experiment dir must share (a rerun with other values is refused)."""
        text = Path(self.config).read_bytes() if self.config else b""
        return {"profile": self.profile, "minutes": self.minutes, "steps": self.steps, "train_map": self.train_map,
                "learning_curve_map": LEARNING_CURVE_MAP,
                "config": str(self.config) if self.config else None,
                "config_sha256": hashlib.sha256(text).hexdigest() if self.config else None}  # fmt: skip


class ConfigKey(NamedTuple):
    algo: str
    reward: str
    seed: int

    @property
    def name(self) -> str:
        """The run and eval directory name, sac-dense-s0."""
        return f"{self.algo}-{self.reward}-s{self.seed}"


def load_seed_plan(path: str | Path) -> tuple[tuple[int, ...] | None, tuple[tuple[str, tuple[int, ...]], ...]]:
    """A seed plan TOML: (its default seeds or None, its (pattern, seeds) pairs in file order).

        [seeds]
        default = [0, 1, 2]            # every config no pattern below matches
        "sac-*" = [0, 1, 2, 3, 4]      # fnmatch patterns on "algo-reward"; the first match wins
        "*-dense" = [0, 1, 2, 3, 4]

    A value is a list of integers or a "first-last" range string ("0-4").
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            table = tomllib.load(fh).get("seeds")
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ExperimentError(f"{path}: not a readable seed plan ({err})") from None
    if not isinstance(table, dict) or not table:
        raise ExperimentError(f"{path}: needs a [seeds] table (default = [...], \"<algo>-<reward>\" = [...])")
    default, pairs = None, []
    for key, value in table.items():
        seeds = parse_seeds(value, f"{path}: seeds[{key!r}]")
        if key == "default":
            default = seeds
        else:
            pairs.append((str(key), seeds))
    return default, tuple(pairs)


def parse_seeds(value: Any, where: str = "seeds") -> tuple[int, ...]:
    """[0, 1, 2], "0,1,2" or "0-4" (both ends included) as a tuple of seeds."""
    if isinstance(value, str):
        parts: list[Any] = []
        for part in value.split(","):
            first, dash, last = part.strip().partition("-")
            try:
                parts += list(range(int(first), int(last) + 1)) if dash else [int(first)]
            except ValueError:
                raise ExperimentError(f"{where}: expected seeds such as 0,1,2 or 0-4, got {value!r}") from None
        value = parts
    if not isinstance(value, list) or not value or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in value):
        raise ExperimentError(f"{where}: expected a non-empty list of seeds >= 0, got {value!r}")
    return tuple(dict.fromkeys(value))


# ------------------------------------------------------------------------------------- manifest


class Manifest:
    """out/experiment.json: settings and, per config, its training state and evaluations.

    Config entry: state (pending | training | trained | failed), run_dir, checkpoint, policy_version,
    env_steps, updates, stop_reason, trained_s (training wall time credited so far, for a minutes
    budget), attempt_started (epoch seconds of the running attempt), error, and evals: map ->
    {dir, episodes, policy_version, success_rate, collision_rate, timeout_rate, wall_s, written}. Paths
    are relative to out/. Written atomically, and only when something changed.
    """

    def __init__(self, out: Path, settings: dict[str, Any]) -> None:
        self.path = out / MANIFEST
        self._written = ""
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text())
            except json.JSONDecodeError as err:
                raise ExperimentError(f"{self.path}: not valid JSON ({err}); fix or remove it") from None
            if data.get("version") != MANIFEST_VERSION:
                raise ExperimentError(f"{self.path}: manifest version {data.get('version')}, expected {MANIFEST_VERSION}")
            differ = {k: (data["settings"].get(k), v) for k, v in settings.items() if data["settings"].get(k) != v}
            raised = {k: d for k, d in differ.items() if k in BUDGET_KEYS and _is_raise(*d)}
            if raised and len(raised) == len(differ):
                self._raise_budget(data, raised)
                differ = {}
            if differ:
                details = "; ".join(f"{k}: {old!r} there, {new!r} now" for k, (old, new) in differ.items())
                raise ExperimentError(f"{out} was started with other settings ({details}); rerun with the same "
                                      "settings to continue it, or use a new --out")  # fmt: skip
            self.data = data
            self._written = self.path.read_text()
        else:
            self.data = {"version": MANIFEST_VERSION, "settings": settings, "configs": {}}

    @staticmethod
    def _raise_budget(data: dict[str, Any], raised: dict[str, tuple[Any, Any]]) -> None:
        """A larger budget on a finished dir: its trained configs continue from their latest.pt."""
        for key, (old, new) in raised.items():
            data["settings"][key] = new
            _say(f"raising the {key} budget per config from {old} to {new}: trained configs continue from "
                 "their checkpoints (their evaluations are redone)")  # fmt: skip
        for entry in data["configs"].values():
            if entry.get("state") == "trained":
                entry["state"] = "training"  # train_config resumes it unless its checkpoint already meets the budget
                entry.setdefault("budget_raised_from", {}).update({k: old for k, (old, _) in raised.items()})

    def entry(self, key: ConfigKey) -> dict[str, Any]:
        return self.data["configs"].setdefault(key.name, {
            "algo": key.algo, "reward": key.reward, "seed": key.seed, "state": "pending",
            "run_dir": f"runs/{key.name}", "trained_s": 0.0, "attempts": 0, "evals": {},
        })  # fmt: skip

    def save(self) -> None:
        text = json.dumps(self.data, indent=1, sort_keys=True, default=str)
        if text == self._written:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(text)
        tmp.replace(self.path)
        self._written = text


# ----------------------------------------------------------------------------------------- steps


def run_config(spec: ExperimentSpec, key: ConfigKey, run_dir: Path, minutes: float | None):
    """The RunConfig of one config: the shared TOML, then the experiment's fixed settings."""
    from zenav.deploy.runconfig import load_run_config

    cfg = load_run_config(
        spec.config, name=f"zenav-{key.name}", algo=key.algo, reward=key.reward, profile=spec.profile, seed=key.seed,
        map=spec.train_map, eval_map=LEARNING_CURVE_MAP, steps=spec.steps, minutes=minutes, run_dir=str(run_dir),
        actors=spec.actors, listen=spec.listen, table1=True,  # at the small profile too: the grid compares the algorithms as Table 1 has them
    )
    # the replay buffer goes into every checkpoint: a resumed or extended config learns on as if never stopped
    # (without it the buffer restarts empty, refills, and the curve visibly dips); a full buffer costs
    # ~4 s and ~300 MB a write at the paper profile, so every 5 minutes (~1.3%) rather than every minute
    cfg.learner = dataclasses.replace(cfg.learner, save_replay=True,
                                      checkpoint_every_s=max(cfg.learner.checkpoint_every_s, 300.0))
    return cfg


def _checkpoint_counters(checkpoint: Path) -> tuple[dict[str, Any], int]:
    """(the learner counters, the policy version) stored in a checkpoint."""
    from zenav.actors.evaluate import load_policy

    policy, config = load_policy(checkpoint)
    return dict(config.get("counters") or {}), int(policy.version)


def _mark_trained(entry: dict[str, Any], checkpoint: Path, stop_reason: str | None) -> None:
    counters, version = _checkpoint_counters(checkpoint)
    identity = (version, counters.get("env_steps"), counters.get("updates"))
    if (entry.get("policy_version"), entry.get("env_steps"), entry.get("updates")) != identity:
        entry["evals"] = {}  # another checkpoint: its evaluations are stale
    entry.update(state="trained", checkpoint=str(Path(entry["run_dir"]) / "latest.pt"), policy_version=version,
                 env_steps=counters.get("env_steps"), updates=counters.get("updates"), stop_reason=stop_reason,
                 error=None, attempt_started=None)  # fmt: skip


def train_config(spec: ExperimentSpec, key: ConfigKey, manifest: Manifest) -> bool:
    """Train one config unless it is done; True if it is trained now. Raises KeyboardInterrupt when stopped."""
    out = Path(spec.out)
    entry = manifest.entry(key)
    run_dir = out / entry["run_dir"]
    checkpoint = run_dir / "latest.pt"
    if entry["state"] == "trained" and checkpoint.is_file():
        return True
    if checkpoint.is_file():
        # a killed attempt trained until its last checkpoint: credit that time to a minutes budget
        started = entry.get("attempt_started")
        if started is not None and checkpoint.stat().st_mtime > started:
            entry["trained_s"] = float(entry.get("trained_s", 0.0)) + checkpoint.stat().st_mtime - started
        counters, _ = _checkpoint_counters(checkpoint)
        steps_done = spec.steps is not None and int(counters.get("env_steps", 0)) >= spec.steps
        time_done = spec.minutes is not None and spec.minutes * 60 - entry["trained_s"] < MIN_RESUME_SECONDS
        if steps_done or time_done:  # it reached its budget and was stopped before the manifest said so
            _mark_trained(entry, checkpoint, "budget reached (found on resume)")
            manifest.save()
            return True
    else:
        if run_dir.exists():  # an attempt that left no checkpoint: start again from scratch
            shutil.rmtree(run_dir)
        entry["trained_s"] = 0.0
        entry["evals"] = {}
    minutes = None if spec.minutes is None else spec.minutes - entry["trained_s"] / 60
    cfg = run_config(spec, key, run_dir, minutes)
    entry.update(state="training", attempt_started=time.time(), attempts=int(entry.get("attempts", 0)) + 1, error=None)
    manifest.save()
    t0 = time.monotonic()
    try:
        if spec.transport == "inproc":
            from zenav.deploy.roles.inproc_run import train_inproc

            result = train_inproc(cfg, progress=None)
        else:
            from zenav.deploy.roles.supervisor import train_distributed

            result = train_distributed(cfg, progress=None)
    except KeyboardInterrupt:
        entry["trained_s"] = float(entry["trained_s"]) + time.monotonic() - t0
        entry["attempt_started"] = None
        manifest.save()
        raise
    except Exception as err:  # one config failing (divergence, a foreign checkpoint) does not end the grid
        entry.update(state="failed", error=f"{type(err).__name__}: {err}", attempt_started=None)
        entry["trained_s"] = float(entry["trained_s"]) + time.monotonic() - t0
        manifest.save()
        return False
    entry["trained_s"] = float(entry["trained_s"]) + time.monotonic() - t0
    entry["attempt_started"] = None
    # stopped by a signal (or any clean end before the budget): unfinished, the next run continues from latest.pt
    if result.interrupted or (not result.learner_failed and not result.budget_met):
        entry["state"] = "training"
        manifest.save()
        raise KeyboardInterrupt
    if result.learner_failed or not checkpoint.is_file():
        entry.update(state="failed", error=f"learner exit code {result.learner_exitcode}, stop reason {result.stop_detail!r}"
                                           + ("" if checkpoint.is_file() else ", no latest.pt"))  # fmt: skip
        manifest.save()
        return False
    _mark_trained(entry, checkpoint, result.stop_detail)
    entry["final_eval_success_rate"] = result.eval_success_rate
    manifest.save()
    return True


class TestedPolicy(NamedTuple):
    """The policy file a config's test maps evaluate, and what the manifest records of it."""

    path: Path
    version: int
    record: dict[str, Any]
    """Added to each evaluation record: {} for the final checkpoint; for best.pt, policy "best" and when
    (env steps) and how well (success rate) the learning curve rated it on the validation map."""


def tested_policy(spec: ExperimentSpec, entry: dict[str, Any]) -> TestedPolicy:
    """The final checkpoint or the run's best.pt (spec.test_policy); ExperimentError if best.pt is missing."""
    out = Path(spec.out)
    if spec.test_policy == "final":
        return TestedPolicy(out / entry["checkpoint"], int(entry["policy_version"]), {})
    path = out / entry["run_dir"] / "best.pt"
    if not path.is_file():
        raise ExperimentError(f"{path.parent}: no best.pt, so --test-policy best has no policy to test (the learning curve "
                              "never ran: [run] eval_every_steps = 0?)")  # fmt: skip
    from zenav.deploy.roles.build import chosen_on

    counters, version = _checkpoint_counters(path)
    chosen = chosen_on(counters, LEARNING_CURVE_MAP)
    if chosen is None:
        raise ExperimentError(f"{path}: chosen on {counters.get('eval_map')!r}, not on the validation map "
                              f"{LEARNING_CURVE_MAP!r}; --test-policy best tests only a policy chosen there")  # fmt: skip
    return TestedPolicy(path, version, {"policy": "best", "chosen_at_env_steps": chosen[0], "chosen_success_rate": chosen[1]})


def _eval_is_current(out: Path, entry: dict[str, Any], map_name: str, episodes: int, eval_env: dict[str, Any],
                     tested: TestedPolicy) -> bool:
    from zenav.deploy.experiment.report_inputs import ReportError, load_eval_dir

    record = entry["evals"].get(map_name)
    if not record or record.get("episodes") != episodes or record.get("policy_version") != tested.version:
        return False
    if record.get("policy", "final") != tested.record.get("policy", "final"):
        return False
    if (record.get("env_overrides") or {}) != eval_env:
        return False
    try:
        load_eval_dir(out / record["dir"])
    except ReportError:
        return False
    return True


def evaluate_config(spec: ExperimentSpec, key: ConfigKey, manifest: Manifest) -> None:
    """Evaluate a trained config on each test map whose evaluation is missing or stale."""
    from zenav.actors.evaluate import evaluate

    out = Path(spec.out)
    entry = manifest.entry(key)
    overrides = dict(spec.eval_env)
    tested = tested_policy(spec, entry)
    for map_name in spec.eval_maps:
        if _eval_is_current(out, entry, map_name, spec.episodes, overrides, tested):
            continue
        rel = f"eval/{map_name}/{key.name}" + ("-best" if tested.record else "")
        summary = evaluate(tested.path, map_name, spec.episodes, out / rel, seed=EVAL_SEED, env_overrides=overrides or None)
        rates = summary["rates"]
        entry["evals"][map_name] = {
            "dir": rel, "episodes": summary["episodes"], "policy_version": tested.version,
            "success_rate": rates["success"], "collision_rate": rates["collision"], "timeout_rate": rates["timeout"],
            "wall_s": round(summary["wall_s"], 3), "written": round(time.time(), 3),
            **({"env_overrides": overrides} if overrides else {}), **tested.record,
        }  # fmt: skip
        manifest.save()


def write_config_data(spec: ExperimentSpec, key: ConfigKey, manifest: Manifest) -> list[str]:
    """The config's compact data (experiment/seed_data.py) under spec.data_dir; returns the files that changed.

    Written after each config's evaluation (and for configs found done), so a stopped grid loses at most
    the config in flight; only changed files are rewritten.
    """
    from zenav.deploy.experiment.report_inputs import load_eval_dir
    from zenav.deploy.experiment.seed_data import write_run_data

    out = Path(spec.out)
    entry = manifest.entry(key)
    # only evaluations made with this experiment's evaluation settings: a map evaluated earlier under other
    # --eval-env values or of the other --test-policy (and not named again) stays out of the data rather
    # than mixing two settings
    current = dict(spec.eval_env)
    maps = [m for m in spec.eval_maps if m in entry["evals"]]
    maps += [m for m in entry["evals"] if m not in spec.eval_maps and (entry["evals"][m].get("env_overrides") or {}) == current
             and entry["evals"][m].get("policy", "final") == spec.test_policy]  # fmt: skip
    episodes = {m: load_eval_dir(out / entry["evals"][m]["dir"]).episodes for m in maps}
    summary = {
        "name": key.name, "algo": key.algo, "reward": key.reward, "seed": key.seed, "profile": spec.profile,
        "budget": {"steps": spec.steps, "minutes": spec.minutes}, "train_map": spec.train_map,
        "learning_curve_map": LEARNING_CURVE_MAP, "eval_seed": EVAL_SEED, "eval_maps": maps,
        "config_sha256": manifest.data["settings"].get("config_sha256"),
        **{k: entry.get(k) for k in ("env_steps", "updates", "policy_version", "stop_reason", "trained_s", "attempts",
                                     "budget_raised_from")},
        "evals": {m: {k: v for k, v in entry["evals"][m].items() if k not in ("dir", "written", "wall_s")} for m in maps},
        **({"test_policy": spec.test_policy} if spec.test_policy != "final" else {}),  # absent: the final checkpoint
    }  # fmt: skip
    return write_run_data(spec.data_dir, key.name, summary, episodes, out / entry["run_dir"] / "metrics.jsonl")


# ---------------------------------------------------------------------------------------- report


def seed_aggregate(manifest: Manifest, keys: list[ConfigKey], maps: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per (map, algo, reward): success rate over the training seeds (mean, std, min, max) and pooled."""
    from zenav.common.metrics import wilson_interval
    from zenav.deploy.experiment import paper_numbers

    rows = []
    for map_name in maps:
        for algo, reward in dict.fromkeys((k.algo, k.reward) for k in keys):
            evals = [manifest.entry(k)["evals"][map_name] for k in keys
                     if (k.algo, k.reward) == (algo, reward) and map_name in manifest.entry(k)["evals"]]  # fmt: skip
            if not evals:
                continue
            rates = [e["success_rate"] for e in evals]
            successes = sum(round(e["success_rate"] * e["episodes"]) for e in evals)
            episodes = sum(e["episodes"] for e in evals)
            low, high = wilson_interval(successes, episodes)
            rows.append({
                "map": map_name, "algo": algo, "reward": reward, "seeds": len(evals),
                "mean": statistics.fmean(rates), "std": statistics.stdev(rates) if len(rates) > 1 else None,
                "min": min(rates), "max": max(rates), "pooled_successes": successes, "pooled_episodes": episodes,
                "pooled_ci_low": low, "pooled_ci_high": high,
                "paper_pct": paper_numbers.success_rate_pct(algo, reward, map_name),
            })  # fmt: skip
    return rows


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}%"


def _seeds_text(spec: ExperimentSpec) -> str:
    by_seeds: dict[tuple[int, ...], list[str]] = {}
    for a in dict.fromkeys(spec.algos):
        for r in dict.fromkeys(spec.rewards):
            by_seeds.setdefault(spec.seeds_of(a, r), []).append(f"{a}-{r}")
    if len(by_seeds) == 1:
        return ", ".join(map(str, next(iter(by_seeds))))
    return "; ".join(f"{', '.join(map(str, seeds))} for {', '.join(names)}" for seeds, names in by_seeds.items())


def _seed_section(spec: ExperimentSpec, rows: list[dict[str, Any]]) -> list[str]:
    from zenav.deploy.experiment.report_inputs import config_label

    budget = " and ".join(([f"{spec.steps:,} env steps"] if spec.steps else []) + ([f"{spec.minutes:g} min"] if spec.minutes else []))
    md = ["## Experiment: success rate across training seeds", "",
          f"Profile `{spec.profile}`, budget {budget} per config on `{spec.train_map}`, transport `{spec.transport}`, "
          f"{spec.episodes} evaluation episodes per map (eval seed {EVAL_SEED}), training seeds "
          f"{_seeds_text(spec)}. The sections above show each seed's checkpoint as its own "
          "config (`[<algo>-<reward>-s<seed>]` when a config has several seeds); here the seeds are aggregated: mean "
          "and sample std of the per-seed success rates, their range, and all seeds' episodes pooled with a 95 % Wilson "
          "interval (the pooled interval ignores the between-seed variance, so it is optimistic).", ""]  # fmt: skip
    header = ["Map", "Config", "Seeds", "Mean", "Std", "Min-max", "Pooled", "95% Wilson (pooled)", "Paper"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        cells = [r["map"], config_label(r["algo"], r["reward"]), str(r["seeds"]), _pct(r["mean"]), _pct(r["std"]),
                 f"{_pct(r['min'])}-{_pct(r['max'])}", f"{r['pooled_successes']}/{r['pooled_episodes']}",
                 f"[{_pct(r['pooled_ci_low'])}, {_pct(r['pooled_ci_high'])}]",
                 "–" if r["paper_pct"] is None else f"{r['paper_pct']:.2f}%"]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return md + lines + [""]


def write_experiment_report(spec: ExperimentSpec, manifest: Manifest, keys: list[ConfigKey],
                            from_data: set[ConfigKey] | frozenset[ConfigKey] = frozenset()) -> Path:
    """experiment/report.py: write_report over every evaluation, then the across-seeds section and tables
    (that one also over `from_data`, the configs done in the data folder before this dir existed)."""
    from zenav.deploy.experiment.report import write_report

    out = Path(spec.out)
    eval_dirs = [out / manifest.entry(k)["evals"][m]["dir"] for m in spec.eval_maps for k in keys if m in manifest.entry(k)["evals"]]
    train_dirs = [out / manifest.entry(k)["run_dir"] for k in keys
                  if (out / manifest.entry(k)["run_dir"] / "metrics.jsonl").is_file()]  # fmt: skip
    report_dir = out / "report"
    report = write_report(eval_dirs, report_dir, train_dirs)
    rows = seed_aggregate(manifest, keys, spec.eval_maps)
    with report.open("a") as fh:
        fh.write("\n".join(_seed_section(spec, rows)) + "\n")
    (report_dir / "seed_aggregate.json").write_text(json.dumps(rows, indent=1))
    with (report_dir / "seed_aggregate.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["map"])
        writer.writeheader()
        writer.writerows(rows)
    lines = write_data_report(spec.data_dir, report_dir, heading="##", maps=spec.eval_maps,
                              runs={k.name for k in keys if manifest.entry(k)["evals"]} | {k.name for k in from_data})  # fmt: skip
    with report.open("a") as fh:
        fh.write("\n" + "\n".join(lines) + "\n")
    return report


def write_data_report(data_dir: Path, out: Path, heading: str = "#", runs: set[str] | None = None,
                      reps: int | None = None, maps: tuple[str, ...] = EVAL_MAPS) -> list[str]:
    """The across-seeds report (experiment/seed_report.py) from a compact data folder alone: out/seeds.md etc.

    `runs`: only these run folders (default: all); the test maps in `maps`' order, then any other.
    """
    from zenav.deploy.experiment import seed_stats
    from zenav.deploy.experiment.seed_data import load_data, load_maps
    from zenav.deploy.experiment.seed_report import write_seed_report

    data = [r for r in load_data(data_dir) if runs is None or r.name in runs]
    seen = list(dict.fromkeys(m for r in data for m in r.evals))
    order = [m for m in maps if m in seen] + [m for m in seen if m not in maps]
    return write_seed_report(data, out, order, load_maps(data_dir), reps=reps or seed_stats.DEFAULT_REPS, heading=heading)


def _report_inputs(manifest: Manifest, keys: list[ConfigKey], maps: tuple[str, ...]) -> list[Any]:
    """What the report is made of; an unchanged list means the report on disk is current."""
    return [[k.name, m, e["evals"][m]["dir"], e["evals"][m].get("written"), e["evals"][m]["episodes"]]
            for k in keys for e in [manifest.entry(k)] for m in maps if m in e["evals"]]  # fmt: skip


# ------------------------------------------------------------------------------------ the driver


def _say(message: str) -> None:
    print(f"{time.strftime('%H:%M:%S')} {message}", flush=True)


def _rates_text(entry: dict[str, Any], maps: tuple[str, ...]) -> str:
    return ", ".join(f"{m} {_pct(entry['evals'][m]['success_rate'])}" if m in entry["evals"] else f"{m} –" for m in maps)


def _summary_table(spec: ExperimentSpec, manifest: Manifest, keys: list[ConfigKey], rows: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    from zenav.deploy.experiment.report_inputs import config_label

    table = Table(title=f"zenav experiment {spec.out}: success rate on the unseen maps ({spec.episodes} episodes each)")
    for column in ("Config", "Seed", "State", "Steps", "Train s", *spec.eval_maps):
        table.add_column(column, justify="left" if column in ("Config", "State") else "right")
    for k in keys:
        e = manifest.entry(k)
        state = e["state"] if not e.get("error") else f"{e['state']}: {e['error'][:60]}"
        table.add_row(config_label(k.algo, k.reward), str(k.seed), state, f"{e.get('env_steps') or 0:,}",
                      f"{e.get('trained_s', 0):.0f}",
                      *[_pct(e["evals"][m]["success_rate"]) if m in e["evals"] else "–" for m in spec.eval_maps])  # fmt: skip
    if any(len(spec.seeds_of(k.algo, k.reward)) > 1 for k in keys):
        by_config = {(r["algo"], r["reward"], r["map"]): r for r in rows}
        table.add_section()
        for algo, reward in dict.fromkeys((k.algo, k.reward) for k in keys):
            cells = []
            for m in spec.eval_maps:
                r = by_config.get((algo, reward, m))
                std = "" if r is None or r["std"] is None else f"±{100 * r['std']:.1f}"
                cells.append("–" if r is None else f"{100 * r['mean']:.1f}{std}%")
            table.add_row(config_label(algo, reward), "all", "mean±std", "", "", *cells)
    Console().print(table)


def _data_is_complete(spec: ExperimentSpec, manifest: Manifest, key: ConfigKey) -> bool:
    """A config finished elsewhere (another machine or a lost experiment dir): its compact data folder
    holds every test map's evaluation and was written under this experiment's settings. Asked only for
    configs this dir's manifest has never started: a manifest that knows the config decides itself."""
    path = spec.data_dir / key.name / "summary.json"
    if not path.is_file():
        return False
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    evals = summary.get("evals") or {}
    return (summary.get("profile") == spec.profile and summary.get("budget") == {"steps": spec.steps, "minutes": spec.minutes}
            and summary.get("train_map") == spec.train_map and summary.get("learning_curve_map") == LEARNING_CURVE_MAP
            and summary.get("config_sha256") == manifest.data["settings"].get("config_sha256")
            and all(evals.get(m, {}).get("episodes") == spec.episodes
                    and (evals.get(m, {}).get("env_overrides") or {}) == dict(spec.eval_env)
                    and evals.get(m, {}).get("policy", "final") == spec.test_policy for m in spec.eval_maps)
            and all((spec.data_dir / key.name / f"eval-{m}.csv.gz").is_file() for m in spec.eval_maps))  # fmt: skip


def _evals_are_current(spec: ExperimentSpec, entry: dict[str, Any]) -> bool:
    """Every test map evaluated with this experiment's settings and test policy (a trained config)."""
    try:
        tested = tested_policy(spec, entry)
    except ExperimentError:
        return False  # evaluate_config says why
    return all(_eval_is_current(spec.out, entry, m, spec.episodes, dict(spec.eval_env), tested) for m in spec.eval_maps)


def _save_data(spec: ExperimentSpec, key: ConfigKey, manifest: Manifest, tag: str) -> None:
    changed = write_config_data(spec, key, manifest)
    if changed:
        _say(f"{tag}: compact data written to {spec.data_dir / key.name} ({', '.join(changed)})")


def run_experiment(spec: ExperimentSpec) -> Path:
    """Train, evaluate and report every config of the grid (resumably); returns report.md's path."""
    spec = dataclasses.replace(spec, out=Path(spec.out))
    spec.validate()
    keys = spec.grid()
    spec.out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(spec.out, spec.settings())
    run_config(spec, keys[0], spec.out / "runs" / keys[0].name, spec.minutes)  # the shared TOML's errors, before any work
    from zenav.deploy.experiment.seed_data import write_maps

    write_maps(spec.data_dir, list(spec.eval_maps))  # the test maps' difficulty, for the report (once)
    started = time.monotonic()
    from_data: set[ConfigKey] = set()
    for index, key in enumerate(keys, 1):
        entry = manifest.entry(key)
        tag = f"[{index}/{len(keys)}] {key.name}"
        # a config this dir never started (a fresh dir on another machine) whose committed data is complete
        if entry["state"] == "pending" and not entry["attempts"] and _data_is_complete(spec, manifest, key):
            _say(f"{tag}: done already, its compact data in {spec.data_dir / key.name} matches this experiment's settings")
            from_data.add(key)
            continue
        todo_train = not (entry["state"] == "trained" and (spec.out / entry["run_dir"] / "latest.pt").is_file())
        if not todo_train and _evals_are_current(spec, entry):
            _save_data(spec, key, manifest, tag)  # a data folder lost or from before this code: (re)written
            _say(f"{tag}: done already ({_rates_text(entry, spec.eval_maps)})")
            continue
        t0 = time.monotonic()
        if todo_train:
            how = "resuming from latest.pt" if (spec.out / entry["run_dir"] / "latest.pt").is_file() else "training"
            _say(f"{tag}: {how} ({spec.transport}, {spec.profile} profile)")
        else:
            _say(f"{tag}: evaluating")
        if not train_config(spec, key, manifest):
            _say(f"{tag}: FAILED after {time.monotonic() - t0:.0f} s: {entry.get('error')}")
            continue
        t_eval = time.monotonic()
        try:
            evaluate_config(spec, key, manifest)
        except Exception as err:  # e.g. a TOML whose env the checkpoint's policy does not fit; a rerun tries again
            entry["error"] = f"evaluation: {type(err).__name__}: {err}"
            manifest.save()
            _say(f"{tag}: evaluation FAILED: {entry['error']}")
            continue
        if entry.get("error"):
            entry["error"] = None
            manifest.save()
        _save_data(spec, key, manifest, tag)
        _say(f"{tag}: finished in {time.monotonic() - t0:.0f} s (eval {time.monotonic() - t_eval:.0f} s), "
             f"{entry.get('env_steps') or 0:,} env steps; success {_rates_text(entry, spec.eval_maps)}")  # fmt: skip
    inputs = _report_inputs(manifest, keys, spec.eval_maps)
    if not inputs and from_data:  # nothing trained here: the data folder holds every result (zenav report --from-data)
        _say(f"experiment {spec.out}: all {len(keys)} configs are done in {spec.data_dir}; "
             f"zenav report --from-data {spec.data_dir} --out DIR builds their report")
        return spec.data_dir
    if not inputs:
        failed = [f"{k.name}: {manifest.entry(k).get('error')}" for k in keys]
        raise ExperimentError("no config was trained and evaluated: " + "; ".join(failed))
    report = spec.out / "report" / "report.md"
    inputs += [[k.name, "data", (spec.data_dir / k.name / "summary.json").stat().st_mtime_ns] for k in sorted(from_data)]
    recorded = manifest.data.get("report") or {}
    if recorded.get("inputs") != inputs or not report.is_file():
        report = write_experiment_report(spec, manifest, keys, from_data)
        manifest.data["report"] = {"inputs": inputs, "path": "report/report.md",
                                   "written": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}  # fmt: skip
        manifest.save()
    _summary_table(spec, manifest, keys, seed_aggregate(manifest, keys, spec.eval_maps))
    failed = [k.name for k in keys if k not in from_data and (manifest.entry(k)["state"] != "trained"
                                                               or not set(spec.eval_maps) <= set(manifest.entry(k)["evals"]))]
    _say(f"experiment {spec.out}: {len(keys) - len(failed)}/{len(keys)} configs trained and evaluated in "
         f"{time.monotonic() - started:.0f} s" + (f"; failed: {', '.join(failed)}" if failed else "") + f"; report {report}")
    return report


__all__ = ["ExperimentSpec", "ExperimentError", "ConfigKey", "run_experiment", "write_data_report", "load_seed_plan",
           "parse_seeds", "EVAL_MAPS", "TRAIN_MAP", "MANIFEST"]

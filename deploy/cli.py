"""The `zenav` command line: parse and dispatch (the names are a contract: docs/DESIGN.md, "The command line")."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from zenav.common.config import ConfigError
from zenav.deploy.cliflags import (OneLineParser, add_dataclass_flags, choice_list, dataclass_flags, int_list, key_values,
                                   nonnegative_int, positive_float, positive_int, print_error, versions_line)
from zenav.deploy.roles.results import EXIT_INTERRUPTED
from zenav.deploy.runconfig import DEFAULT_ENDPOINT as DEFAULT_LISTEN


def _run_key_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-key-file", dest="run_key_file", metavar="FILE",
                   help="the run's shared key: every frame carries an HMAC-SHA256 tag with it and frames without the "
                        "right one are refused (docs/THREATS.md); the same as setting ZENAV_RUN_KEY_FILE")


def _use_run_key(args: argparse.Namespace) -> None:
    """--run-key-file: checked here (one line if unreadable), then handed to every transport end and child process."""
    path = getattr(args, "run_key_file", None)
    if path:
        from zenav.common.codec import KEY_FILE_ENV, FrameAuth

        FrameAuth.from_file(path)  # a missing, unreadable or too-short key fails now, not in a child
        os.environ[KEY_FILE_ENV] = str(Path(path).resolve())


def _run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE.toml", help="settings file ([run], [env], [algo], [learner], [actor] tables)")
    p.add_argument("--run", dest="name", help="run name, the Zenoh key prefix (default: zenav)")
    p.add_argument("--algo", choices=["sac", "td3", "ddpg"], help="learning algorithm (default: sac)")
    p.add_argument("--reward", choices=["sparse", "slam", "dense"], help="reward function (default: dense)")
    p.add_argument("--profile", choices=["paper", "small"], help="network/batch profile (default: small; paper = Table 1)")
    p.add_argument("--map", help="training map: a built-in map (train|validation|sparse|cluttered|rooms|empty, each also X-dynamic), procedural:FAMILY[+FAMILY...] or a map YAML (default: train)")
    p.add_argument("--eval-map", dest="eval_map", help="unseen map for the greedy learning curve (default: validation)")
    p.add_argument("--eval-every", dest="eval_every_steps", type=nonnegative_int, help="env steps between greedy evaluations on the eval map (0: off; default 20000)")
    p.add_argument("--stop-at-success", dest="stop_at_success", type=float, metavar="RATE",
                   help="end the run at the first greedy evaluation on the eval map with at least this success rate "
                        "(0 < RATE <= 1), its policy kept as best.pt (default: train for the whole budget)")
    p.add_argument("--steps", type=positive_int, help="budget in env steps (the run stops at it, at most one actor frame over)")
    p.add_argument("--minutes", type=positive_float, help="budget in wall-clock minutes (default budget: 10 minutes)")
    p.add_argument("--seed", type=nonnegative_int, help="random seed (default: 0)")
    p.add_argument("--run-dir", dest="run_dir", help="run directory (default: runs/<run>-<algo>-<reward>-<time>)")
    p.add_argument("--device", choices=["cpu", "cuda"], help="learner device (default: cpu)")
    _settings_flags(p)


def _settings_flags(p: argparse.ArgumentParser) -> None:
    """Every [algo] and [learner] key as a flag (--bf16/--no-bf16, --threads, --batch-size, --weights-every...),
    and the [env] table's numbers and switches (--goal-detour-share, --accel-limits, --movers...)."""
    from zenav.common.sim import EnvConfig
    from zenav.learner.config import AlgoConfig, LearnerServiceConfig

    add_dataclass_flags(p, AlgoConfig, "algo", skip={"algo", "profile", "device", "seed"},
                        title="algorithm settings (the [algo] table; --threads is the learner's torch threads)",
                        shown_defaults={"bf16": "on where the hardware does bf16 natively, else off"})
    # the budget is --steps / --minutes (the same settings as [learner] max_env_steps / max_seconds)
    add_dataclass_flags(p, LearnerServiceConfig, "learner", skip={"max_env_steps", "max_seconds"},
                        title="learner service settings (the [learner] table)")
    # --map and --reward are the run's; mover_speed (a range) and the nested slam / rewards tables stay TOML-only
    add_dataclass_flags(p, EnvConfig, "env", skip={"map", "reward", "mover_speed"},
                        title="world settings (the [env] table's numbers and switches)")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="zenav", description="Distributed deep-RL robot navigation over Zenoh.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("train", help="learner + actors on this machine (the main job)",
                       description="Train a navigation policy: one learner and N actor processes over Zenoh on loopback "
                                   "(or, with --transport inproc, both in this process).")
    _run_flags(p)
    p.add_argument("--actors", type=nonnegative_int, help="actor processes (default 0: one per free core, at least one)")
    p.add_argument("--envs-per-actor", dest="envs_per_actor", type=positive_int, help="robots per actor (default: 16)")
    p.add_argument("--two-core", dest="two_core", action="store_true", default=None,
                   help="local two-core mode: one learner + one actor, one thread each, small profile")
    p.add_argument("--transport", choices=["zenoh", "inproc"], default="zenoh",
                   help="zenoh: separate processes (default); inproc: actor and learner in one process")
    p.add_argument("--listen", help=f"learner endpoint (default: {DEFAULT_LISTEN})")
    p.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5", help="Zenoh config file for every process")
    _run_key_flag(p)
    p.add_argument("--no-progress", dest="progress", action="store_false", default=None, help="log lines instead of a live bar")

    p = sub.add_parser("learner", help="one learner process (for multi-host runs)")
    _run_flags(p)
    p.add_argument("--listen", action="append", help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN}; "
                                                      "tcp/0.0.0.0:7447 for other machines)")
    p.add_argument("--connect", action="append", default=[], help="router endpoint to connect to (repeatable)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its latest.pt (an error if it has none)")
    p.add_argument("--fresh", action="store_true", help="with --resume: start from zero when RUN_DIR has no checkpoint")
    p.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5")
    _run_key_flag(p)
    p.add_argument("--two-core", dest="two_core", action="store_true", default=None, help="one torch thread")

    p = sub.add_parser("actor", help="one actor process (for multi-host runs)")
    p.add_argument("--connect", action="append", help=f"learner or router endpoint (repeatable; default {DEFAULT_LISTEN})")
    p.add_argument("--run", dest="name", default="zenav", help="run name (default: zenav)")
    p.add_argument("--id", dest="actor_id", help="actor id, unique in the run (default: actor-<host>-<pid>)")
    p.add_argument("--envs", type=positive_int, default=16, help="robots stepped together (default: 16)")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--steps-per-publish", dest="steps_per_publish", type=positive_int, default=4, help="env steps per frame")
    p.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5")
    _run_key_flag(p)
    p.add_argument("--wait", type=positive_float, default=600.0, help="seconds to wait for a learner (default: 600)")

    p = sub.add_parser("router", help="a Zenoh router for multi-host runs")
    p.add_argument("--listen", action="append", help="endpoint (repeatable; default tcp/0.0.0.0:7447)")
    p.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5")
    _run_key_flag(p)

    p = sub.add_parser("status", help="ask a running learner for its status")
    p.add_argument("--connect", action="append", help=f"learner or router endpoint (default: {DEFAULT_LISTEN})")
    p.add_argument("--run", dest="name", default="zenav", help="run name (default: zenav)")
    p.add_argument("--json", action="store_true", help="print the whole status as JSON")
    p.add_argument("--timeout", type=positive_float, default=3.0)
    p.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5")
    _run_key_flag(p)

    p = sub.add_parser("eval", help="evaluate a checkpoint's greedy policy on a map (64 episodes)")
    p.add_argument("--checkpoint", required=True, action="append",
                   help="a latest.pt, a snapshot, or a run directory; repeat it to drive the same goals with several "
                        "policies and see which goals fail across them (goals.csv, policies.csv, across.json, goals.png)")
    p.add_argument("--map", default="sparse", help="a built-in map (train|sparse|cluttered|validation|rooms|empty, each also X-dynamic) or FILE.yaml (default: sparse)")
    p.add_argument("--episodes", type=positive_int, default=64)
    p.add_argument("--out", required=True, help="output directory (episodes.json/.csv, summary.json, meta.json)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the goal sample for maps that ship none, and of lidar noise")
    p.add_argument("--video", type=nonnegative_int, default=0, metavar="N", help="also render the first N episodes to an H.264 MP4")
    p.add_argument("--env", dest="env_overrides", action="append", type=key_values, default=[], metavar="KEY=VALUE",
                   help="evaluate with this env setting instead of the checkpoint's (repeatable), e.g. robot_radius=0.105; "
                        "a warning names every difference from training")

    p = sub.add_parser("report", help="tables, statistics and figures from eval (and run) directories")
    p.add_argument("dirs", nargs="*", metavar="RUN_OR_EVAL_DIR")
    p.add_argument("--out", required=True)
    p.add_argument("--from-data", dest="from_data", metavar="DATA_DIR",
                   help="rebuild the across-seeds report (seeds.md, its tables and figures) from an experiment's compact "
                        "data folder alone (<algo>-<reward>-s<seed>/summary.json, metrics.jsonl.gz, eval-<map>.csv.gz)")
    p.add_argument("--worlds", action="append", type=key_values, default=[], metavar="LABEL=DATA_DIR[,DATA_DIR]",
                   help="compare one config trained in several worlds, one experiment data folder each, or several "
                        "joined by commas (more seeds run later; repeatable; the first world is the reference): "
                        "worlds.md, world_*.csv/.json, figures/worlds.png")
    p.add_argument("--config", dest="world_config", default="sac-dense", metavar="ALGO-REWARD",
                   help="--worlds: the config compared (default sac-dense)")
    p.add_argument("--reps", type=positive_int, default=None, help="--from-data, --worlds: bootstrap resamples (default 2000)")

    p = sub.add_parser("experiment", help="the paper's grid: 3 algorithms x 3 rewards, train, evaluate, report")
    p.add_argument("--out", required=True, help="experiment directory (resumable)")
    p.add_argument("--budget-minutes", dest="minutes", type=positive_float, help="training minutes per config")
    p.add_argument("--steps", type=positive_int, help="training env steps per config")
    p.add_argument("--algos", type=choice_list(("sac", "td3", "ddpg"), "algo"), default=("sac", "td3", "ddpg"))
    p.add_argument("--rewards", type=choice_list(("sparse", "slam", "dense"), "reward"), default=("sparse", "slam", "dense"))
    p.add_argument("--seeds", type=int_list, default=None,
                   help="comma-separated seeds for every config no --seeds-for names (default: the seed plan's default, else 0)")
    p.add_argument("--seeds-for", dest="seeds_for", action="append", default=[], metavar="PATTERN=SEEDS",
                   help="seeds of the configs matching an fnmatch pattern on algo-reward, e.g. 'sac-*=0-4' or "
                        "'*-dense=0,1,2,3,4' (repeatable; the first match wins, before the seed plan's patterns)")
    p.add_argument("--seed-plan", dest="seed_plan", metavar="FILE.toml",
                   help="a [seeds] table: default = [0, 1, 2] and \"<pattern>\" = [...] per config (see docs/results/seeds.toml)")
    p.add_argument("--data", metavar="DIR", help="compact results folder written as each config finishes (default OUT/data)")
    p.add_argument("--profile", default="paper", choices=["paper", "small"])
    p.add_argument("--episodes", type=positive_int, default=64)
    p.add_argument("--config", metavar="FILE.toml", help="settings shared by every config")
    p.add_argument("--transport", choices=["zenoh", "inproc"], default="zenoh")
    p.add_argument("--actors", type=nonnegative_int)
    p.add_argument("--train-map", dest="train_map", default="train",
                   help="where every config trains (default train; e.g. procedural:mixed, train-dynamic)")
    p.add_argument("--eval-maps", dest="eval_maps", type=lambda v: tuple(m.strip() for m in v.split(",") if m.strip()),
                   default=("sparse", "cluttered", "rooms"),
                   help="comma-separated test maps, each evaluated once at the end (default sparse,cluttered,rooms); a "
                        "rerun that names more evaluates the trained configs on those too")
    p.add_argument("--eval-env", dest="eval_env", action="append", type=key_values, default=[], metavar="KEY=VALUE",
                   help="every test-map evaluation with this env setting instead of the checkpoint's (repeatable), e.g. "
                        "accel_limits=true; a rerun with other values redoes the evaluations only")
    p.add_argument("--test-policy", dest="test_policy", choices=["final", "best"], default="final",
                   help="the policy the test maps evaluate: final (latest.pt, default) or best (best.pt, the learning "
                        "curve's best on the validation map: early stopping chosen on validation); a rerun with the "
                        "other value redoes the evaluations only")
    p.add_argument("--listen", metavar="ENDPOINT",
                   help="the learners' Zenoh endpoint, e.g. tcp/127.0.0.1:7460: a second experiment on the same machine "
                        "(other configs, same --data) needs a port of its own; not part of the results' settings")

    p = sub.add_parser("bench", help="benchmarks: sim | policy | learner | transport | e2e | soak | solve | scaling")
    p.add_argument("what", choices=["sim", "policy", "learner", "transport", "e2e", "soak", "solve", "scaling"])
    p.add_argument("--minutes", type=positive_float, default=None,
                   help="soak: length of the sampled run (default 30); solve: training per seed (default 10)")
    p.add_argument("--json", action="store_true", help="print a JSON list of records")
    p.add_argument("--seconds", type=positive_float, default=None, help="time budget per measurement (learner, policy, e2e)")
    p.add_argument("--world", action="store_true", help="sim: also time dynamics + 4 movers and procedural worlds")
    p.add_argument("--checkpoint", metavar="PATH", help="learner: also time this trained latest.pt with denormal "
                   "flushing off and on")
    p.add_argument("--profile", choices=["paper", "small"], action="append", dest="profiles",
                   help="learner: the network and batch sizes to time (repeatable; default paper, Table 1's; small is "
                        "zenav train's)")
    p.add_argument("--seeds", default="0,1,2", help="solve: comma-separated training seeds (default 0,1,2)")
    p.add_argument("--train-args", default="", metavar="'FLAGS'",
                   help="solve: the `zenav train` flags of the config to time, as one argument with '=' (--train-args='--n-step 3'); default: none, i.e. the defaults")
    p.add_argument("--label", default="default", help="solve: the config's name in the results (default: default)")
    p.add_argument("--out", default="docs/results/solve", help="solve: results folder (default docs/results/solve)")
    p.add_argument("--snapshot-every", type=positive_float, default=30.0,
                   help="solve: seconds between policy snapshots, the learning curve's resolution (default 30)")
    p.add_argument("--peer", choices=["sb3", "none"], default="sb3",
                   help="solve: also time Stable-Baselines3's SAC the same way (default sb3)")
    p.add_argument("--keep-runs", metavar="DIR", help="solve: keep the run directories (snapshots, logs) here; default: a temporary folder, "
                        "each run's deleted once its record is written (a failed run's stays, with its log)")
    p.add_argument("--pool", action="append", metavar="DIR",
                   help="solve --table: also read this results folder (repeatable); the config table pools the runs "
                        "of the same label and settings across the folders")
    p.add_argument("--table", action="store_true", help="solve: print the markdown tables of the results in --out (per config, its seeds pooled; per run; "
                        "validation success at the same update counts), train nothing")

    p = sub.add_parser("demo", help="a short scripted rollout rendered to a PNG (map, lidar, SLAM grid)")
    p.add_argument("--map", default="train")
    p.add_argument("--out", default="zenav-demo.png")
    p.add_argument("--steps", type=positive_int, default=120)

    # -- robot: export / drive / sim-robot (deploy/robot/commands.py) --
    from zenav.deploy.robot.commands import add_parsers as add_robot_parsers

    add_robot_parsers(sub)

    parser.add_argument("--version", action="version", version=versions_line())
    for command in sub.choices.values():  # every command answers --version too
        command.add_argument("--version", action="version", version=versions_line())
    return parser


def _run_config(args: argparse.Namespace):
    from zenav.deploy.runconfig import load_run_config

    flags = {k: getattr(args, k, None) for k in (
        "name", "algo", "reward", "profile", "map", "eval_map", "eval_every_steps", "stop_at_success", "steps", "minutes", "seed", "run_dir",
        "actors", "envs_per_actor", "two_core", "device")}
    listen = getattr(args, "listen", None)
    if isinstance(listen, str):
        flags["listen"] = listen
    return load_run_config(getattr(args, "config", None), algo_flags=dataclass_flags(args, "algo"),
                           learner_flags=dataclass_flags(args, "learner"), env_flags=dataclass_flags(args, "env"),
                           **flags)


def cmd_train(args: argparse.Namespace) -> int:
    cfg = _run_config(args)
    if args.transport == "inproc":
        from zenav.deploy.roles.inproc_run import train_inproc

        result = train_inproc(cfg, progress=args.progress)
    else:
        from zenav.deploy.roles.supervisor import train_distributed

        result = train_distributed(cfg, zenoh_config=args.zenoh_config, progress=args.progress)
    _print_summary(result)
    return result.exit_code  # 130 after Ctrl-C/SIGTERM (a final checkpoint was written), 1 if the learner failed


def _print_summary(result) -> None:
    status = result.status
    rate = status.get("recent_success_rate")
    run_dir = result.run_dir
    reason = result.stop_detail or (result.stop_reason.value if result.stop_reason else "stopped")
    if result.interrupted:
        reason = f"interrupted: {reason}"
    print(f"run directory: {run_dir}")
    print(f"  env steps {result.env_steps:,}, updates {result.updates:,}, "
          f"episodes {status.get('episodes', {}).get('total', 0):,}, wall {result.wall_s:.0f} s ({reason})")
    if rate is not None:
        print(f"  recent training success rate {rate:.1%}")
    if result.eval_success_rate is not None:
        print(f"  greedy success rate on the eval map {result.eval_success_rate:.1%}")
    if result.eval_best:
        best = result.eval_best
        print(f"  best on the eval map {best['success_rate']:.1%} at {best['env_steps']:,} env steps: {best['path']} "
              "(zenav eval / zenav export --checkpoint it)")
    if result.failure:
        print(f"  the run failed: {result.failure}")
    elif result.learner_failed:
        print(f"  the learner exited with code {result.learner_exitcode}: see {run_dir / 'logs' / 'learner.log'}")
    checkpoint = run_dir / "latest.pt"
    print(f"  checkpoint: {checkpoint if checkpoint.exists() else 'none written'}; "
          "metrics: metrics.jsonl and TensorBoard events")


def cmd_learner(args: argparse.Namespace) -> int:
    from zenav.deploy.roles.processes import LearnerProcessConfig, ZenohEndpoints, learner_main
    from zenav.deploy.runconfig import default_run_dir

    listen = args.listen or ([] if args.connect or args.zenoh_config else [DEFAULT_LISTEN])  # a config file's own endpoints hold
    if args.resume:
        import dataclasses

        from zenav.deploy.runconfig import RunConfig

        cfg = RunConfig.read(args.resume)
        latest = Path(args.resume) / "latest.pt"
        if not latest.exists() and not args.fresh:
            raise ConfigError(f"{args.resume}: no latest.pt to resume from; add --fresh to train this run directory from zero")
        if not args.fresh:  # learn on with the settings it learned with, whatever today's defaults
            from zenav.learner.checkpoint import load_checkpoint, resumed_algo_settings

            cfg.algo_overrides = {**resumed_algo_settings(load_checkpoint(latest)), **cfg.algo_overrides}
        budget = {k: getattr(args, k) for k in ("steps", "minutes") if getattr(args, k) is not None}
        cfg = dataclasses.replace(cfg, **budget)
        threads = dataclass_flags(args, "algo").get("threads")
        if threads is not None:  # how this process runs, not what it learns: a resumed run may change it
            cfg.algo_overrides = {**cfg.algo_overrides, "threads": threads}
        run_dir = Path(args.resume)
    else:
        cfg = _run_config(args)
        run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
        run_dir.mkdir(parents=True, exist_ok=True)
        cfg.write(run_dir)
    print(f"run directory: {run_dir}", file=sys.stderr)
    zenoh = ZenohEndpoints(listen=listen, connect=args.connect or [], config_file=args.zenoh_config)
    return learner_main(LearnerProcessConfig(cfg.to_dict(), str(run_dir), zenoh))


def _connect(args: argparse.Namespace) -> list[str]:
    """--connect, else the config file's endpoints, else the local default."""
    return args.connect or ([] if args.zenoh_config else [DEFAULT_LISTEN])


def cmd_actor(args: argparse.Namespace) -> int:
    import os
    import socket

    from zenav.actors.actor import ActorConfig
    from zenav.deploy.roles.processes import ActorProcessConfig, ZenohEndpoints, actor_main

    actor_id = args.actor_id or f"actor-{socket.gethostname()}-{os.getpid()}"
    actor = ActorConfig(actor_id=actor_id, num_envs=args.envs, seed=args.seed, steps_per_publish=args.steps_per_publish,
                        weights_timeout_s=args.wait)  # env settings: from the learner's weights
    zenoh = ZenohEndpoints(connect=_connect(args), config_file=args.zenoh_config)
    return actor_main(ActorProcessConfig(run=args.name, actor=actor, zenoh=zenoh))


def cmd_router(args: argparse.Namespace) -> int:
    from zenav.deploy.roles.processes import ZenohEndpoints, router_main

    return router_main(ZenohEndpoints(listen=args.listen or [], config_file=args.zenoh_config))


def cmd_status(args: argparse.Namespace) -> int:
    import zenoh

    from zenav.deploy.roles.progress import format_status
    from zenav.deploy.transport.status import query_status
    from zenav.deploy.transport.zenoh import make_config

    with zenoh.open(make_config(None, [], _connect(args), args.zenoh_config)) as session:
        status = query_status(session, args.name, timeout=args.timeout)
    if status is None:
        where = _connect(args) or f"the endpoints of {args.zenoh_config}"
        print(f"no learner answered for run {args.name!r} at {where}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(status, indent=1))
    else:
        print(format_status(status))
        for actor in status.get("actors", []):
            print(f"  {actor['id']}: {'alive' if actor.get('alive') else 'gone'} host {actor.get('host')} pid {actor.get('pid')} "
                  f"env-steps/s {actor.get('env_steps_per_s') or 0:,.0f} lag {actor.get('policy_lag')} "
                  f"transitions {actor.get('transitions', 0):,} missing {actor.get('missing', 0)}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from zenav.actors.evaluate import evaluate, parse_env_overrides

    overrides = parse_env_overrides(args.env_overrides)
    if len(args.checkpoint) > 1:
        return _eval_across(args, overrides)
    checkpoint = args.checkpoint[0]
    summary = evaluate(checkpoint, args.map, args.episodes, args.out, seed=args.seed, env_overrides=overrides)
    if args.video:
        from zenav.deploy.experiment.video import render_episodes

        path = render_episodes(checkpoint, args.map, args.video, Path(args.out) / "episodes.mp4", seed=args.seed,
                               env_overrides=overrides)
        print(f"video: {path}")
    rates = summary["rates"]
    lo, hi = summary["success_ci"]
    print(f"{args.map}: success {rates['success']:.1%} (95% CI {lo:.1%}-{hi:.1%}), collision {rates['collision']:.1%}, "
          f"timeout {rates['timeout']:.1%} over {summary['episodes']} episodes in {summary['wall_s']:.1f} s")
    routes = []
    for route, part in summary["by_route"].items():
        if part["episodes"]:
            counts = part["counts"]
            routes.append(f"{route} {counts['success']}/{part['episodes']} ({counts['collision']} collisions, "
                          f"{counts['timeout']} timeouts)")
    print("goals reached, by route from the start: " + ", ".join(routes))
    print(f"results in {args.out}: episodes.json, episodes.csv, summary.json, meta.json")
    return 0


def _eval_across(args: argparse.Namespace, overrides: dict) -> int:
    """`zenav eval` with several checkpoints: the same goals for each, and which goals fail across them."""
    from zenav.actors.evaluate import EvalError
    from zenav.deploy.experiment.goal_failures import evaluate_across

    import numpy as np

    if args.video:
        raise EvalError("--video renders one checkpoint's episodes: give a single --checkpoint with it")
    result = evaluate_across(args.checkpoint, args.map, args.episodes, args.out, seed=args.seed, env_overrides=overrides,
                             log=lambda line: print(line, flush=True))
    n, c = len(result["policies"]), result["concentration"]
    reached = sorted(p["success"] for p in result["policies"])
    print(f"{args.map}: {n} policies, {result['episodes']} goals; reached per policy {reached[0]}-{reached[-1]} "
          f"(median {float(np.median(reached)):g}); goals reached by every policy: {result['always_reached']}, by none: "
          f"{result['never_reached']}")
    if c["share"] is not None:
        print(f"the worst {c['worst_goals']} goals hold {c['share']:.0%} of the {c['failures']} failures; with each "
              f"policy's failures on random goals {c['random_median']:.0%} (95th percentile {c['random_95']:.0%}, p = {c['p']:.4f})")
    print(f"results in {args.out}: goals.csv, policies.csv, across.json, goals.png")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from zenav.deploy.experiment.report import find_dirs, write_report

    from zenav.deploy.experiment.report import ReportError

    if args.worlds:
        from zenav.deploy.experiment import seed_stats
        from zenav.deploy.experiment.seed_data import DataError
        from zenav.deploy.experiment.world_report import write_world_report

        if args.dirs or args.from_data:
            raise ConfigError("give --worlds LABEL=DATA_DIR... alone, without --from-data or RUN_OR_EVAL_DIR")
        algo, _, reward = args.world_config.partition("-")
        if not reward:
            raise ConfigError(f"--config expects ALGO-REWARD such as sac-dense, got {args.world_config!r}")
        try:
            write_world_report([(label, folder) for label, folder in args.worlds], Path(args.out), algo, reward,
                               reps=args.reps or seed_stats.DEFAULT_REPS)
        except DataError as err:
            raise ConfigError(str(err)) from None
        print(f"report: {Path(args.out) / 'worlds.md'}")
        return 0
    if args.from_data:
        from zenav.deploy.experiment.grid import write_data_report
        from zenav.deploy.experiment.seed_data import DataError

        if args.dirs:
            raise ConfigError("give either --from-data DATA_DIR or RUN_OR_EVAL_DIR..., not both")
        try:
            write_data_report(Path(args.from_data), Path(args.out), reps=args.reps)
        except DataError as err:
            raise ConfigError(str(err)) from None
        print(f"report: {Path(args.out) / 'seeds.md'}")
        return 0
    if not args.dirs:
        raise ConfigError("give RUN_OR_EVAL_DIR... or --from-data DATA_DIR")
    try:
        eval_dirs, train_dirs = find_dirs([Path(d) for d in args.dirs])
        if not eval_dirs:
            raise ConfigError(f"no evaluation directory (with meta.json and episodes.json) under {', '.join(args.dirs)}")
        path = write_report(eval_dirs, Path(args.out), train_dirs)
    except ReportError as err:  # a missing or bad input: the message names the file
        raise ConfigError(str(err)) from None
    print(f"report: {path}")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from zenav.actors.evaluate import parse_env_overrides
    from zenav.deploy.experiment.grid import ExperimentError, ExperimentSpec, load_seed_plan, parse_seeds, run_experiment

    plan_default, plan_pairs = load_seed_plan(args.seed_plan) if args.seed_plan else (None, ())
    pairs = []
    for item in args.seeds_for:
        pattern, eq, seeds = item.partition("=")
        if not eq or not pattern.strip():
            raise ExperimentError(f"--seeds-for expects PATTERN=SEEDS such as 'sac-*=0-4', got {item!r}")
        pairs.append((pattern.strip(), parse_seeds(seeds, f"--seeds-for {item}")))
    seeds = tuple(args.seeds) if args.seeds is not None else (plan_default or (0,))
    spec = ExperimentSpec(
        out=Path(args.out), algos=tuple(args.algos), rewards=tuple(args.rewards), seeds=seeds,
        seeds_for=tuple(pairs) + tuple(plan_pairs), data=Path(args.data) if args.data else None,
        profile=args.profile, minutes=args.minutes, steps=args.steps, episodes=args.episodes, config=args.config, transport=args.transport, actors=args.actors,
        listen=args.listen, train_map=args.train_map, eval_maps=tuple(args.eval_maps),
        eval_env=tuple(sorted(parse_env_overrides(args.eval_env).items())), test_policy=args.test_policy,
    )
    report = run_experiment(spec)
    print(f"{'data (zenav report --from-data builds its report)' if report.is_dir() else 'report'}: {report}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "sim":
        from zenav.deploy.bench.sim import run
        run(json_out=args.json, world=args.world)
    elif args.what == "policy":
        from zenav.deploy.bench.policy import run as run_policy
        run_policy(json_out=args.json, **({"seconds": args.seconds} if args.seconds else {}))
    elif args.what == "learner":
        from zenav.deploy.bench.learner import run as run_learner
        run_learner(json_out=args.json, checkpoint=args.checkpoint, **({"seconds": args.seconds} if args.seconds else {}),
                    **({"profiles": tuple(args.profiles)} if args.profiles else {}))
    elif args.what == "transport":
        from zenav.deploy.bench.transport import run as run_transport
        run_transport(json_out=args.json)
    elif args.what == "soak":
        from zenav.deploy.bench.soak import run as run_soak
        run_soak(minutes=args.minutes or 30.0, json_out=args.json)
    elif args.what == "scaling":
        from zenav.deploy.bench.scaling import run as run_scaling
        run_scaling(json_out=args.json)
    elif args.what == "solve":
        from zenav.deploy.bench.solve import (SolveError, configs_table, parse_train_args, results_table, run as run_solve,
                                              updates_table)
        if args.table:
            folders = [Path(args.out), *(Path(d) for d in args.pool or [])]
            missing = [str(d) for d in folders if not d.is_dir()]
            if missing:
                raise SystemExit(f"zenav bench solve: no results folder {', '.join(missing)}")
            print(configs_table(folders))
            print()
            print(results_table(folders))
            print()
            print(updates_table(folders))
            return 0
        if args.pool:
            raise SystemExit("zenav bench solve: --pool goes with --table (it only reads results)")
        try:
            seeds = [int(part) for part in args.seeds.split(",") if part.strip()]
        except ValueError:
            raise SystemExit(f"zenav bench: error: --seeds must be comma-separated integers, got {args.seeds!r}") from None
        try:
            run_solve(seeds, args.minutes or 10.0, args.snapshot_every, parse_train_args(args.train_args), args.label,
                      Path(args.out), peer=args.peer, keep_runs=Path(args.keep_runs) if args.keep_runs else None,
                      json_out=args.json)
        except SolveError as err:
            raise SystemExit(f"zenav bench solve: {err}") from None
    else:
        from zenav.deploy.bench.e2e import run as run_e2e
        run_e2e(json_out=args.json, **({"seconds": args.seconds} if args.seconds else {}))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    import time

    import cv2
    import numpy as np

    from zenav.common.env import NavEnv
    from zenav.common.types import OBS_GOAL_BEARING, OBS_SECTORS

    env = NavEnv(map=args.map, reward="dense", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    steps = 0
    for steps in range(1, args.steps + 1):  # a scripted policy: steer towards the goal, turn away from close obstacles
        sectors = obs[OBS_SECTORS]  # lidar sector minima, scaled to [0, 1], from the right to the left
        bearing = obs[OBS_GOAL_BEARING] * np.pi
        mid = len(sectors) // 2
        front = sectors[mid - 2: mid + 3].min()
        turn = np.clip(bearing * 1.5, -1, 1) if front > 0.15 else (1.0 if sectors[:mid].min() > sectors[mid + 1:].min() else -1.0)
        obs, _, terminated, truncated, info = env.step(np.array([0.6 if front > 0.15 else -0.6, turn], np.float32))
        if terminated or truncated:
            break
    rate = steps / (time.perf_counter() - t0)
    cv2.imwrite(args.out, env.render()[..., ::-1])
    print(f"{args.out}: {info['known_free'] + info['known_occupied']} cells mapped; "
          f"{'goal reached' if info['is_success'] else 'collision' if info['collision'] else 'still driving'}; "
          f"after {steps} steps; {rate:,.0f} env-steps/s with rendering off")
    return 0


COMMANDS = {"train": cmd_train, "learner": cmd_learner, "actor": cmd_actor, "router": cmd_router, "status": cmd_status,
            "eval": cmd_eval, "report": cmd_report, "experiment": cmd_experiment, "bench": cmd_bench, "demo": cmd_demo}

# -- robot: export / drive / sim-robot (deploy/robot/commands.py) --
from zenav.deploy.robot.commands import COMMANDS as _ROBOT_COMMANDS  # noqa: E402

COMMANDS.update(_ROBOT_COMMANDS)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # --help, --version (0) and usage errors (2, one line already printed)
        return stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 2)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    from zenav.common.maps import MapError

    try:
        _use_run_key(args)
        code = COMMANDS[args.command](args) or 0
        sys.stdout.flush()  # a reader that went away shows here, in the handler below, not at the interpreter's exit
        return code
    except BrokenPipeError:  # the reader went away (`zenav ... | head`): not an error of ours, and nothing left to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush of stdout does not fail again
        return 0
    except (ConfigError, MapError, ValueError, OSError) as err:  # a bad setting or an unwritable run dir: one line
        if args.verbose:
            raise
        print_error(args.command, err)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

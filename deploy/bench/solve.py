"""`zenav bench solve`: wall-clock time from a fresh start to a policy that solves the validation map.

For each seed it launches a real `zenav train` (a subprocess, the same command a user runs, with
the flags in `--train-args`) for `--minutes` of wall clock, with the learner keeping its greedy
policy every `--snapshot-every` seconds (`snapshot_every_s`) and the in-training evaluation off.
After the run, every snapshot is evaluated on the validation map (its 64 fixed goals, the
`zenav eval` protocol), so the learning curve costs the run nothing: nothing evaluates while it
trains. The figures per seed: the seconds (from the launch of the process, so start-up and the
warm-up count), env steps and updates at which the greedy policy first reaches 80%, 90% and 95%
on `validation`, and the final policy's success on `validation` and on the test map `cluttered`
(evaluated once, at the end). Beside the final policy, the snapshot a user choosing on the
validation map would keep (the best validation success, the latest of equals) is evaluated once
on `cluttered` too (`selected`).

The peer (`--peer sb3`, on by default): Stable-Baselines3's SAC on the single Gymnasium env
(`zenav/Nav-v0`, train map, dense reward), the same hidden sizes, batch, replay capacity,
warm-up, learning rate (and its anneal, `lr_anneal_updates`), target entropy and n-step returns as the zenav run (uniform replay: SB3's
SAC has no prioritized replay), one update per env step (SB3's default), the same wall clock,
snapshotted and evaluated the same way (its `predict(..., deterministic=True)` drives the same
episodes). Its process runs alone on the machine, like
each zenav run. The times to 80/90/95% count from each process's launch for both. The budgets
differ by zenav's start-up: `zenav train --minutes M` counts M from its learner's start (~7 s after
the launch: imports, Zenoh, the actor's spawn), SB3 stops M minutes after its launch. So a zenav
run's final policy has about 1% more training time behind it (7 s of 600).

Results are resumable: each (label, kind, seed) is written to `<out>/<label>/<kind>-seed<k>.json`
as it finishes and skipped when the file is there (the run's own folder, its snapshots and log, is
deleted then unless `--keep-runs DIR` keeps it); `<out>/<label>/summary.json` holds the
medians and ranges over every seed measured there with the same settings (so a screen that
interleaves its configs, one call per seed, ends with a summary of all of them), and
`<out>/solve.png` the curves of every label in `<out>`, against minutes and against updates. `--table` prints, from the files alone, a row per config with its
runs pooled (`configs_table`; `--pool DIR` adds the runs of more folders, so screens that ran the
same config can be read together), a row per run, and the validation success at the same numbers of
updates (`updates_table`), which the machine's speed does not move.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

THRESHOLDS = (0.80, 0.90, 0.95)
UPDATE_MARKS = (20_000, 40_000, 60_000, 80_000, 100_000, 150_000, 200_000, 300_000)
"""Where `updates_table` reads each learning curve: the same training for every run, whatever the machine's speed
(the late marks for the plateau: a 10-minute run makes 100 000-300 000 updates, by the machine's phase)."""
VALIDATION = "validation"
FINAL_MAPS = ("validation", "cluttered")


class SolveError(RuntimeError):
    """A training or peer process that failed; the message names its log."""


def first_reach(curve: list[dict[str, Any]], threshold: float) -> dict[str, Any] | None:
    """The first point of `curve` (sorted by time) whose success is at least `threshold`, or None."""
    for point in sorted(curve, key=lambda p: p["t"]):
        if point["success"] >= threshold - 1e-9:
            return {key: point[key] for key in ("t", "env_steps", "updates")}
    return None


def _evaluate(policy: Any, env_cfg: Any, map_name: str, episodes: int) -> dict[str, float]:
    import dataclasses

    from zenav.actors.evaluate import protocol, run_episodes
    from zenav.common.maps import load_map

    cfg = dataclasses.replace(env_cfg, map=map_name)
    nav_map = load_map(map_name)
    start, goals, _ = protocol(nav_map, episodes, 0, cfg)
    outcomes = [r["outcome"] for r in run_episodes(policy, cfg, nav_map, start, goals, seed=0)]
    return {"success": outcomes.count("success") / len(outcomes), "collision": outcomes.count("collision") / len(outcomes)}


class _SB3Greedy:
    """An SB3 model behind the interface the evaluation loop drives (`obs_dim`, `act(obs, "greedy", rng)`)."""

    def __init__(self, path: Path) -> None:
        from stable_baselines3 import SAC

        self.model = SAC.load(path, device="cpu")
        self.obs_dim = int(self.model.observation_space.shape[0])
        self.version = -1

    def act(self, obs: np.ndarray, mode: str, rng: np.random.Generator) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, np.float32)


def _snapshots(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "snapshots").glob("s*.pt")) + sorted((run_dir / "snapshots").glob("s*.zip"))


def evaluate_run(kind: str, run_dir: Path, launched: float, episodes: int, env_cfg: Any | None = None,
                 log: Any = print) -> dict[str, Any]:
    """The learning curve on the validation map from a run's snapshots, and the final policy on FINAL_MAPS."""
    from zenav.actors.evaluate import eval_env_config, load_policy

    curve = []
    snaps = _snapshots(run_dir)
    if not snaps:
        raise SolveError(f"{run_dir}: the run left no policy snapshots (see its log)")

    def load(path: Path) -> tuple[Any, Any, dict[str, Any]]:
        """(policy, env config for a map name, counters) of one snapshot."""
        if kind == "zenav":
            policy, config = load_policy(path)
            return policy, (lambda name: eval_env_config(config, name)), config["counters"]
        return _SB3Greedy(path), (lambda name: env_cfg), json.loads(path.with_suffix(".json").read_text())

    for i, path in enumerate(snaps):
        policy, env_for, counters = load(path)
        result = _evaluate(policy, env_for(VALIDATION), VALIDATION, episodes)
        curve.append({"t": round(counters["wall_time"] - launched, 1), "env_steps": int(counters["env_steps"]),
                      "updates": int(counters["updates"]), **result})
        log(f"  {kind} {path.name} ({i + 1}/{len(snaps)}): {curve[-1]['t']:.0f} s, {curve[-1]['env_steps']} env steps, "
            f"{curve[-1]['updates']} updates -> {100 * result['success']:.1f}% on {VALIDATION}")
    if kind == "zenav":
        final_policy, config = load_policy(run_dir / "latest.pt")
        final_env = lambda name: eval_env_config(config, name)  # noqa: E731
    else:
        final_policy, final_env = _SB3Greedy(snaps[-1]), (lambda name: env_cfg)
    final = {name: _evaluate(final_policy, final_env(name), name, episodes) for name in FINAL_MAPS}
    # the policy a user keeps when choosing on the validation map: the snapshot with the best
    # validation success (the latest of equals), then evaluated once on the test map
    best = max(range(len(curve)), key=lambda i: (curve[i]["success"], curve[i]["t"]))
    policy, env_for, _ = load(snaps[best])
    selected = {"snapshot": snaps[best].name, "t": curve[best]["t"], "validation": curve[best]["success"],
                "cluttered": _evaluate(policy, env_for("cluttered"), "cluttered", episodes)["success"]}
    log(f"  {kind} selected on {VALIDATION}: {snaps[best].name} ({100 * selected['validation']:.1f}%) -> "
        f"{100 * selected['cluttered']:.1f}% on cluttered")
    return {"curve": curve, "reach": {f"{int(100 * th)}": first_reach(curve, th) for th in THRESHOLDS}, "final": final,
            "selected": selected, **({"training": training_trace(run_dir, launched, curve)} if kind == "zenav" else {})}


TRACE_FIELDS = ("learner/updates", "train/alpha", "train/entropy", "train/q_mean", "train/critic_loss",
                "episode/success_rate", "episode/collision_rate", "episode/timeout_rate", "episode/length")
"""The learner's metrics a zenav record keeps at each snapshot (`training`): what a run that did not
learn was doing (a temperature that collapsed, episodes that time out rather than collide...)."""


def training_trace(run_dir: Path, launched: float, curve: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """At each curve point, the last row of the run's metrics.jsonl written by then (TRACE_FIELDS,
    rounded), with its seconds from launch; [] where the run wrote no metrics (SB3's)."""
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:  # a last line cut short by the stop
            continue
    rows = [r for r in rows if isinstance(r.get("time"), (int, float))]
    trace, i = [], 0
    for point in curve:
        while i < len(rows) and rows[i]["time"] - launched <= point["t"]:
            i += 1
        if i == 0:
            continue  # no metrics row yet at this point
        row = rows[i - 1]
        trace.append({"t": round(row["time"] - launched, 1),
                      **{k: round(float(row[k]), 4) for k in TRACE_FIELDS if isinstance(row.get(k), (int, float))}})
    return trace


def cpu_probe(seconds: float = 1.0, n: int = 128, clock: Callable[[], float] = time.perf_counter) -> float:
    """GFLOP/s of one BLAS thread multiplying n x n float32 matrices for `seconds`: a gauge of the
    shared VM's speed at that moment, taken before and after each training run (its record's
    `cpu_probe_gflops`), so a slow phase of the machine shows in the data beside the run it slowed."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(0)
    a, b = rng.random((n, n), dtype=np.float32), rng.random((n, n), dtype=np.float32)
    with threadpool_limits(limits=1):
        a @ b
        count, t0 = 0, clock()
        while (elapsed := clock() - t0) < seconds:
            for _ in range(20):
                a @ b
            count += 20
    return 2 * n**3 * count / elapsed / 1e9


PROGRESS_EVERY_S = 60.0
"""Seconds between the progress lines a training run prints while `bench solve` waits for it."""


def progress_line(run_dir: Path, elapsed_s: float, minutes: float) -> str:
    """Where a run stands: minutes of its budget gone, the snapshots it has kept, and the counters of
    the latest (zenav's snapshot names carry its updates, SB3's sit in a JSON beside it)."""
    snaps = _snapshots(run_dir)
    line = f"{elapsed_s / 60:.1f} of {minutes:g} min, {len(snaps)} snapshot{'s' if len(snaps) != 1 else ''}"
    if not snaps:
        return line
    last = snaps[-1]
    updates = None
    if "-u" in last.stem:
        updates = int(last.stem.rsplit("-u", 1)[1])
    elif last.with_suffix(".json").is_file():
        try:
            updates = int(json.loads(last.with_suffix(".json").read_text())["updates"])
        except (ValueError, KeyError, TypeError):  # half written: the next line will have it
            updates = None
    return line + (f", {updates:,} updates at the last" if updates is not None else "")


def _run_logged(argv: list[str], log_path: Path, deadline_s: float,
                progress: Callable[[float], None] | None = None) -> None:
    """Run argv with its output in log_path; every PROGRESS_EVERY_S seconds `progress(elapsed)`."""
    started = time.monotonic()
    with log_path.open("w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT)
        while True:
            left = deadline_s - (time.monotonic() - started)
            try:
                code = proc.wait(timeout=max(0.0, min(left, PROGRESS_EVERY_S)))
                break
            except subprocess.TimeoutExpired:
                if time.monotonic() - started >= deadline_s:
                    proc.kill()
                    proc.wait()
                    raise SolveError(f"{' '.join(argv[:4])}... ran past {deadline_s:.0f} s; its log: {log_path}") from None
                if progress is not None:
                    progress(time.monotonic() - started)
    if code != 0:
        tail = log_path.read_text()[-1500:]
        raise SolveError(f"{' '.join(argv[:4])}... exited {code}; its log {log_path} ends:\n{tail}")


def _printer(run_dir: Path, minutes: float, name: str) -> Callable[[float], None]:
    return lambda elapsed: print(f"  {name}: {progress_line(run_dir, elapsed, minutes)}", file=sys.stderr, flush=True)


def train_zenav(seed: int, minutes: float, snapshot_every: float, train_args: list[str], run_dir: Path,
                name: str | None = None) -> float:
    """One `zenav train` from scratch; returns its launch time (time.time()). With `name`, a progress
    line under it every PROGRESS_EVERY_S seconds."""
    argv = [sys.executable, "-m", "zenav", "train", "--minutes", str(minutes), "--seed", str(seed),
            "--run-dir", str(run_dir), "--eval-every", "0", "--snapshot-every-s", str(snapshot_every),
            "--no-progress", "--run", f"solve{os.getpid()}", *train_args]
    run_dir.mkdir(parents=True, exist_ok=True)
    launched = time.time()
    _run_logged(argv, run_dir / "train.log", deadline_s=minutes * 60 + 300,
                progress=_printer(run_dir, minutes, name) if name else None)
    return launched


def resolved_settings(run_dir: Path) -> dict[str, Any]:
    """What a zenav run's defaults and flags resolved to (from its config.json): the algorithm's settings
    and the update-to-data ratio, so a record still says what ran after the defaults change."""
    import dataclasses

    from zenav.deploy.runconfig import RunConfig

    cfg = RunConfig.read(run_dir)
    return {"algo": dataclasses.asdict(cfg.algo_config()), "samples_per_insert": cfg.learner.samples_per_insert,
            "map": cfg.map, "reward": cfg.reward}


def peer_settings(train_args: list[str]) -> dict[str, Any]:
    """The algorithm settings the zenav run used (its RunConfig with the same flags), for the SB3 peer."""
    from zenav.deploy.cli import _run_config, build_parser

    args = build_parser().parse_args(["train", *train_args])
    cfg = _run_config(args)
    algo = cfg.algo_config()
    if algo.algo != "sac":
        raise SolveError(f"the SB3 peer is SAC; these train args select {algo.algo}")
    if len({algo.actor_lr, algo.critic_lr, algo.alpha_lr}) > 1:
        raise SolveError(f"SB3's SAC takes one learning rate for actor, critics and temperature; these train args give "
                         f"{algo.actor_lr}, {algo.critic_lr} and {algo.alpha_lr} (use --peer none, or one rate)")
    settings = {"hidden": list(algo.hidden), "batch_size": algo.batch_size, "buffer_size": algo.buffer_size,
                "learning_starts": algo.learning_starts, "lr": algo.actor_lr, "gamma": algo.gamma, "tau": algo.tau,
                "target_entropy": algo.target_entropy, "n_step": algo.n_step, "map": cfg.map, "reward": cfg.reward}
    if algo.lr_anneal_updates:  # only then, so the records of constant-rate peers still match their settings
        settings.update(lr_anneal_updates=algo.lr_anneal_updates, lr_anneal_to=algo.lr_anneal_to)
    return settings


def train_sb3(seed: int, minutes: float, snapshot_every: float, settings: dict[str, Any], run_dir: Path,
              name: str | None = None) -> float:
    run_dir.mkdir(parents=True, exist_ok=True)
    launched = time.time()
    argv = [sys.executable, "-m", "zenav.deploy.bench.solve_sb3", json.dumps({
        "seed": seed, "seconds": minutes * 60, "snapshot_every": snapshot_every, "launched": launched,
        "out": str(run_dir), **settings})]
    _run_logged(argv, run_dir / "train.log", deadline_s=minutes * 60 + 300,
                progress=_printer(run_dir, minutes, name) if name else None)
    return launched


def measured(label_dir: Path, kind: str, settings: dict[str, Any]) -> list[dict[str, Any]]:
    """The records of `kind` in one label's folder that were measured with `settings`, in seed order."""
    records = [json.loads(path.read_text()) for path in label_dir.glob(f"{kind}-seed*.json")]
    return sorted((r for r in records if all(r.get(k) == v for k, v in settings.items())), key=lambda r: r["seed"])


def summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians and ranges over seeds of the times (and steps, updates) to each threshold and of the finals."""
    out: dict[str, Any] = {"seeds": [r["seed"] for r in records]}
    for th in THRESHOLDS:
        key = f"{int(100 * th)}"
        reached = [r["reach"][key] for r in records]
        got = [x for x in reached if x is not None]
        entry: dict[str, Any] = {"reached": f"{len(got)}/{len(reached)}"}
        for field in ("t", "env_steps", "updates"):
            # a seed that never reached it counts as "after the budget" (inf) in the median
            values = [x[field] if x is not None else math.inf for x in reached]
            entry[f"median_{field}"] = float(np.median(values)) if values else None
            entry[f"min_{field}"], entry[f"max_{field}"] = (min(values), max(values)) if values else (None, None)
        out[key] = entry
    for name in FINAL_MAPS:
        values = [r["final"][name]["success"] for r in records]
        out[f"final_{name}"] = {"median": float(np.median(values)), "min": min(values), "max": max(values)}
    out["best_validation"] = float(np.median([max(p["success"] for p in r["curve"]) for r in records]))
    chosen = [r["selected"]["cluttered"] for r in records if "selected" in r]  # older records have none
    if chosen:
        out["selected_cluttered"] = {"median": float(np.median(chosen)), "min": min(chosen), "max": max(chosen),
                                     "seeds": len(chosen)}
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and math.isinf(value):
        return None  # "never reached" (reached says how many did)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value


def plot(out: Path) -> Path | None:
    """out/solve.png: validation success, one line per seed, a colour per label and kind, against
    wall-clock minutes (left: what a user waits) and against gradient updates (right: the same
    training whatever the machine's speed, which on a shared VM can move by 2-4x between runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = sorted(out.glob("*/*-seed*.json"))
    if not files:
        return None
    fig, (ax, by_updates) = plt.subplots(1, 2, figsize=(14, 4.8), sharey=True)
    colours: dict[str, Any] = {}
    for path in files:
        rec = json.loads(path.read_text())
        name = f"{rec['label']} ({rec['kind']})"
        first = name not in colours
        colour = colours.setdefault(name, f"C{len(colours) % 10}")
        pts = sorted(rec["curve"], key=lambda p: p["t"])
        ax.plot([p["t"] / 60 for p in pts], [100 * p["success"] for p in pts], color=colour, alpha=0.8,
                label=name if first else None)
        by_updates.plot([p["updates"] / 1000 for p in pts], [100 * p["success"] for p in pts], color=colour, alpha=0.8)
    for axis in (ax, by_updates):
        for th in THRESHOLDS:
            axis.axhline(100 * th, color="grey", lw=0.6, ls=":")
        axis.grid(alpha=0.3)
    ax.set_xlabel("wall-clock minutes from launch")
    by_updates.set_xlabel("thousands of gradient updates")
    ax.set_ylabel(f"greedy success on {VALIDATION} (64 goals), %")
    ax.set_ylim(0, 101)
    by_updates.legend(*ax.get_legend_handles_labels(), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.suptitle("zenav bench solve: one line per seed")
    fig.tight_layout()
    path = out / "solve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(seeds: list[int], minutes: float, snapshot_every: float, train_args: list[str], label: str, out: Path,
        peer: str = "sb3", episodes: int = 64, keep_runs: Path | None = None, json_out: bool = False) -> dict[str, Any]:
    from zenav.deploy.bench.provenance import machine_info

    if not seeds:
        raise SolveError("no seeds to run (--seeds must be at least 1)")
    if not minutes > 0 or not snapshot_every > 0:
        raise SolveError(f"--minutes and --snapshot-every must be positive, got {minutes} and {snapshot_every}")
    label_dir = Path(out) / label
    label_dir.mkdir(parents=True, exist_ok=True)
    kinds = ["zenav"] + (["sb3"] if peer == "sb3" else [])
    settings = peer_settings(train_args) if "sb3" in kinds else None
    # the runs' folders (snapshots, logs): under --keep-runs they stay; otherwise in a temporary folder made
    # when the first run starts, each deleted once its record is written (a failed run's stays, with the log
    # its error names)
    scratch = Path(keep_runs) if keep_runs else None

    def asked(kind: str) -> dict[str, Any]:
        return {"minutes": minutes, "snapshot_every_s": snapshot_every,
                "train_args": train_args if kind == "zenav" else settings}

    for seed in seeds:
        for kind in kinds:
            path = label_dir / f"{kind}-seed{seed}.json"
            if path.is_file():
                done = json.loads(path.read_text())
                differs = [f"{k} {done.get(k)!r} there, {v!r} now" for k, v in asked(kind).items() if done.get(k) != v]
                if differs:
                    raise SolveError(f"{path} was measured with other settings ({'; '.join(differs)}): "
                                     f"use another --label or --out, or delete it to measure again")
                print(f"{label} {kind} seed {seed}: done before ({path}), skipped", file=sys.stderr)
                continue
            if scratch is None:
                scratch = Path(tempfile.mkdtemp(prefix="zenav-solve-"))
            run_dir = scratch / f"{label}-{kind}-seed{seed}-{int(time.time())}"
            print(f"{label} {kind} seed {seed}: training {minutes} min in {run_dir} ...", file=sys.stderr, flush=True)
            probe_before = cpu_probe()
            t0 = time.time()
            if kind == "zenav":
                launched = train_zenav(seed, minutes, snapshot_every, train_args, run_dir, name=f"{label} {kind} seed {seed}")
                env_cfg = None
            else:
                from zenav.common.sim import EnvConfig

                launched = train_sb3(seed, minutes, snapshot_every, settings, run_dir,  # type: ignore[arg-type]
                                     name=f"{label} {kind} seed {seed}")
                env_cfg = EnvConfig(map=settings["map"], reward=settings["reward"])  # type: ignore[index]
            trained_s = time.time() - t0
            probe = {"before": round(probe_before, 2), "after": round(cpu_probe(), 2)}
            print(f"{label} {kind} seed {seed}: evaluating its snapshots on {VALIDATION} ...", file=sys.stderr, flush=True)
            evaluated = evaluate_run(kind, run_dir, launched, episodes, env_cfg,
                                     log=lambda line: print(line, file=sys.stderr, flush=True))
            record = {"label": label, "kind": kind, "seed": seed, "minutes": minutes, "snapshot_every_s": snapshot_every,
                      "train_args": train_args if kind == "zenav" else settings, "train_wall_s": round(trained_s, 1),
                      "cpu_probe_gflops": probe,
                      **({"resolved": resolved_settings(run_dir)} if kind == "zenav" else {}),
                      **evaluated, "machine": machine_info()}
            path.write_text(json.dumps(_jsonable(record), indent=1))
            if not keep_runs:
                shutil.rmtree(run_dir, ignore_errors=True)
            print(run_line(record), file=sys.stderr)
    if not keep_runs and scratch is not None:
        try:
            scratch.rmdir()
        except OSError:  # not empty: something else wrote there
            pass
    # the summary covers every seed measured in this folder with these settings, not only this call's
    # (a screen that interleaves configs calls this once per seed)
    results = {kind: measured(label_dir, kind, asked(kind)) for kind in kinds}
    summary = {"label": label, "minutes": minutes, "train_args": train_args,
               **{kind: summarise(recs) for kind, recs in results.items()}}
    if "sb3" in summary:
        z, s = summary["zenav"]["95"]["median_t"], summary["sb3"]["95"]["median_t"]
        summary["speedup_to_95"] = (s / z) if (z and s and math.isfinite(z) and math.isfinite(s)) else None
    (label_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1))
    plot(Path(out))
    if json_out:
        print(json.dumps(_jsonable(summary), indent=1))
    else:
        _print_table(summary)
    return summary


def _print_table(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"bench solve: {summary['label']} ({summary['minutes']} min per seed)")
    for col in ("run", "seeds", *(f"to {k}% (s)" for k in ("80", "90", "95")), "best val.", "final val.", "final cluttered",
                "cluttered, best-on-val."):
        table.add_column(col)
    for kind in ("zenav", "sb3"):
        if kind not in summary:
            continue
        s = summary[kind]

        def cell(key: str) -> str:
            e = s[key]
            if not math.isfinite(e["median_t"] if e["median_t"] is not None else math.inf):
                return f"never ({e['reached']})"
            return f"{e['median_t']:.0f} [{e['min_t']:.0f}-{e['max_t'] if math.isfinite(e['max_t']) else 'never'}] ({e['reached']})"

        chosen = s.get("selected_cluttered")
        table.add_row(kind, str(len(s["seeds"])), cell("80"), cell("90"), cell("95"), f"{100 * s['best_validation']:.1f}%",
                      f"{100 * s['final_validation']['median']:.1f}%", f"{100 * s['final_cluttered']['median']:.1f}%",
                      f"{100 * chosen['median']:.1f}%" if chosen else "-")
    Console().print(table)
    if summary.get("speedup_to_95"):
        Console().print(f"median time to 95%: zenav {summary['speedup_to_95']:.1f}x faster than SB3")


def parse_train_args(text: str) -> list[str]:
    return shlex.split(text or "")


def _records(out: Path | list[Path]) -> list[dict[str, Any]]:
    """Every run record under one results folder or several, folder by folder, in file order."""
    folders = [out] if isinstance(out, (str, Path)) else list(out)
    return [json.loads(path.read_text()) for folder in folders for path in sorted(Path(folder).glob("*/*-seed*.json"))]


def _last3(curve: list[dict[str, Any]]) -> float:
    """The mean success of a curve's last three snapshots (in time order)."""
    return float(np.mean([p["success"] for p in sorted(curve, key=lambda p: p["t"])[-3:]]))


def results_table(out: Path | list[Path]) -> str:
    """A markdown table of every (label, kind, seed) result under `out` (one results folder or several;
    `zenav bench solve --table`), from the files alone.

    Columns: updates and env steps at the end, the greedy success on the validation map (best
    snapshot, mean of the last three, final policy), the seconds to 80/90/95% on it, and the final
    success on `cluttered` (the test map: shown, never used to choose between configs)."""
    rows = ["| config | kind | seed | updates | env steps | val. best | val. last 3 | val. final | to 80 / 90 / 95% (s) | cluttered "
            "| cluttered, best-on-val. snapshot |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in _records(out):
        curve = sorted(r["curve"], key=lambda p: p["t"])
        last3 = _last3(curve)
        reach = " / ".join("-" if r["reach"][k] is None else f"{r['reach'][k]['t']:.0f}" for k in ("80", "90", "95"))
        rows.append(f"| {r['label']} | {r['kind']} | {r['seed']} | {curve[-1]['updates']:,} | {curve[-1]['env_steps']:,} | "
                    f"{100 * max(p['success'] for p in curve):.1f}% | {100 * last3:.1f}% | {100 * r['final']['validation']['success']:.1f}% | "
                    f"{reach} | {100 * r['final']['cluttered']['success']:.1f}% | "
                    + (f"{100 * r['selected']['cluttered']:.1f}% ({r['selected']['t']:.0f} s) |" if "selected" in r else "- |"))
    return "\n".join(rows)


def success_at_updates(curve: list[dict[str, Any]], mark: int, last: int = 3) -> float | None:
    """The mean validation success of the `last` snapshots taken at or before `mark` updates (fewer
    when fewer were taken; a single snapshot moves by 10-20 points from one to the next); None
    when the run never got that far (its last snapshot has fewer updates) or had no snapshot by then."""
    points = sorted(curve, key=lambda p: p["updates"])
    if not points or points[-1]["updates"] < mark:
        return None
    before = [p["success"] for p in points if p["updates"] <= mark][-last:]
    return float(np.mean(before)) if before else None


def run_line(record: dict[str, Any]) -> str:
    """The one line a finished run prints: when it first reached 95% on validation (or that it never did) and its finals."""
    reach = record["reach"]["95"]
    reached = f"95% at {reach['t']} s" if reach else "95% never reached"
    finals = ", ".join(f"{m} {100 * record['final'][m]['success']:.1f}%" for m in FINAL_MAPS)
    return f"{record['label']} {record['kind']} seed {record['seed']}: {reached}; final {finals}"


def updates_table(out: Path | list[Path], marks: tuple[int, ...] = UPDATE_MARKS) -> str:
    """A markdown table of each run's validation success at the same numbers of gradient updates
    (`success_at_updates`: the mean of the last three snapshots at or before each mark).

    A shared 2-core VM's speed can move by 2-4x between runs of ten minutes, so the times of the
    main table mix the config with the machine's mood; the success after N updates does not
    (it still depends on the env steps per update, which a config fixes). One row per run with its
    updates per second over the run, then per config the median over its seeds of the runs that got
    that far ("n/k" seeds when not all did). The CPU probe column (`cpu_probe`, before and after
    the run) shows the machine's phase where the record has it."""
    header = ["config", "kind", "seed", "updates/s", "CPU probe before / after (GFLOP/s)",
              *(f"val. by {m // 1000}k updates" for m in marks)]
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    by_config: dict[tuple[str, str], list[list[float | None]]] = {}
    for r in _records(out):
        curve = sorted(r["curve"], key=lambda p: p["t"])
        values = [success_at_updates(curve, m) for m in marks]
        by_config.setdefault((r["label"], r["kind"]), []).append(values)
        rate = curve[-1]["updates"] / curve[-1]["t"] if curve and curve[-1]["t"] > 0 else 0.0
        probe = r.get("cpu_probe_gflops")  # absent from records made before the probe existed
        probe_cell = f"{probe['before']:.1f} / {probe['after']:.1f}" if probe else "-"
        rows.append(f"| {r['label']} | {r['kind']} | {r['seed']} | {rate:.0f} | {probe_cell} | "
                    + " | ".join("-" if v is None else f"{100 * v:.1f}%" for v in values) + " |")
    for (label, kind), runs in by_config.items():
        cells = []
        for column in zip(*runs):
            got = [v for v in column if v is not None]
            cell = f"{100 * float(np.median(got)):.1f}%" if got else "-"
            cells.append(cell if len(got) == len(column) or not got else f"{cell} ({len(got)}/{len(column)})")
        rows.append(f"| **{label}**, median | {kind} | {len(runs)} seed{'s' if len(runs) != 1 else ''} | | | " + " | ".join(cells) + " |")
    return "\n".join(rows)


@functools.cache
def _declared_defaults() -> dict[str, Any]:
    """AlgoConfig's fields that declare a value of their own (not None, which a profile fills), as JSON has them."""
    import dataclasses

    from zenav.learner.config import AlgoConfig

    return {f.name: json.loads(json.dumps(f.default)) for f in dataclasses.fields(AlgoConfig)
            if f.default is not dataclasses.MISSING and f.default is not None}


def _settings_key(record: dict[str, Any]) -> str:
    """What must match for two runs to be seeds of one config: the label, the kind, the flags, the budget and
    the settings the run resolved to (its seed aside). A setting at its declared default is left out, so a
    record from before a setting existed (which ran as its default does) pools with one that lists it."""
    resolved = dict(record.get("resolved", {}))
    defaults = _declared_defaults()
    resolved["algo"] = {k: v for k, v in resolved.get("algo", {}).items()
                        if k != "seed" and not (k in defaults and v == defaults[k])}
    return json.dumps([record["label"], record["kind"], record.get("train_args"), record.get("minutes"), resolved], sort_keys=True)


def configs_table(out: Path | list[Path]) -> str:
    """A markdown table with one row per config, its runs pooled over every folder in `out` (the same
    label, kind, flags, budget and resolved settings; seed aside): medians over the runs, ranges in brackets.

    Columns: runs, updates/s, the validation success of the final policy, of the last three snapshots
    and of the best one, the seconds to 80/90/95% on validation (a run that never got there counts as
    beyond the budget, so the median is "never" when half of them or more did not; the count reached
    follows), and the final success on `cluttered` (shown, never used to choose). A label whose runs
    resolved to different settings gets a row per settings, marked "settings 2", "settings 3"..."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in _records(out):
        groups.setdefault(_settings_key(r), []).append(r)
    rows = ["| config | kind | runs | updates/s (median) | val. final, median [min-max] | val. last 3 (median) | val. best (median) "
            "| to 80% | to 90% | to 95% | cluttered final, median [min-max] |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    seen: dict[tuple[str, str], int] = {}  # settings met so far per (label, kind)
    for runs in groups.values():
        first = runs[0]
        nth = seen[(first["label"], first["kind"])] = seen.get((first["label"], first["kind"]), 0) + 1
        name = first["label"] + (f" (settings {nth})" if nth > 1 else "")
        summary = summarise(runs)
        curves = [sorted(r["curve"], key=lambda p: p["t"]) for r in runs]
        rates = [c[-1]["updates"] / c[-1]["t"] for c in curves if c and c[-1]["t"] > 0]

        def pct(values: list[float]) -> str:
            return f"{100 * float(np.median(values)):.1f}% [{100 * min(values):.1f}-{100 * max(values):.1f}]"

        def reach(key: str) -> str:
            e = summary[key]
            t = e["median_t"]
            return (f"{t:.0f} s" if t is not None and math.isfinite(t) else "never") + f" ({e['reached']})"

        rows.append(f"| {name} | {first['kind']} | {len(runs)} | {float(np.median(rates)) if rates else 0.0:.0f} | "
                    f"{pct([r['final']['validation']['success'] for r in runs])} | "
                    f"{100 * float(np.median([_last3(c) for c in curves])):.1f}% | {100 * summary['best_validation']:.1f}% | "
                    f"{reach('80')} | {reach('90')} | {reach('95')} | {pct([r['final']['cluttered']['success'] for r in runs])} |")
    return "\n".join(rows)

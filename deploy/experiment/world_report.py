"""Training worlds compared: one config (SAC-Dense by default) trained in several worlds, each world an
experiment data folder (experiment/seed_data.py), evaluated on the same test maps.

`zenav report --worlds train=DATA_A --worlds procedural=DATA_B ... --out DIR` writes DIR/worlds.md,
`world_success.csv/.json`, `world_validation.csv/.json`, `world_improvement.csv/.json` and
`figures/worlds.png`, from the data folders alone:

1. per world and test map: the success rate across seeds (mean with a 95 % bootstrap interval over the
   seeds, and each seed's value), the collision and timeout rates, and the median linear and angular
   jerk of the successful episodes (per seed the median, then the median over the seeds);
2. per world: the final greedy success on the validation map (the last learning-curve evaluation) and,
   where the test maps evaluated the policy chosen on validation (`zenav experiment --test-policy best`),
   when each seed's was chosen and its validation success (the best of the curve's evaluations, so an
   optimistic estimate; the test maps are not);
3. per test map: P(world > the first world) (probability of improvement over the seeds).

A world may join several data folders (`--worlds mix=DATA_B,DATA_C`: more seeds of the same settings run
later); a seed found in two of them is refused. The first world is the reference. What each world was (its train map, the policy its test maps
evaluated, the env settings of its evaluations) is read from the runs' summaries and printed in the
tables, so a folder evaluated with other settings shows it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from zenav.deploy.experiment import seed_stats as ss
from zenav.deploy.experiment.report_format import fmt, jsonable, md_table, pct, write_table
from zenav.deploy.experiment.report_inputs import config_label
from zenav.deploy.experiment.seed_data import DataError, RunData, load_data
from zenav.deploy.experiment.seed_report import final_value, seed_medians


def _rate(episodes: list[dict[str, Any]], outcome: str) -> float:
    return sum(e["outcome"] == outcome for e in episodes) / len(episodes)


def _median_of_seed_medians(runs: list[RunData], map_name: str, key: str) -> float | None:
    medians = seed_medians(runs, map_name, key)
    return float(np.median(medians)) if medians else None


def _joined(values: Any) -> str:
    return ", ".join(sorted({str(v) for v in values})) or "–"


def _world_of(runs: list[RunData]) -> dict[str, Any]:
    """What a world's runs were: train map, budget, profile, shared-config hash and tested policy (joined where they differ)."""
    return {"train_map": _joined(r.summary.get("train_map") for r in runs),
            "budget": _joined(json.dumps(r.summary.get("budget"), sort_keys=True) for r in runs),
            "profile": _joined(r.summary.get("profile") for r in runs),
            "config_sha256": _joined(str(r.summary.get("config_sha256"))[:12] for r in runs),
            "test_policy": _joined(r.summary.get("test_policy", "final") for r in runs)}  # fmt: skip


def chosen_policy(run: RunData) -> tuple[int, float] | None:
    """(env steps, validation success) at which the run's tested policy was chosen, if it was best.pt."""
    for record in (run.summary.get("evals") or {}).values():
        if record.get("policy") == "best":
            return int(record["chosen_at_env_steps"]), float(record["chosen_success_rate"])
    return None


def _eval_env(runs: list[RunData], map_name: str) -> str:
    """The env settings the map's evaluations used instead of training's ({} for none)."""
    return _joined(json.dumps(((r.summary.get("evals") or {}).get(map_name) or {}).get("env_overrides") or {}, sort_keys=True)
                   for r in runs)


def _folders(where: Path | str | list[Path]) -> list[Path]:
    """A world's data folders: one path, a comma-separated list of them, or a list."""
    if isinstance(where, (list, tuple)):
        return [Path(f) for f in where]
    return [Path(f.strip()) for f in str(where).split(",") if f.strip()]


def load_worlds(worlds: list[tuple[str, Any]], algo: str, reward: str) -> dict[str, list[RunData]]:
    """label -> the runs of (algo, reward) in that world's data folder(s); DataError if one holds none or
    two folders of a world hold the same seed."""
    out: dict[str, list[RunData]] = {}
    for label, where in worlds:
        if label in out:
            raise DataError(f"world {label!r} is named twice")
        runs: list[RunData] = []
        for folder in _folders(where):
            found = [r for r in load_data(folder) if (r.algo, r.reward) == (algo, reward)]
            if not found:
                raise DataError(f"{folder}: holds no {algo}-{reward} run")
            twice = sorted({r.seed for r in found} & {r.seed for r in runs})
            if twice:
                raise DataError(f"world {label!r}: seed(s) {twice} in more than one of its data folders ({where})")
            runs += found
        out[label] = sorted(runs, key=lambda r: r.seed)
    return out


def write_world_report(worlds: list[tuple[str, Any]], out: Path, algo: str = "sac", reward: str = "dense",
                       reps: int = ss.DEFAULT_REPS, seed: int = 0) -> list[str]:
    """Write out/worlds.md, its tables and figure; return the markdown lines."""
    out = Path(out)
    by_world = load_worlds(worlds, algo, reward)
    labels = list(by_world)
    # the test maps in the order the experiments listed them (summary.json's eval_maps), then any other
    listed = [m for runs in by_world.values() for r in runs for m in (r.summary.get("eval_maps") or [])]
    maps = list(dict.fromkeys([*listed, *(m for runs in by_world.values() for r in runs for m in r.evals)]))
    maps = [m for m in maps if any(m in r.evals for runs in by_world.values() for r in runs)]
    success, validation, improvement = [], [], []
    for label, runs in by_world.items():
        world = _world_of(runs)
        for m in maps:
            done = [r for r in runs if r.evals.get(m)]
            if not done:
                continue
            scores = np.array([[ss.success_rate(r.evals[m])] for r in done])
            interval = ss.mean_interval(scores, reps=reps, seed=seed)
            success.append({"world": label, "train_map": world["train_map"], "eval_env": _eval_env(done, m), "map": m,
                            "episodes": sorted({len(r.evals[m]) for r in done}), "seeds": len(done), "seed_list": [r.seed for r in done],
                            "per_seed": scores[:, 0].tolist(), "mean": interval["point"], "lo": interval["lo"],
                            "hi": interval["hi"],
                            "collision": float(np.mean([_rate(r.evals[m], "collision") for r in done])),
                            "timeout": float(np.mean([_rate(r.evals[m], "timeout") for r in done])),
                            "lin_jerk_median": _median_of_seed_medians(done, m, "lin_jerk"),
                            "ang_jerk_median": _median_of_seed_medians(done, m, "ang_jerk")})  # fmt: skip
        finals = [final_value(r.curve)[1] for r in runs if r.curve]
        if finals:
            interval = ss.mean_interval(np.array([[v] for v in finals]), reps=reps, seed=seed)
            chosen = [chosen_policy(r) for r in runs if r.curve]
            validation.append({"world": label, "train_map": world["train_map"], "seeds": len(finals), "per_seed": finals, "mean": interval["point"],
                               "lo": interval["lo"], "hi": interval["hi"],
                               "steps_to_90": [ss.steps_to_threshold(r.curve, 0.9) for r in runs if r.curve],
                               "tested_policy": world["test_policy"],
                               "chosen_env_steps": [c and c[0] for c in chosen], "chosen_success": [c and c[1] for c in chosen]})  # fmt: skip
    reference = labels[0]
    for label in labels[1:]:
        for m in maps:
            x = np.array([[ss.success_rate(r.evals[m])] for r in by_world[label] if r.evals.get(m)])
            y = np.array([[ss.success_rate(r.evals[m])] for r in by_world[reference] if r.evals.get(m)])
            if len(x) and len(y):
                p = ss.probability_of_improvement(x, y, reps=reps, seed=seed)
                improvement.append({"a": label, "b": reference, "map": m, "seeds_a": len(x), "seeds_b": len(y),
                                    "p": p["point"], "lo": p["lo"], "hi": p["hi"]})  # fmt: skip

    name = config_label(algo, reward)
    md = [f"# {name} trained in different worlds", "",
          f"Each world is one experiment data folder: {name} trained there, evaluated greedily on the test maps (the "
          "table of worlds gives each one's budget, profile and shared-config hash, so a difference shows). Success: mean over the seeds with a 95 % bootstrap interval "
          f"({reps} resamples over the seeds). Jerk: the median over the seeds of each seed's median over its successful "
          "episodes, in (m/s³)² and (rad/s³)². Rebuilt from the data folders alone with `zenav report --worlds LABEL=DIR ...`.", ""]  # fmt: skip
    md += ["## The worlds", "",
           md_table(["World", "Trained on", "Budget", "Profile", "Config sha256", "Tested policy", "Seeds", "Data"],
                    [[label, w["train_map"], w["budget"], w["profile"], w["config_sha256"], w["test_policy"], str(len(runs)),
                      ", ".join(f"`{f}`" for f in _folders(folder))]
                     for (label, folder), runs in zip(worlds, by_world.values())
                     for w in [_world_of(runs)]]), ""]  # fmt: skip
    md += ["## Success on the test maps", "",
           md_table(["World", "Map", "Evaluated with", "Episodes", "Seeds", "Success [95% CI]", "Per seed", "Collision",
                     "Timeout", "Linear jerk", "Angular jerk"],
                    [[r["world"], r["map"], r["eval_env"], "/".join(map(str, r["episodes"])), str(r["seeds"]),
                      f"{pct(r['mean'])} [{pct(r['lo'])}, {pct(r['hi'])}]",
                      ", ".join(f"s{s} {pct(v)}" for s, v in zip(r["seed_list"], r["per_seed"])), pct(r["collision"]),
                      pct(r["timeout"]), fmt(r["lin_jerk_median"], 0), fmt(r["ang_jerk_median"], 0)] for r in success]), ""]  # fmt: skip
    md += ["## The validation map (the last learning-curve evaluation)", "",
           "Tested policy: `final` is the last checkpoint (its success is the final column); `best` is the "
           "checkpoint the learning curve rated highest here, with each seed's rating and env steps. That rating "
           "is the best of the curve's evaluations, so it overstates the policy; the test maps do not.", "",
           md_table(["World", "Seeds", "Final success [95% CI]", "Per seed", "Seeds reaching 90 %", "Tested policy"],
                    [[r["world"], str(r["seeds"]), f"{pct(r['mean'])} [{pct(r['lo'])}, {pct(r['hi'])}]",
                      ", ".join(pct(v) for v in r["per_seed"]), f"{sum(s is not None for s in r['steps_to_90'])}/{r['seeds']}",
                      _tested_text(r)] for r in validation]), ""]  # fmt: skip
    if improvement:
        md += [f"## Against `{reference}`", "",
               "P(A > B): the chance that a seed of A beats a seed of B on the map (ties 1/2), with a 95 % bootstrap "
               "interval; 0.5 is no difference.", "",
               md_table(["Map", "Comparison", "Seeds", "P(A > B) [95% CI]"],
                        [[r["map"], f"P({r['a']} > {r['b']})", f"{r['seeds_a']} / {r['seeds_b']}",
                          f"{fmt(r['p'])} [{fmt(r['lo'])}, {fmt(r['hi'])}]"] for r in improvement]), ""]  # fmt: skip
    figure = _figure(out / "figures" / "worlds.png", success, labels, maps)
    md += [f"![success per test map and training world]({figure.relative_to(out)})", ""]
    tables = {"world_success": success, "world_validation": validation, "world_improvement": improvement}
    for table, rows in tables.items():
        write_table(out, table, rows)
    md += [f"Tables: {', '.join(f'`{t}.csv`' for t in tables)} (and .json) beside this file.", ""]
    (out / "worlds.json").write_text(json.dumps(jsonable({"worlds": [[label, ",".join(map(str, _folders(f)))] for label, f in worlds], "maps": maps,
                                                           "reps": reps, "seed": seed, **tables}), indent=1, allow_nan=False))  # fmt: skip
    (out / "worlds.md").write_text("\n".join(md) + "\n")
    return md


def _tested_text(row: dict[str, Any]) -> str:
    """`final`, or `best:` and each seed's validation rating at its env steps (`best: 92.19% at 140,864, ...`)."""
    chosen = [f"{pct(rate)} at {steps:,}" for steps, rate in zip(row["chosen_env_steps"], row["chosen_success"]) if steps is not None]
    return f"{row['tested_policy']}: {', '.join(chosen)}" if chosen else row["tested_policy"]


def _figure(path: Path, rows: list[dict[str, Any]], labels: list[str], maps: list[str]) -> Path:
    from zenav.deploy.experiment.report_figures import _plt as pyplot
    from zenav.deploy.experiment.report_figures import _save as save_figure

    fig, ax = pyplot().subplots(figsize=(max(6.0, 1.3 * len(maps) * len(labels) / 2 + 2), 3.8))
    width = 0.8 / max(1, len(labels))
    by = {(r["world"], r["map"]): r for r in rows}
    for i, label in enumerate(labels):
        xs, ys, lo, hi = [], [], [], []
        for j, m in enumerate(maps):
            r = by.get((label, m))
            if r is None:
                continue
            xs.append(j + (i - (len(labels) - 1) / 2) * width)
            ys.append(r["mean"])
            lo.append(r["mean"] - r["lo"])
            hi.append(r["hi"] - r["mean"])
        ax.bar(xs, ys, width=width, yerr=[lo, hi], capsize=3, label=label)
    ax.set_xticks(range(len(maps)), maps, rotation=15)
    ax.set_ylabel("greedy success (mean over seeds)")
    ax.set_ylim(0, 1.05)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    return path


__all__ = ["write_world_report", "load_worlds"]

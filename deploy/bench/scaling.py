"""`zenav bench scaling`: the figures docs/SCALING.md is built from, measured on this machine.

- actor: env steps/s one actor core gives flat out (the batched env with SLAM, the numpy policy's
  forward pass with one BLAS thread and the framing; a null sink, so no network and no learner),
  for K = 16 and 64 robots and three policy sizes;
- learner: SAC gradient updates/s (fp32, a replay of 20 000 random rows) at 1 and 2 torch
  threads for the small profile's hidden (128, 128) and (256, 256) at batch 128 and the paper's
  (800, 600) at batch 256;
- from both: how many actor cores one learner keeps busy at a given update-to-data ratio
  (updates per env step): cores = learner updates/s / (ratio x env steps/s per actor core).

Each figure is the median of several timed windows; nothing else should run meanwhile.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

UTD_RATIOS = (1.0, 0.5, 0.25, 0.125)
"""Update-to-data ratios the table is computed for (1: the paper's one update per env step)."""


class _NullSink:
    """Takes frames and drops them: the actor's cost without the transport."""

    def wait_for_credit(self, timeout: float | None = None) -> bool:
        return True

    def publish_transitions(self, batch: Any, policy_version: int) -> None:
        pass

    def publish_episodes(self, episodes: Any) -> None:
        pass

    def note_env_steps_per_s(self, rate: float) -> None:
        pass

    def close(self) -> None:
        pass


class _FixedWeights:
    def __init__(self, msg: Any) -> None:
        self.msg = msg

    def fetch(self, timeout: float) -> Any:
        return self.msg

    def latest(self) -> Any:
        return None

    def close(self) -> None:
        pass


def _median_rate(step: Any, count: Any, windows: int, seconds: float) -> tuple[float, list[float]]:
    rates = []
    for _ in range(windows):
        c0, t0 = count(), time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            step()
        rates.append((count() - c0) / (time.perf_counter() - t0))
    return float(np.median(rates)), [round(r, 1) for r in rates]


def measure_actor(hidden: tuple[int, ...], robots: int, windows: int = 3, seconds: float = 3.0) -> dict[str, Any]:
    from zenav.actors.actor import Actor, ActorConfig
    from zenav.common.sim import EnvConfig
    from zenav.learner.algorithms import make_algorithm
    from zenav.learner.config import algo_config

    msg = make_algorithm(algo_config("sac", "small", hidden=hidden)).weights_message(1)  # version 0 acts uniformly at random
    actor = Actor(ActorConfig(actor_id="bench", num_envs=robots, seed=0, env=EnvConfig(map="train", reward="dense")),
                  _NullSink(), _FixedWeights(msg))  # type: ignore[arg-type]
    actor.start()
    for _ in range(20):
        actor.step()
    rate, all_rates = _median_rate(actor.step, lambda: actor.env_steps, windows, seconds)
    return {"what": "actor", "hidden": list(hidden), "robots": robots, "env_steps_per_s": round(rate, 1), "windows": all_rates}


def measure_learner(hidden: tuple[int, ...], batch: int, threads: int, windows: int = 5, per_window: int = 50) -> dict[str, Any]:
    import torch

    from zenav.common.types import ACT_DIM, OBS_DIM, TransitionBatch
    from zenav.learner.algorithms import flush_denormals, make_algorithm
    from zenav.learner.config import algo_config
    from zenav.learner.replay import ReplayBuffer

    flush_denormals()
    torch.set_num_threads(threads)
    rows, rng = 20_000, np.random.default_rng(0)
    replay = ReplayBuffer(rows, OBS_DIM, ACT_DIM)
    replay.add(TransitionBatch(obs=rng.random((rows, OBS_DIM), dtype=np.float32),
                               actions=rng.uniform(-1, 1, (rows, ACT_DIM)).astype(np.float32),
                               rewards=rng.random(rows, dtype=np.float32), next_obs=rng.random((rows, OBS_DIM), dtype=np.float32),
                               terminations=np.zeros(rows, bool), truncations=np.zeros(rows, bool)))
    algo = make_algorithm(algo_config("sac", "small", hidden=hidden, batch_size=batch, bf16=False))
    done = [0]

    def step() -> None:
        for _ in range(per_window // 10):
            algo.update(replay.sample(batch))
        done[0] += per_window // 10

    for _ in range(20):
        algo.update(replay.sample(batch))
    rate, all_rates = _median_rate(step, lambda: done[0], windows, 1.0)
    return {"what": "learner", "algo": "sac", "hidden": list(hidden), "batch": batch, "threads": threads, "bf16": False,
            "updates_per_s": round(rate, 1), "windows": all_rates}


def actor_cores(updates_per_s: float, env_steps_per_core: float, ratio: float) -> float:
    """Actor cores one learner keeps busy: it consumes updates_per_s / ratio env steps per second."""
    return updates_per_s / (ratio * env_steps_per_core)


def run(json_out: bool = False) -> list[dict[str, Any]]:
    from threadpoolctl import threadpool_limits

    from zenav.deploy.bench.provenance import stamp

    with threadpool_limits(limits=1):  # one actor core: one BLAS thread for its numpy policy, as an actor process sets it
        records = [measure_actor(hidden, robots) for hidden in ((128, 128), (256, 256), (800, 600)) for robots in (16, 64)]
    import torch

    threads_before = torch.get_num_threads()
    records += [measure_learner(hidden, batch, threads) for threads in (1, 2)
                for hidden, batch in (((128, 128), 128), ((256, 256), 128), ((800, 600), 256))]
    torch.set_num_threads(threads_before)
    actor_rate = {(tuple(r["hidden"]), r["robots"]): r["env_steps_per_s"] for r in records if r["what"] == "actor"}
    for r in [r for r in records if r["what"] == "learner"]:
        per_core = actor_rate[(tuple(r["hidden"]), 16)]
        records.append({"what": "actor_cores_per_learner", "hidden": r["hidden"], "batch": r["batch"], "threads": r["threads"],
                        "robots_per_actor": 16, **{f"utd_{ratio:g}": round(actor_cores(r["updates_per_s"], per_core, ratio), 3)
                                                   for ratio in UTD_RATIOS}})
    stamp(records)
    if json_out:
        print(json.dumps(records, indent=1))
    else:
        from rich.console import Console
        from rich.table import Table

        console = Console()
        table = Table(title="one actor core, flat out (env + SLAM + policy + framing)")
        for col in ("policy hidden", "robots", "env steps/s"):
            table.add_column(col, justify="right")
        for r in records:
            if r["what"] == "actor":
                table.add_row(str(r["hidden"]), str(r["robots"]), f"{r['env_steps_per_s']:,.0f}")
        console.print(table)
        table = Table(title="one learner, SAC fp32; actor cores (16 robots each) it keeps busy per update-to-data ratio")
        for col in ("hidden", "batch", "threads", "updates/s", *(f"cores at {ratio:g}" for ratio in UTD_RATIOS)):
            table.add_column(col, justify="right")
        cores = {(tuple(r["hidden"]), r["threads"]): r for r in records if r["what"] == "actor_cores_per_learner"}
        for r in records:
            if r["what"] == "learner":
                c = cores[(tuple(r["hidden"]), r["threads"])]
                table.add_row(str(r["hidden"]), str(r["batch"]), str(r["threads"]), f"{r['updates_per_s']:.0f}",
                              *(f"{c[f'utd_{ratio:g}']:.2f}" for ratio in UTD_RATIOS))
        console.print(table)
    return records

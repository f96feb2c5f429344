"""Learner benchmark (a command, never a timed test): gradient updates per second.

For every algorithm at each profile (default: the paper's, batch 256 and [800, 600]), with each
thread count and with bf16 autocast off and on, it times `Algorithm.update` on pre-generated
numpy batches: a warm-up, then several timed windows, reporting the median window's rate.

Also, when available:
- replay buffer insert and sample rates (`learner.replay.ReplayBuffer`, written separately), and prioritized
  replay's sample plus priority write-back with its sum tree kept to level 12 and to its root;
- Stable-Baselines3's SAC / TD3 / DDPG `train()` at the same sizes on a prefilled buffer, side by
  side, with the ratio ours / SB3 measured in the same run (SB3 is not a project dependency:
  `pip install stable-baselines3` to get these rows; its time includes its own buffer sampling,
  about 1% of an update at this size);
- "lever" rows: the fused twin critic against two separate critics (forward + backward), and
  fused against foreach Adam, so the speed levers stay measured;
- with `checkpoint=PATH` (a run's latest.pt), the update rate of that trained state with denormal
  flushing off and on: fresh networks have no denormals, a trained Adam state has many (see
  `learner.algorithms.flush_denormals`), so only a real checkpoint shows that lever.

`run(json_out=True)` prints a JSON list; otherwise a rich table. `zenav bench learner` calls it.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from zenav.deploy.bench.provenance import stamp
from zenav.common.networks import FusedCritic, mlp
from zenav.common.types import ACT_DIM, OBS_DIM, ReplaySample, TransitionBatch
from zenav.learner.algorithms import make_algorithm
from zenav.learner.config import ALGOS, AlgoConfig, algo_config

WINDOWS = 5
"""Timed windows per measurement; the median window is reported."""
WARMUP_FRACTION = 0.2
"""Share of the time budget spent warming up (allocator, MKL/oneDNN kernel selection)."""
BATCHES = 8
"""Distinct pre-generated batches cycled through the updates."""


def _random_batch(rng: np.random.Generator, size: int) -> ReplaySample:
    return ReplaySample(
        obs=rng.uniform(-1, 1, (size, OBS_DIM)).astype(np.float32),
        actions=rng.uniform(-1, 1, (size, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(0, 1, size).astype(np.float32),
        next_obs=rng.uniform(-1, 1, (size, OBS_DIM)).astype(np.float32),
        terminations=(rng.random(size) < 0.05).astype(np.float32),
    )


def _warm_up(step: Callable[[], int], seconds: float) -> None:
    deadline = time.perf_counter() + seconds
    step()
    while time.perf_counter() < deadline:
        step()


def _window(step: Callable[[], int], seconds: float) -> float:
    """Items per second over one window of at least `seconds`."""
    items, start = 0, time.perf_counter()
    while True:
        items += step()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return items / elapsed


def _interleaved_rates(steps: list[Callable[[], int]], seconds: float) -> list[list[float]]:
    """Per-step window rates, the windows of all steps interleaved round by round.

    Interleaving spreads any load from other processes evenly over the compared variants, so the
    ratios between them stay meaningful on a shared machine even when the absolute rates do not.
    """
    for step in steps:
        _warm_up(step, seconds * WARMUP_FRACTION)
    window = seconds * (1.0 - WARMUP_FRACTION) / WINDOWS
    rates: list[list[float]] = [[] for _ in steps]
    for _ in range(WINDOWS):
        for step, step_rates in zip(steps, rates):
            step_rates.append(_window(step, window))
    return rates


def _rate(step: Callable[[], int], seconds: float) -> tuple[float, list[float]]:
    """Median rate (items/s) over WINDOWS windows of seconds/WINDOWS each, after a warm-up."""
    windows = _interleaved_rates([step], seconds)[0]
    return statistics.median(windows), windows


Runner = tuple[dict[str, Any], Callable[[], int]]
"""A record to fill in and the step to time (returns the number of updates it did)."""


def _ours(algo: str, profile: str, bf16: bool, weighted: bool = False, **overrides: Any) -> Runner:
    """zenav's update at `profile` (with AlgoConfig `overrides`); `weighted`: batches carry 3-step discounts
    and importance weights, as `zenav train`'s small SAC samples them."""
    cfg = algo_config(algo, profile, bf16=bf16, **overrides)
    algorithm = make_algorithm(cfg)
    rng = np.random.default_rng(0)
    batches = [_random_batch(rng, cfg.batch_size) for _ in range(BATCHES)]  # type: ignore[arg-type]
    if weighted:
        batches = [batch._replace(discounts=np.full(cfg.batch_size, cfg.gamma ** 3, np.float32),  # type: ignore[arg-type]
                                  weights=rng.uniform(0.5, 1.0, cfg.batch_size).astype(np.float32))
                   for batch in batches]
    counter = [0]

    def step() -> int:
        algorithm.update(batches[counter[0] % BATCHES])
        counter[0] += 1
        return 1

    step.algorithm = algorithm  # type: ignore[attr-defined]  (for the caller to close)
    return {"impl": "zenav", "algo": algo, "profile": profile, "bf16": bf16, "batch_size": cfg.batch_size,
            "hidden": list(cfg.hidden)}, step  # type: ignore[arg-type]


def _sb3(algo: str, profile: str) -> Runner:
    import gymnasium as gym  # noqa: PLC0415
    import stable_baselines3 as sb3  # noqa: PLC0415
    from stable_baselines3.common.logger import configure  # noqa: PLC0415

    cfg = algo_config(algo, profile)
    hidden = list(cfg.hidden)  # type: ignore[arg-type]

    class DummyEnv(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)

        def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
            super().reset(seed=seed)
            return np.zeros(OBS_DIM, np.float32), {}

        def step(self, action):  # noqa: ANN001, ANN202
            return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}

    common = {"buffer_size": 20_000, "batch_size": cfg.batch_size, "gamma": cfg.gamma, "tau": cfg.tau,
              "learning_starts": 0, "device": "cpu", "seed": 0, "verbose": 0}
    if algo == "sac":
        model = sb3.SAC("MlpPolicy", DummyEnv(), learning_rate=cfg.actor_lr, target_entropy=cfg.target_entropy,
                        policy_kwargs={"net_arch": {"pi": hidden, "qf": hidden}}, **common)
    else:
        kind = sb3.TD3 if algo == "td3" else sb3.DDPG
        model = kind("MlpPolicy", DummyEnv(), learning_rate=cfg.critic_lr,
                     policy_kwargs={"net_arch": {"pi": hidden, "qf": hidden}}, **common)
    model.set_logger(configure(None, [""]))
    buffer = model.replay_buffer
    rng = np.random.default_rng(0)
    size = buffer.buffer_size
    buffer.observations[:] = rng.uniform(-1, 1, buffer.observations.shape)
    buffer.next_observations[:] = rng.uniform(-1, 1, buffer.next_observations.shape)
    buffer.actions[:] = rng.uniform(-1, 1, buffer.actions.shape)
    buffer.rewards[:] = rng.normal(0, 1, buffer.rewards.shape)
    buffer.dones[:] = rng.random(buffer.dones.shape) < 0.05
    buffer.full, buffer.pos = True, 0
    steps_per_call = 2

    def step() -> int:
        model.train(gradient_steps=steps_per_call, batch_size=cfg.batch_size)
        return steps_per_call

    assert size > cfg.batch_size  # type: ignore[operator]
    return {"impl": "sb3", "algo": algo, "profile": profile, "bf16": False, "batch_size": cfg.batch_size,
            "hidden": hidden}, step


def _bench_replay(seconds: float) -> list[dict[str, Any]]:
    from zenav.learner.replay import ReplayBuffer  # noqa: PLC0415

    capacity, insert_size, sample_size = 1_000_000, 64, 256
    buffer = ReplayBuffer(capacity, OBS_DIM, ACT_DIM)
    rng = np.random.default_rng(0)
    chunk = TransitionBatch(
        obs=rng.uniform(-1, 1, (insert_size, OBS_DIM)).astype(np.float32),
        actions=rng.uniform(-1, 1, (insert_size, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(0, 1, insert_size).astype(np.float32),
        next_obs=rng.uniform(-1, 1, (insert_size, OBS_DIM)).astype(np.float32),
        terminations=np.zeros(insert_size, bool), truncations=np.zeros(insert_size, bool))

    def insert() -> int:
        buffer.add(chunk)
        return insert_size

    def sample() -> int:
        buffer.sample(sample_size)
        return 1

    insert_rate, _ = _rate(insert, seconds / 2)
    sample_rate, _ = _rate(sample, seconds / 2)
    return [{"impl": "replay", "op": "insert", "chunk": insert_size, "transitions_per_s": insert_rate},
            {"impl": "replay", "op": "sample", "batch_size": sample_size, "samples_per_s": sample_rate,
             "transitions_per_s": sample_rate * sample_size}, *_bench_prioritized(seconds / 2)]


def _bench_prioritized(seconds: float) -> list[dict[str, Any]]:
    """Prioritized replay as `zenav train`'s small SAC uses it (300 000 rows, all filled, batches of 128): one
    sample plus one priority write-back per call, its sum tree kept to level 12 (the default) against one
    kept to its root, interleaved."""
    from zenav.learner.replay import PrioritizedReplayBuffer, SumTree  # noqa: PLC0415

    capacity, batch_size, rng = 300_000, 128, np.random.default_rng(0)
    rows = TransitionBatch(
        obs=rng.uniform(-1, 1, (capacity, OBS_DIM)).astype(np.float32),
        actions=rng.uniform(-1, 1, (capacity, ACT_DIM)).astype(np.float32),
        rewards=rng.normal(0, 1, capacity).astype(np.float32),
        next_obs=rng.uniform(-1, 1, (capacity, OBS_DIM)).astype(np.float32),
        terminations=np.zeros(capacity, bool), truncations=np.zeros(capacity, bool),
        discounts=np.full(capacity, 0.97, np.float32))
    errors = rng.exponential(1.0, capacity)
    steps, records = [], []
    for top in (SumTree.TOP, 0):
        buffer = PrioritizedReplayBuffer(capacity, OBS_DIM, ACT_DIM, seed=0, gamma=0.99)
        buffer.tree = SumTree(capacity, top=top)
        buffer.add(rows)
        buffer.update_priorities(np.arange(capacity), errors)

        def step(buffer: PrioritizedReplayBuffer = buffer) -> int:
            sample = buffer.sample(batch_size)
            buffer.update_priorities(sample.indices, errors[:batch_size])
            return 1

        steps.append(step)
        records.append({"impl": "replay", "op": f"prioritized_sample_and_update_top{top}", "batch_size": batch_size,
                        "capacity": capacity, "tree_top": top})
    for record, windows in zip(records, _interleaved_rates(steps, seconds)):
        record["samples_per_s"] = statistics.median(windows)
        record["transitions_per_s"] = record["samples_per_s"] * batch_size
    return records


def _bench_levers(profile: str, seconds: float) -> list[dict[str, Any]]:
    """Fused vs separate twin critics (forward + backward), fused vs foreach Adam, fp32 and bf16."""
    cfg = algo_config("td3", profile)
    hidden, size = tuple(cfg.hidden), int(cfg.batch_size)  # type: ignore[arg-type]
    obs, actions = torch.rand(size, OBS_DIM), torch.rand(size, ACT_DIM)
    fused = FusedCritic(OBS_DIM, ACT_DIM, hidden, 2)
    separate = [mlp(OBS_DIM + ACT_DIM, hidden, 1) for _ in range(2)]
    records: list[dict[str, Any]] = []

    def critics(forward: Callable[[], torch.Tensor], bf16: bool) -> Callable[[], int]:
        def step() -> int:
            with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                values = forward()
            values.float().pow(2).mean().backward()
            return 1
        return step

    def forward_separate() -> torch.Tensor:
        x = torch.cat([obs, actions], -1)
        return torch.stack([critic(x).squeeze(-1) for critic in separate])

    runners: list[Runner] = []
    for bf16 in (False, True):
        for name, forward in (("critic_fused", lambda: fused(obs, actions)), ("critic_separate", forward_separate)):
            runners.append(({"impl": "lever", "lever": name, "profile": profile, "bf16": bf16}, critics(forward, bf16)))
    for kind in ("fused", "foreach"):
        params = [torch.nn.Parameter(p.detach().clone()) for p in fused.parameters()]
        for p in params:
            p.grad = torch.randn_like(p)
        optimizer = torch.optim.Adam(params, lr=1e-4, **{kind: True})
        runners.append(({"impl": "lever", "lever": f"adam_{kind}", "profile": profile, "bf16": False},
                        lambda optimizer=optimizer: optimizer.step() or 1))
    for (record, _), windows in zip(runners, _interleaved_rates([step for _, step in runners], seconds)):
        records.append({**record, "per_s": statistics.median(windows)})
    return records


def _bench_parallel(profile: str, seconds: float) -> list[dict[str, Any]]:
    """SAC's update with the actor's branch in a second thread (`parallel_update`) and in a process of its
    own (`split_update`) against the sequential update, each also with compiled loss graphs (`compile`;
    compiled in the warm-up), one torch thread each, on batches with n-step discounts and importance
    weights as `zenav train`'s small SAC samples them; the ratios are the levers'."""
    modes = {"sequential": {}, "parallel": {"parallel_update": True}, "split": {"split_update": True},
             "sequential_compiled": {"compile": True}, "split_compiled": {"split_update": True, "compile": True}}
    runners = [({"impl": "lever", "lever": f"sac_update_{mode}", "profile": profile, "bf16": False},
                _ours("sac", profile, False, weighted=True, **overrides)) for mode, overrides in modes.items()]
    try:
        rates = _interleaved_rates([step for _, (_, step) in runners], seconds)
    finally:
        for _, (_, step) in runners:
            step.algorithm.close()  # type: ignore[attr-defined]
    return [{**record, "per_s": statistics.median(windows)} for (record, _), windows in zip(runners, rates)]


def _denormal_share(algorithm: Any) -> float:
    """Share of the optimizers' float32 state entries that are denormal (nonzero, below float32's normal range)."""
    tiny = torch.finfo(torch.float32).tiny
    total = denormal = 0
    for optimizer in (algorithm.actor_optimizer, algorithm.qf_optimizer):
        for state in optimizer.state.values():
            for value in state.values():
                if torch.is_tensor(value) and value.dtype == torch.float32 and value.numel() > 1:
                    magnitude = value.abs()
                    total += value.numel()
                    denormal += int(((magnitude > 0) & (magnitude < tiny)).sum())
    return denormal / total if total else 0.0


def _bench_checkpoint(path: str, checkpoint: dict[str, Any], seconds: float) -> list[dict[str, Any]]:
    """A trained checkpoint's `update` rate with denormal flushing off and on (interleaved windows)."""
    from zenav.learner.checkpoint import restore  # noqa: PLC0415

    cfg = AlgoConfig(**{**checkpoint["config"]["algo"], "threads": 1, "device": "cpu"})
    rng = np.random.default_rng(0)
    batches = [_random_batch(rng, cfg.batch_size) for _ in range(BATCHES)]  # type: ignore[arg-type]
    runners: list[Runner] = []
    for flush in (False, True):
        algorithm = make_algorithm(cfg)  # (this turns flushing on)
        torch.set_flush_denormal(False)  # load the state as saved: flushing while loading would zero it
        restore(checkpoint, algorithm, None)
        share = _denormal_share(algorithm)
        counter = [0]

        def step(algorithm: Any = algorithm, flush: bool = flush, counter: list[int] = counter) -> int:
            torch.set_flush_denormal(flush)
            algorithm.update(batches[counter[0] % BATCHES])
            counter[0] += 1
            return 1

        runners.append(({"impl": "lever", "lever": f"trained_state_flush_denormal_{'on' if flush else 'off'}",
                         "profile": cfg.profile, "bf16": bool(cfg.bf16),
                         "algo": cfg.algo, "checkpoint": str(path), "denormal_share_at_load": share}, step))
    try:
        rates = _interleaved_rates([step for _, step in runners], seconds)
    finally:
        torch.set_flush_denormal(True)  # as every CPU Algorithm leaves it
    return [{**record, "per_s": statistics.median(windows)} for (record, _), windows in zip(runners, rates)]


def run(json_out: bool, seconds: float = 2.0, threads: Sequence[int] = (1, 2), profiles: Sequence[str] = ("paper",),
        algos: Sequence[str] = ALGOS, sb3: bool = True, levers: bool = True,
        checkpoint: str | None = None) -> list[dict[str, Any]]:
    """Measure, print (JSON list or a rich table) and return the records.

    `seconds` is the budget per measured variant (warm-up plus WINDOWS windows); the windows of all
    variants at one thread count are interleaved round by round.
    """
    trained = None
    if checkpoint is not None:  # a bad path or file fails now, before minutes of measuring
        from zenav.learner.checkpoint import load_checkpoint  # noqa: PLC0415

        trained = load_checkpoint(checkpoint)
    notes: list[str] = []
    have_sb3 = False
    if sb3:
        try:
            import stable_baselines3  # noqa: F401, PLC0415

            have_sb3 = True
        except ImportError:
            notes.append("stable-baselines3 not installed: no side-by-side rows (pip install stable-baselines3)")
    torch_threads = torch.get_num_threads()
    records: list[dict[str, Any]] = []
    load_before = os.getloadavg()[0]
    try:
        for profile in profiles:
            for n_threads in threads:
                torch.set_num_threads(n_threads)
                runners = [_ours(algo, profile, bf16) for algo in algos for bf16 in (False, True)]
                if have_sb3:
                    runners += [_sb3(algo, profile) for algo in algos]
                all_windows = _interleaved_rates([step for _, step in runners], seconds)
                group = []
                for (record, _), windows in zip(runners, all_windows):
                    rate = statistics.median(windows)
                    group.append({**record, "bench": "learner", "threads": n_threads, "updates_per_s": rate,
                                  "ms_per_update": 1e3 / rate, "windows": windows})
                reference = {r["algo"]: r["updates_per_s"] for r in group if r["impl"] == "sb3"}
                for record in group:
                    if record["impl"] == "zenav" and record["algo"] in reference:
                        record["vs_sb3"] = record["updates_per_s"] / reference[record["algo"]]
                records += group
                del runners
                if levers:
                    records += [{**r, "bench": "learner", "threads": n_threads} for r in _bench_levers(profile, seconds / 2)]
                    if n_threads == 1 and "sac" in algos:  # each branch runs on one thread
                        records += [{**r, "bench": "learner", "threads": 1} for r in _bench_parallel(profile, seconds)]
        torch.set_num_threads(1)
        if checkpoint is not None and trained is not None:
            records += [{**r, "bench": "learner", "threads": 1} for r in _bench_checkpoint(checkpoint, trained, seconds)]
        try:
            records += [{**r, "bench": "learner", "threads": 1} for r in _bench_replay(seconds)]
        except ImportError:
            notes.append("learner/replay.py not present: replay insert/sample rates skipped")
    finally:
        torch.set_num_threads(torch_threads)
    load = max(load_before, os.getloadavg()[0])
    for record in records:
        record["loadavg_1min"] = load
    if load > 1.5:
        notes.append(f"1-minute load average reached {load:.1f} on {os.cpu_count()} CPUs: other processes were "
                     "running; absolute rates are low, ratios (interleaved windows) still compare like with like")
    stamp(records)
    if json_out:
        print(json.dumps(records, indent=1))
    else:
        _print_table(records, notes)
    return records


def _print_table(records: list[dict[str, Any]], notes: list[str]) -> None:
    from rich.console import Console  # noqa: PLC0415
    from rich.table import Table  # noqa: PLC0415

    console = Console()
    table = Table(title="learner: gradient updates/s (median window)")
    for column in ("impl", "algo", "profile", "threads", "bf16", "updates/s", "ms/update", "vs SB3"):
        table.add_column(column, justify="right" if column in ("updates/s", "ms/update", "vs SB3", "threads") else "left")
    for r in (r for r in records if r["impl"] in ("zenav", "sb3")):
        table.add_row(r["impl"], r["algo"], r["profile"], str(r["threads"]), "on" if r["bf16"] else "off",
                      f"{r['updates_per_s']:.1f}", f"{r['ms_per_update']:.1f}",
                      f"{r['vs_sb3']:.2f}x" if "vs_sb3" in r else "")
    console.print(table)
    lever_rows = [r for r in records if r["impl"] == "lever"]
    if lever_rows:
        levers = Table(title="speed levers (calls/s)")
        for column in ("lever", "profile", "threads", "bf16", "per s"):
            levers.add_column(column)
        for r in lever_rows:
            label = r["lever"] + (f" ({r['denormal_share_at_load']:.1%} of the Adam state denormal)"
                                  if "denormal_share_at_load" in r else "")
            levers.add_row(label, r["profile"], str(r["threads"]), "on" if r["bf16"] else "off", f"{r['per_s']:.1f}")
        console.print(levers)
    for r in (r for r in records if r["impl"] == "replay"):
        detail = f"{r['samples_per_s']:.0f} batches of {r['batch_size']}/s, " if "chunk" not in r else f"chunks of {r['chunk']}, "
        console.print(f"replay {r['op']}: {detail}{r['transitions_per_s']:.3g} transitions/s")
    for note in notes:
        console.print(f"[yellow]note:[/yellow] {note}")


if __name__ == "__main__":
    run(json_out=False)

"""`zenav bench policy`: what an actor pays for its policy, the numpy network against the torch one.

An actor steps K robots and asks its policy for K actions per step, so the policy's cost per call
adds to the simulator's (`zenav bench sim`). Two kinds of record:

- `act`: microseconds per `Policy.act(obs, "explore")` call at each profile and K, the numpy policy
  an actor runs (`actors.policy.Policy`, one BLAS thread as an actor sets it) beside the same
  weights as the learner's torch module (`Policy.torch_network()`, one torch thread, the squashed
  sample drawn the same way), their windows interleaved; the ratio is torch / numpy.
- `startup`: wall seconds for a fresh Python process to import what an actor imports and build its
  policy (the numpy path), beside a process that also imports torch (what an actor paid before its
  policy ran in numpy). Median of several process starts.

Each figure is the median of several windows after a warm-up. Nothing here is a test.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from zenav.actors.policy import Policy, actor_shapes
from zenav.common.types import ACT_DIM, OBS_DIM, WeightsMessage
from zenav.deploy.bench.provenance import stamp
from zenav.learner.config import PROFILES, algo_config

SIZES = (1, 16, 64, 256)
WINDOWS = 5
STARTS = 5
"""Process starts per start-up figure."""

_ACTOR_IMPORTS = ("import numpy as np\n"
                  "import zenav.actors.actor\n"
                  "from zenav.actors.policy import Policy\n"
                  "from zenav.deploy.roles.processes import limit_blas_threads\n"
                  "limit_blas_threads(1)\n")
"""What an actor process imports before its first policy step (deploy/roles/processes.py starts it)."""


def random_weights(hidden: tuple[int, ...], seed: int = 0, algo: str = "sac") -> WeightsMessage:
    """A weights message of `algo`'s actor with uniform weights scaled like nn.Linear's init."""
    rng = np.random.default_rng(seed)
    shapes = actor_shapes(algo, OBS_DIM, ACT_DIM, hidden)
    state = {}
    for name, shape in shapes.items():  # a bias takes its weight's bound, 1 / sqrt(fan_in)
        bound = 1.0 / np.sqrt(shapes[name.rsplit(".", 1)[0] + ".weight"][1])
        state[name] = rng.uniform(-bound, bound, shape).astype(np.float32)
    meta = {"algo": algo, "profile": "bench", "hidden": list(hidden), "obs_dim": OBS_DIM, "act_dim": ACT_DIM,
            "exploration_noise": 0.1}
    return WeightsMessage(version=1, state=state, meta=meta)


def _window_us(call: Callable[[], None], seconds: float) -> float:
    """Microseconds per call over one window of at least `seconds`."""
    calls, start = 0, time.perf_counter()
    while True:
        call()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return elapsed / calls * 1e6


def _torch_act(policy: Policy) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    """The torch module's explore step, as an actor ran it before: forward, numpy noise, squash."""
    import torch  # noqa: PLC0415

    network = policy.torch_network()

    def act(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        with torch.inference_mode():
            mean, log_std = network(torch.from_numpy(obs))
            noise = torch.from_numpy(rng.standard_normal(tuple(mean.shape), dtype=np.float32))
            return torch.tanh(mean + log_std.exp() * noise).numpy()

    return act


def bench_act(profiles: Sequence[str], sizes: Sequence[int], window_s: float, with_torch: bool) -> list[dict[str, Any]]:
    """`act` records, numpy (and torch) windows interleaved at each profile and K."""
    records: list[dict[str, Any]] = []
    for profile in profiles:
        hidden = tuple(algo_config("sac", profile).hidden)  # type: ignore[arg-type]
        policy = Policy.from_weights(random_weights(hidden))
        torch_act = _torch_act(policy) if with_torch else None
        for k in sizes:
            obs = np.random.default_rng(k).uniform(-1, 1, (k, OBS_DIM)).astype(np.float32)
            rng_numpy, rng_torch = np.random.default_rng(1), np.random.default_rng(1)
            calls: dict[str, Callable[[], None]] = {"numpy": lambda: policy.act(obs, "explore", rng_numpy)}  # noqa: B023
            if torch_act is not None:
                calls["torch"] = lambda: torch_act(obs, rng_torch)  # noqa: B023
            for call in calls.values():  # warm-up: allocator, BLAS kernel choice
                _window_us(call, window_s / 2)
            windows: dict[str, list[float]] = {name: [] for name in calls}
            for _ in range(WINDOWS):
                for name, call in calls.items():
                    windows[name].append(_window_us(call, window_s))
            row: dict[str, Any] = {"bench": "policy", "kind": "act", "profile": profile, "hidden": list(hidden),
                                   "envs": k, "numpy_us": statistics.median(windows["numpy"]),
                                   "numpy_windows_us": windows["numpy"]}
            if "torch" in windows:
                row["torch_us"] = statistics.median(windows["torch"])
                row["torch_windows_us"] = windows["torch"]
                row["ratio_torch_vs_numpy"] = row["torch_us"] / row["numpy_us"]
            records.append(row)
    return records


def _start_seconds(code: str) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - start


def bench_startup(starts: int, with_torch: bool) -> list[dict[str, Any]]:
    """`startup` records: a process that imports an actor's modules and builds a (128, 128) policy, and
    (with torch) the same process importing torch too; the starts alternate."""
    build = ("from zenav.deploy.bench.policy import random_weights\n"
             "Policy.from_weights(random_weights((128, 128))).act(np.zeros((16, %d), np.float32), 'explore', "
             "np.random.default_rng(0))\n" % OBS_DIM)
    codes = {"numpy": _ACTOR_IMPORTS + build}
    if with_torch:
        codes["numpy+torch"] = "import torch\ntorch.set_num_threads(1)\n" + _ACTOR_IMPORTS + build
    for code in codes.values():  # warm the file cache once
        _start_seconds(code)
    seconds: dict[str, list[float]] = {name: [] for name in codes}
    for _ in range(starts):
        for name, code in codes.items():
            seconds[name].append(_start_seconds(code))
    return [{"bench": "policy", "kind": "startup", "imports": name, "seconds": statistics.median(values),
             "starts_s": values} for name, values in seconds.items()]


def _have_torch() -> bool:
    try:
        import torch  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


def run(json_out: bool = False, profiles: Sequence[str] = ("small", "paper"), sizes: Sequence[int] = SIZES,
        seconds: float = 1.65, starts: int = STARTS) -> list[dict[str, Any]]:
    """Measure, print (JSON list or a rich table) and return the records.

    `seconds` is the budget of each `act` figure (a half-window warm-up, then WINDOWS windows);
    `starts` the process starts per start-up figure (0: no start-up records)."""
    window_s = seconds / (WINDOWS + 0.5)
    from threadpoolctl import threadpool_limits  # noqa: PLC0415

    unknown = [p for p in profiles if p not in PROFILES]
    if unknown:
        raise ValueError(f"unknown profile(s) {unknown}; valid: {', '.join(PROFILES)}")
    with_torch = _have_torch()
    if with_torch:
        import torch  # noqa: PLC0415

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):  # as an actor runs: one BLAS thread
            records = bench_act(profiles, sizes, window_s, with_torch)
        if starts > 0:
            records += bench_startup(starts, with_torch)
    finally:
        if with_torch:
            torch.set_num_threads(threads)
    stamp(records)
    if json_out:
        print(json.dumps(records, indent=1))
    else:
        _print_tables(records)
    return records


def _print_tables(records: list[dict[str, Any]]) -> None:
    from rich.console import Console  # noqa: PLC0415
    from rich.table import Table  # noqa: PLC0415

    console = Console()
    table = Table(title=f"zenav bench policy: µs per explore call, one thread (median of {WINDOWS} windows)")
    for col in ("profile", "K", "numpy µs", "torch µs", "torch / numpy"):
        table.add_column(col, justify="right")
    for r in (r for r in records if r["kind"] == "act"):
        torch_us = r.get("torch_us")
        table.add_row(r["profile"], str(r["envs"]), f"{r['numpy_us']:,.0f}", "-" if torch_us is None else f"{torch_us:,.0f}",
                      "-" if torch_us is None else f"{r['ratio_torch_vs_numpy']:.2f}x")
    console.print(table)
    for r in (r for r in records if r["kind"] == "startup"):
        console.print(f"process start to a first action, imports {r['imports']}: {r['seconds']:.2f} s "
                      f"(median of {len(r['starts_s'])} starts)")


"""The SB3 peer of `zenav bench solve`, run as its own process: `python -m zenav.deploy.bench.solve_sb3 '<json>'`.

Stable-Baselines3's SAC on the single Gymnasium env `zenav/Nav-v0` with the settings the zenav
run used (hidden sizes, batch, replay capacity, warm-up, learning rate and its anneal, gamma, tau,
target entropy, and n-step returns through SB3's `NStepReplayBuffer` when `n_step` > 1), uniform replay
(SB3's SAC has no prioritized replay), one gradient update per env step (SB3's default
`train_freq=1, gradient_steps=1`), torch's default thread count, until `seconds` after `launched` (the wall clock of the parent's
launch, so start-up counts as it does for zenav). Every `snapshot_every` seconds it saves the
model (`snapshots/s<seconds>.zip`, without its replay buffer) and its counters beside it.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

TOTAL_TIMESTEPS = 10**9
"""What `learn` is given; the wall clock ends the run long before (SB3's progress counts against it)."""


def annealed_rate(lr: float, learning_starts: int, anneal_updates: int, anneal_to: float,
                  progress_remaining: float) -> float:
    """The zenav run's linear anneal by updates made (`AlgoConfig.lr_scale`) as an SB3 schedule: SB3 passes
    1 - env steps / TOTAL_TIMESTEPS, and with one update per env step after the warm-up the updates
    made are the env steps beyond `learning_starts`."""
    updates = max(0.0, (1.0 - progress_remaining) * TOTAL_TIMESTEPS - learning_starts)
    return lr * (1.0 - (1.0 - anneal_to) * min(1.0, updates / anneal_updates))


def main(spec: dict[str, Any]) -> int:
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    import zenav  # noqa: F401  (registers zenav/Nav-v0)

    out = Path(spec["out"])
    snaps = out / "snapshots"
    snaps.mkdir(parents=True, exist_ok=True)
    launched, budget, every = float(spec["launched"]), float(spec["seconds"]), float(spec["snapshot_every"])
    env = gym.make("zenav/Nav-v0", map=spec["map"], reward=spec["reward"])
    n_step = int(spec.get("n_step", 1))  # specs written before the peer took n-step returns are one-step
    replay: dict[str, Any] = {}
    if n_step > 1:
        from stable_baselines3.common.buffers import NStepReplayBuffer

        replay = {"replay_buffer_class": NStepReplayBuffer, "replay_buffer_kwargs": {"n_steps": n_step, "gamma": spec["gamma"]}}
    learning_rate: Any = spec["lr"]
    if spec.get("lr_anneal_updates"):  # a module-level partial, so SB3's save pickles it by reference
        learning_rate = functools.partial(annealed_rate, spec["lr"], int(spec["learning_starts"]),
                                          int(spec["lr_anneal_updates"]), float(spec["lr_anneal_to"]))
    model = SAC("MlpPolicy", env, learning_rate=learning_rate, buffer_size=int(spec["buffer_size"]), **replay,
                learning_starts=int(spec["learning_starts"]), batch_size=int(spec["batch_size"]), tau=spec["tau"],
                gamma=spec["gamma"], target_entropy=float(spec["target_entropy"]), seed=int(spec["seed"]),
                policy_kwargs={"net_arch": list(spec["hidden"])}, device="cpu", verbose=0)

    class Snapshots(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_at = every

        def save(self, seconds: float) -> None:
            name = f"s{int(round(seconds)):06d}"
            self.model.save(snaps / f"{name}.zip", exclude=["replay_buffer"])
            (snaps / f"{name}.json").write_text(json.dumps({
                "wall_time": time.time(), "run_seconds": seconds, "env_steps": int(self.num_timesteps),
                "updates": int(self.model._n_updates)}))

        def _on_step(self) -> bool:
            seconds = time.time() - launched
            if seconds >= self.next_at:
                self.next_at = (int(seconds // every) + 1) * every
                self.save(seconds)
            return seconds < budget

    callback = Snapshots()
    model.learn(total_timesteps=TOTAL_TIMESTEPS, callback=callback)
    callback.save(time.time() - launched)  # the final policy
    print(json.dumps({"env_steps": int(model.num_timesteps), "updates": int(model._n_updates)}))
    return 0


if __name__ == "__main__":
    sys.exit(main(json.loads(sys.argv[1])))

"""It must learn: a short fixed-seed SAC run on an easy map beats a random policy clearly.

The run is the real single-process training path (`zenav train --transport inproc`): actor,
in-process transport through the codec, replay, ratio-gated SAC updates, greedy evaluation on
the map's 64 fixed goals. A random policy reaches 7.8% of those goals (measured below).

The run uses 3-step returns (the small SAC's default, computed in the actors): with one-step
returns 6 000 env steps gave 19-36% in four seeds and about one run in three stayed at random's
level, a margin too thin for a test; with three-step returns seeds 0-7 gave 31-100% (median 92%).
"""

import dataclasses

import numpy as np
import pytest

from zenav.actors.evaluate import load_policy, run_episodes
from zenav.common.maps import load_map
from zenav.common.sim import EnvConfig, NavBatch
from zenav.deploy.runconfig import load_run_config
from zenav.deploy.roles.inproc_run import train_inproc

STEPS = 6000
BAR = 0.25
"""Greedy success the run must reach: over 3x random's 7.8%; one-step returns at this budget (19-36%) would often miss it."""


def random_success_rate(map_name: str) -> float:
    nav_map = load_map(map_name)
    cfg = EnvConfig(map=map_name)
    n = len(nav_map.goals)
    batch = NavBatch(cfg, n, nav_map)
    rng = np.random.default_rng(0)
    batch.reset(np.arange(n), rng, starts=np.tile(nav_map.start, (n, 1)), goals=nav_map.goals)
    running, reached = np.ones(n, bool), np.zeros(n, bool)
    for _ in range(cfg.max_steps):
        _, data = batch.step(rng.uniform(-1, 1, (n, 2)).astype(np.float32), rng)
        reached |= running & data["reached"]
        running &= ~(data["reached"] | data["collided"])
    return float(reached.mean())


@pytest.mark.slow
def test_small_sac_learns_to_reach_goals(tmp_path):
    baseline = random_success_rate("empty")
    assert baseline < 0.12
    nav_map = load_map("empty")
    # Up to three tries, each on a seed of its own: a learner that learns fails none of them (the lowest
    # of eight seeds measured gave 31%), and one that does not learn fails all three.
    learned_by_seed = {}
    for seed in (0, 1, 2):
        run_dir = tmp_path / f"run-{seed}"
        cfg = load_run_config(None, algo="sac", reward="dense", profile="small", map="empty", eval_map="empty",
                              steps=STEPS, seed=seed, run_dir=str(run_dir), eval_every_steps=0)
        cfg.learner = dataclasses.replace(cfg.learner, samples_per_insert=128.0)  # one update per env step
        cfg.algo_overrides["initial_alpha"] = 0.2  # a short budget: start the temperature near where it settles
        cfg.algo_overrides["n_step"] = 3  # the small SAC's default, named so the test keeps it if that changes
        result = train_inproc(cfg, progress=False)
        assert result.budget_met and result.env_steps >= STEPS and result.updates >= STEPS - 1000 - 128

        policy, _ = load_policy(run_dir / "latest.pt")
        env_cfg = dataclasses.replace(cfg.env_config(), map="empty")
        records = run_episodes(policy, env_cfg, nav_map, nav_map.start, nav_map.goals, seed=0)
        learned_by_seed[f"seed {seed}"] = learned = float(np.mean([r["outcome"] == "success" for r in records]))
        if learned >= BAR:
            break
    learned = max(learned_by_seed.values())
    assert learned >= BAR, f"greedy success per seed {learned_by_seed} vs random {baseline:.2f}"

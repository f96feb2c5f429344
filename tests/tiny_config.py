"""The tiny training settings the end-to-end tests share: small networks, short episodes, fast configs."""


def tiny_toml(max_steps: int, eval_episodes: int | None = None) -> str:
    """A [run]/[env]/[algo]/[learner] TOML that trains in seconds on two shared cores (with SAC's sequential
    update, which is bit-reproducible and starts no second process; tests/test_split.py covers the split one)."""
    episodes = f"eval_episodes = {eval_episodes}\n" if eval_episodes is not None else ""
    return f"""
[run]
envs_per_actor = 4
eval_every_steps = 0
{episodes}[env]
max_steps = {max_steps}
[algo]
hidden = [32, 32]
batch_size = 32
learning_starts = 64
bf16 = false
threads = 1
split_update = false
[learner]
checkpoint_every_s = 0
samples_per_insert_tolerance = 16
"""

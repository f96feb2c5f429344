"""One source of truth for a run's settings: TOML tables, flags, precedence and load-time checks."""

import json

import pytest

from zenav.common.config import ConfigError
from zenav.deploy.runconfig import load_run_config
from zenav.learner.config import LearnerServiceConfig


def _toml(tmp_path, text):
    path = tmp_path / "run.toml"
    path.write_text(text)
    return path


def test_env_table_reward_and_map_are_what_the_run_uses_and_records(tmp_path):
    cfg = load_run_config(_toml(tmp_path, '[env]\nreward = "sparse"\nmap = "cluttered"\n'))
    assert (cfg.reward, cfg.map) == ("sparse", "cluttered")
    assert (cfg.env_config().reward, cfg.env_config().map) == ("sparse", "cluttered")
    recorded = json.loads(json.dumps(cfg.to_dict()))
    assert (recorded["reward"], recorded["map"]) == ("sparse", "cluttered")
    assert (recorded["env"]["reward"], recorded["env"]["map"]) == ("sparse", "cluttered")


def test_the_same_setting_in_two_tables_must_agree(tmp_path):
    same = load_run_config(_toml(tmp_path, '[run]\nreward = "slam"\n[env]\nreward = "slam"\n'))
    assert same.reward == "slam"
    with pytest.raises(ConfigError, match=r"\[run\] reward = 'dense' and \[env\] reward = 'sparse' disagree"):
        load_run_config(_toml(tmp_path, '[run]\nreward = "dense"\n[env]\nreward = "sparse"\n'))
    with pytest.raises(ConfigError, match="max_env_steps"):
        load_run_config(_toml(tmp_path, "[run]\nsteps = 100\n[learner]\nmax_env_steps = 200\n"))


def test_flags_win_over_the_file_and_everything_records_the_result(tmp_path):
    cfg = load_run_config(_toml(tmp_path, '[env]\nreward = "sparse"\n[learner]\nmax_env_steps = 300\n'),
                          reward="dense", steps=120)
    assert cfg.reward == cfg.env.reward == "dense"
    assert cfg.steps == cfg.learner.max_env_steps == 120


def test_learner_budget_keys_are_the_run_budget(tmp_path):
    cfg = load_run_config(_toml(tmp_path, "[learner]\nmax_seconds = 90\n"))
    assert cfg.minutes == pytest.approx(1.5) and cfg.budget() == (None, pytest.approx(90.0))
    assert cfg.learner.max_seconds == pytest.approx(90.0)


@pytest.mark.parametrize("text, message", [
    ('[env]\nreward = "dnse"\n', "reward 'dnse'.*sparse, slam, dense"),
    ('[run]\nmap = "nowhere"\n', "map 'nowhere'.*train, sparse, cluttered, validation, empty.*procedural"),
    ('[run]\nalgo = "ppo"\n', "algo 'ppo'.*sac, td3, ddpg"),
    ('[run]\nprofile = "huge"\n', "profile 'huge'.*paper, small"),
    ("[env.slam]\nresolution = -1\n", "slam.resolution must be a positive"),
    ("[run]\nsteps = true\n", "steps: expected a number"),
    ("[algo]\nbf16 = 1\n", "bf16: expected true or false"),
    ("[learner]\nmax_updates = -1\n", "max_updates must be at least 1"),
    ("[run]\nenv = 5\n", r"\[run\] env = 5: these settings go in their own table \[env\]"),
    ("env = 5\n", "env must be a table"),
    ("[actor]\nspeed = 3\n", r"\[actor\] unknown setting"),
    ("[run]\neval_episodes = 0\n", "eval_episodes must be >= 1"),
    ("[run]\nmax_restarts = -1\n", "max_restarts must be >= 0"),
    ("[run]\nrestart_backoff_s = -0.1\n", r"restart_backoff_s must be in \[0, 60\]"),
    ("[algo]\nhidden = [64, \"x\"]\n", r"hidden\[1\]: expected int"),
])
def test_bad_settings_are_refused_at_load_time_naming_the_field(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_run_config(_toml(tmp_path, text))


def test_the_run_sets_the_supervisors_restart_policy(tmp_path):
    from zenav.deploy.roles.supervisor import RestartPolicy, Supervisor

    default = Supervisor(load_run_config(None), tmp_path / "a").policy
    assert default == RestartPolicy()  # five restarts a minute, 0.5 s to the first
    cfg = load_run_config(_toml(tmp_path, "[run]\nmax_restarts = 1\nrestart_backoff_s = 0.05\n"))
    assert (cfg.max_restarts, cfg.restart_backoff_s) == (1, 0.05)
    policy = Supervisor(cfg, tmp_path / "b").policy
    assert (policy.max_restarts, policy.backoff_s, policy.max_backoff_s) == (1, 0.05, RestartPolicy().max_backoff_s)


@pytest.mark.parametrize("native", [True, False], ids=["native-bf16", "no-bf16"])
def test_bf16_is_on_by_default_only_at_the_paper_profile_on_native_hardware(monkeypatch, native):
    from zenav.deploy import runconfig

    monkeypatch.setattr(runconfig, "bf16_is_fast", lambda device: native)
    paper = load_run_config(None, profile="paper").algo_config()
    small = load_run_config(None).algo_config()
    assert (paper.profile, small.profile) == ("paper", "small")
    assert paper.bf16 is native  # 2.3x faster updates there on an AVX512-BF16 CPU
    assert small.bf16 is False  # overhead-bound at (128, 128): bf16 was no faster
    assert load_run_config(None, algo_flags={"bf16": True}).algo_config().bf16 is True  # the flag still wins


def test_algo_and_learner_flags_land_in_their_tables(monkeypatch):
    from zenav.deploy import runconfig

    monkeypatch.setattr(runconfig, "usable_cores", lambda: 1)  # no split update added (tests/test_split.py)
    cfg = load_run_config(None, threads=2, algo_flags={"bf16": False, "batch_size": 64},
                          learner_flags={"weights_every": 7})
    assert cfg.algo_overrides == {"threads": 2, "bf16": False, "batch_size": 64, "compile": True}  # + the default
    assert cfg.algo_config().bf16 is False and cfg.algo_config().threads == 2
    assert cfg.learner.weights_every == 7
    with pytest.raises(ConfigError, match="max_updates must be at least 1"):
        load_run_config(None, learner_flags={"max_updates": 0})


def test_procedural_maps_are_accepted_and_unknown_families_named(tmp_path) -> None:
    from zenav.deploy.runconfig import load_run_config

    assert load_run_config(None, map="procedural:rooms").env_config().map == "procedural:rooms"
    with pytest.raises(ConfigError, match="unknown procedural family 'caves'"):
        load_run_config(None, map="procedural:caves")


def test_the_fast_sac_default_is_one_update_per_two_env_steps_and_what_is_given_wins():
    cfg = load_run_config(None)  # `zenav train` with nothing given: SAC, small profile
    algo = cfg.algo_config()
    assert cfg.learner.samples_per_insert == 0.5 * algo.batch_size == 64.0
    assert algo.buffer_size == 300_000 and algo.prioritized and algo.actor_lr == 1e-3 and algo.n_step == 3
    given = load_run_config(None, algo_flags={"buffer_size": 50_000}, learner_flags={"samples_per_insert": 32.0})
    assert given.learner.samples_per_insert == 32.0 and given.algo_config().buffer_size == 50_000
    assert load_run_config(None, algo="td3").algo_config().buffer_size == 100_000  # the small profile's own
    assert load_run_config(None, algo="td3").learner.samples_per_insert is None  # TD3: one update per env step
    table1 = load_run_config(None, table1=True)  # `zenav experiment`: Table 1's SAC at the small profile
    assert table1.learner.samples_per_insert is None and table1.algo_config().actor_lr == 3e-4
    assert table1.algo_config().n_step == 1  # the grid compares one-step targets, as the paper
    assert table1.algo_config().buffer_size == 100_000  # and the profile's own replay capacity, as its runs had
    assert load_run_config(None, profile="paper").algo_config().buffer_size == 10**6
    assert load_run_config(None, profile="paper", table1=True).algo_config().buffer_size == 10**6
    given_table1 = load_run_config(None, table1=True, algo_flags={"buffer_size": 200_000})
    assert given_table1.algo_config().buffer_size == 200_000  # what the config names wins over the pin


def test_table1_undoes_every_field_of_the_fast_sac_table_and_one_it_gains_later(monkeypatch):
    """`zenav experiment` (table1) must run each algorithm at each profile as it would be with no fast-SAC
    table at all, so the grid keeps its committed results whatever `zenav train`'s default becomes."""
    import zenav.learner.config as learner_config

    for profile in learner_config.PROFILES:
        for algo in learner_config.ALGOS:
            pinned = load_run_config(None, algo=algo, profile=profile, table1=True).algo_config()
            monkeypatch.setattr(learner_config, "_PER_PROFILE_ALGO", {})
            without = load_run_config(None, algo=algo, profile=profile, table1=True).algo_config()
            monkeypatch.undo()
            assert pinned == without, (algo, profile)
    fast = learner_config._PER_PROFILE_ALGO[("small", "sac")]
    monkeypatch.setitem(learner_config._PER_PROFILE_ALGO, ("small", "sac"), {**fast, "batch_size": 512, "learning_starts": 9})
    assert (load_run_config(None).algo_config().batch_size, load_run_config(None).algo_config().learning_starts) == (512, 9)
    table1 = load_run_config(None, table1=True).algo_config()
    assert (table1.batch_size, table1.learning_starts, table1.actor_lr, table1.buffer_size) == (128, 1000, 3e-4, 100_000)
    with pytest.raises(ConfigError, match="unknown algo 'ppo'"):
        learner_config.table1_settings("ppo", "small")


def test_the_fast_sac_broadcasts_weights_every_10_updates_everything_else_every_50(tmp_path):
    assert load_run_config(None).learner.weights_every == 10  # `zenav train` with nothing given
    assert load_run_config(None, learner_flags={"weights_every": 50}).learner.weights_every == 50  # given: it wins
    (tmp_path / "c.toml").write_text("[learner]\nweights_every = 25\n")
    assert load_run_config(tmp_path / "c.toml").learner.weights_every == 25
    assert load_run_config(None, algo="td3").learner.weights_every == 50
    assert load_run_config(None, profile="paper").learner.weights_every == 50  # 2 MB a broadcast
    assert load_run_config(None, table1=True).learner.weights_every == 50  # `zenav experiment`'s grid, as before
    # a learner built without a run config (the library's API) broadcasts every 50; 0 is refused
    assert LearnerServiceConfig().weights_every is None and LearnerServiceConfig().publish_every == 50
    assert LearnerServiceConfig(weights_every=3).publish_every == 3
    with pytest.raises(ConfigError, match="weights_every must be at least 1"):
        LearnerServiceConfig(weights_every=0)


def test_every_shipped_config_loads_and_the_worlds_config_is_the_experiments(tmp_path):
    """configs/*.toml are what the README tells users to pass; configs/worlds.toml must stay the settings
    of the experiment whose results it cites (docs/results/world/mix-stable.toml, with its training
    world and budget)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    shipped = sorted((root / "configs").glob("*.toml"))
    assert {p.name for p in shipped} >= {"paper.toml", "quick.toml", "worlds.toml"}
    for path in shipped:
        cfg = load_run_config(path, run_dir=str(tmp_path / path.stem))
        assert cfg.eval_map == "validation", f"{path.name}: the learning curve must not use a test map"
    worlds = load_run_config(root / "configs" / "worlds.toml", run_dir=str(tmp_path / "w"))
    experiment = load_run_config(root / "docs" / "results" / "world" / "mix-stable.toml", run_dir=str(tmp_path / "w"),
                                 profile="small", algo="sac", reward="dense", steps=160_000, table1=True,  # as `zenav experiment` loads it
                                 map="procedural:scattered+scattered+rooms+rooms+aisles+narrow")
    assert worlds.map == experiment.map and worlds.budget() == experiment.budget()
    # the same learning settings: the file pins the sequential, eager update that `zenav experiment` runs
    # (`zenav train` would otherwise split it where there are two cores and compile it)
    assert worlds.algo_config() == experiment.algo_config()
    assert worlds.learner == experiment.learner and worlds.env == experiment.env
    assert worlds.algo_config().critic_layer_norm and worlds.algo_config().buffer_size == 300_000


def test_the_fast_sac_trains_in_the_train_rooms_and_stubs_mix_unless_a_map_is_named(tmp_path):
    from zenav.deploy.runconfig import FAST_SAC_MAP

    assert FAST_SAC_MAP == "procedural:train+train+train+rooms+stubs"
    cfg = load_run_config(None)  # `zenav train` with nothing given
    assert cfg.map == cfg.env.map == FAST_SAC_MAP and cfg.eval_map == "validation"
    assert load_run_config(None, map="train").map == "train"  # --map train: the paper's world
    (tmp_path / "m.toml").write_text('[run]\nmap = "train"\n')
    assert load_run_config(tmp_path / "m.toml").map == "train"
    (tmp_path / "e.toml").write_text('[env]\nmap = "sparse"\n')
    assert load_run_config(tmp_path / "e.toml").map == "sparse"
    assert load_run_config(None, algo="td3").map == "train"
    assert load_run_config(None, profile="paper").map == "train"
    assert load_run_config(None, table1=True).map == "train"  # `zenav experiment`'s grid, as before


def test_the_fast_sac_compiles_its_update_graphs_on_the_cpu_and_what_is_given_wins(tmp_path):
    assert load_run_config(None).algo_config().compile  # `zenav train` with nothing given
    assert not load_run_config(None, algo_flags={"compile": False}).algo_config().compile  # --no-compile
    (tmp_path / "c.toml").write_text("[algo]\ncompile = false\n")
    assert not load_run_config(tmp_path / "c.toml").algo_config().compile
    assert not load_run_config(None, algo_flags={"parallel_update": True}).algo_config().compile  # refused together
    assert not load_run_config(None, algo="td3").algo_config().compile
    assert not load_run_config(None, profile="paper").algo_config().compile
    assert not load_run_config(None, table1=True).algo_config().compile  # `zenav experiment`'s grid, as before

"""Moving obstacles (common/movers.py): motion, bounces, seeding, collisions with the robot, the
lidar and SLAM seeing them, dynamic map variants, and a clean Gymnasium check with everything on."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from zenav.common.lidar import Capsules, nearest_obstacle
from zenav.common.maps import MapError, load_map
from zenav.common.sim import EnvConfig, NavBatch

STAND = np.array([[-1.0, 0.0]], np.float32)  # v = 0, w = 0


def _batch(k: int = 1, **kw) -> NavBatch:
    base = dict(map="empty", reward="sparse", slam_enabled=False, range_noise_std=0.0, movers=1, mover_turn_rate=0.0)
    return NavBatch(EnvConfig(**{**base, **kw}), k)


def _reset(batch: NavBatch, seed: int = 0, start=(1.0, 1.0, 0.0), goal=(5.0, 5.0)) -> np.random.Generator:
    rng = np.random.default_rng(seed)
    k = batch.num_envs
    batch.reset(np.arange(k), rng, starts=np.tile(start, (k, 1)), goals=np.tile(goal, (k, 1)))
    return rng


def _put(batch: NavBatch, xy, vel) -> None:
    batch.movers.pos[0, 0] = xy
    batch.movers.vel[0, 0] = vel
    batch.movers.speed[0, 0] = float(np.hypot(*vel))


def test_a_mover_without_turns_moves_in_a_straight_line_at_constant_velocity():
    batch = _batch()
    rng = _reset(batch)
    _put(batch, (2.0, 4.5), (0.3, 0.1))
    for _ in range(20):
        batch.step(STAND, rng)
    np.testing.assert_allclose(batch.movers.pos[0, 0], [2.0 + 0.3 * 2.0, 4.5 + 0.1 * 2.0], atol=1e-9)
    np.testing.assert_allclose(batch.movers.vel[0, 0], [0.3, 0.1])


def test_a_mover_bounces_off_a_wall_and_keeps_its_speed():
    batch = _batch()
    rng = _reset(batch)
    _put(batch, (5.0, 4.5), (0.5, 0.0))  # towards the wall at x = 6
    xs = []
    for _ in range(30):
        batch.step(STAND, rng)
        xs.append(batch.movers.pos[0, 0, 0])
    xs = np.array(xs)
    assert xs.max() <= 6.0 - 0.25 + 1e-9  # never inside the wall
    assert xs.max() > 5.7  # it did reach it
    np.testing.assert_allclose(batch.movers.vel[0, 0], [-0.5, 0.0], atol=1e-12)  # mirrored
    assert xs[-1] < xs.max() - 0.5  # and went back
    # an oblique hit mirrors only the normal component
    _put(batch, (5.5, 4.0), (0.4, 0.3))
    for _ in range(10):
        batch.step(STAND, rng)
    np.testing.assert_allclose(batch.movers.vel[0, 0], [-0.4, 0.3], atol=1e-12)


def test_movers_bounce_off_each_other():
    batch = _batch(movers=2)
    rng = _reset(batch)
    batch.movers.pos[0] = [(2.0, 4.5), (4.0, 4.5)]
    batch.movers.vel[0] = [(0.5, 0.0), (-0.5, 0.0)]
    gaps = []
    for _ in range(30):
        batch.step(STAND, rng)
        gaps.append(np.hypot(*(batch.movers.pos[0, 0] - batch.movers.pos[0, 1])))
    assert min(gaps) >= 2 * 0.25 - 1e-9
    np.testing.assert_allclose(batch.movers.vel[0], [(-0.5, 0.0), (0.5, 0.0)], atol=1e-12)


def _trajectory(seed: int, motion: str) -> np.ndarray:
    batch = NavBatch(EnvConfig(map="cluttered-dynamic", reward="dense", mover_motion=motion), 3)
    rng = np.random.default_rng(seed)
    batch.reset(np.arange(3), rng)
    out = [batch.movers.pos.copy()]
    for _ in range(60):
        batch.step(np.tile(STAND, (3, 1)), rng)
        out.append(batch.movers.pos.copy())
    return np.stack(out)


def test_movers_are_a_function_of_the_seed():
    a, b, c = _trajectory(5, "turns"), _trajectory(5, "turns"), _trajectory(6, "turns")
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])
    assert not np.allclose(a[0, 0], a[-1, 0])  # they do move


def test_cluttered_dynamic_has_four_walking_movers_that_stay_in_free_space():
    nav_map = load_map("cluttered-dynamic")
    assert nav_map.movers["count"] == 4 and nav_map.movers["speed"] == (0.2, 0.5)
    assert nav_map.goals is not None and len(nav_map.goals) == 64  # the static map's protocol
    for motion in ("turns", "waypoints"):
        traj = _trajectory(1, motion)  # (T, K, M, 2)
        batch = NavBatch(EnvConfig(map="cluttered"), 1)
        flat = traj.reshape(1, -1, 2)
        dist, _ = nearest_obstacle(flat, batch.segments, batch.circles)
        assert dist.min() > 0.25 - 0.02, motion  # discs never sink into walls or obstacles
        step = np.hypot(*np.diff(traj, axis=0).transpose(3, 0, 1, 2))
        assert step.max() <= 0.5 * 0.1 + 0.05, motion  # walking pace (plus a bounce's push-out)


def test_a_mover_walking_into_a_parked_robot_is_a_collision():
    batch = _batch()
    rng = _reset(batch, start=(3.0, 1.0, 0.0), goal=(3.0, 5.0))
    _put(batch, (1.5, 1.0), (0.5, 0.0))  # 1.5 m away, gap to touch: 1.5 - 0.25 - 0.25 = 1.0 m, i.e. 2 s
    collided_at = None
    for t in range(1, 40):
        _, data = batch.step(STAND, rng)
        if data["collided"][0]:
            collided_at = t
            break
    assert collided_at == 21  # first step with a gap below 1.0 m travelled: 21 x 0.05 m = 1.05 m
    np.testing.assert_allclose(batch.pose[0], [3.0, 1.0, 0.0])  # the robot never moved


def test_the_lidar_sees_a_mover_at_a_known_place_and_slam_records_it():
    batch = _batch(slam_enabled=True, reward="dense", mover_speed=(0.0, 0.0))
    rng = _reset(batch, start=(1.0, 1.5, 0.0), goal=(5.0, 5.0))
    _put(batch, (3.0, 1.5), (0.0, 0.0))
    for _ in range(3):  # a few scans of the standing mover (the first scan at reset saw it elsewhere)
        batch.step(STAND, rng)
    middle = batch.cfg.num_beams // 2  # the beam along the heading
    assert batch.ranges[0, middle] == pytest.approx(3.0 - 1.0 - 0.25, abs=1e-5)
    assert batch._hit[0, middle]
    grid = batch.grids.grid(0)
    res = batch.cfg.slam.resolution
    row, col = int(1.5 / res), int((3.0 - 0.25 - 1e-3) / res)
    assert grid[row, col] > batch.cfg.slam.known_threshold  # the mover's front is mapped as occupied


def test_map_movers_section_is_read_and_checked(tmp_path):
    good = tmp_path / "m.yaml"
    good.write_text("zenav_map: 1\nbounds: [0, 0, 6, 6]\nmovers: {count: 2, speed: [0.1, 0.3], motion: waypoints}\n")
    nav_map = load_map(good)
    assert nav_map.movers == {"count": 2, "speed": (0.1, 0.3), "motion": "waypoints"}
    batch = NavBatch(EnvConfig(map=str(good), reward="sparse", slam_enabled=False, movers=7, mover_radius=0.2), 2)
    assert batch.mover_spec.count == 2 and batch.mover_spec.radius == 0.2  # the map wins where it speaks
    bad = tmp_path / "bad.yaml"
    bad.write_text("zenav_map: 1\nbounds: [0, 0, 6, 6]\nmovers: {count: 2, pace: 3}\n")
    with pytest.raises(MapError, match="pace"):
        load_map(bad)
    with pytest.raises(ValueError, match="mover_motion"):
        NavBatch(EnvConfig(map="empty", mover_motion="drift"), 1)


def test_check_env_is_clean_with_dynamics_faults_and_movers_on():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("zenav/Nav-v0", map="cluttered-dynamic", reward="dense", accel_limits=True, dropout_rate=0.1,
                   dropout_value="nan", lidar_angle_offset_deg=2.0, odometry_noise=0.02, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=3)
    for _ in range(50):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        if term or trunc:
            env.reset()
    frame = env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
    vec = gym.make_vec("zenav/Nav-v0", num_envs=4, vectorization_mode="vector_entry_point", map="sparse-dynamic",
                       accel_limits=True)
    vec.reset(seed=0)
    vec.step(vec.action_space.sample())
    vec.close()


@pytest.mark.parametrize("fov", [180.0, 270.0, 360.0])
def test_the_fan_caster_agrees_with_the_brute_force_one(fov):
    from zenav.common.lidar import cast_fan_discs, cast_rays_discs

    rng = np.random.default_rng(int(fov))
    k, m, b = 128, 5, 63
    beams = np.linspace(-np.radians(fov) / 2, np.radians(fov) / 2, b)
    origins, headings = rng.uniform(0, 10, (k, 2)), rng.uniform(-np.pi, np.pi, k)
    discs = np.concatenate([rng.uniform(0, 10, (k, m, 2)), rng.uniform(0.1, 0.6, (k, m, 1))], axis=2)
    brute = cast_rays_discs(origins, headings[:, None] + beams[None], discs)
    brute = np.where(brute <= 5.0, brute, np.inf)
    fan = cast_fan_discs(origins, headings, beams, discs, 5.0)
    fan = np.where(fan <= 5.0, fan, np.inf)
    assert np.isfinite(brute).sum() > 300  # plenty of hits to compare
    np.testing.assert_array_equal(np.isfinite(fan), np.isfinite(brute))
    np.testing.assert_allclose(fan[np.isfinite(fan)], brute[np.isfinite(brute)], atol=1e-4)


def test_a_moving_mover_smears_across_the_slam_grid():
    from zenav.common.lidar import distance_to_obstacles

    def ghosts(speed: float) -> int:
        """Distinct cells mapped occupied while neither static geometry nor under the mover then."""
        batch = _batch(slam_enabled=True, reward="dense", mover_speed=(speed, speed))
        rng = _reset(batch, start=(1.0, 1.5, 0.0), goal=(5.0, 5.0))
        _put(batch, (5.0, 1.5), (-speed, 0.0))  # walking towards the robot: its own disc hides where it was
        batch.grids.reset(np.array([0]))  # space not mapped yet (over well-known free space a few hits do not flip a cell)
        res, thr = batch.cfg.slam.resolution, batch.cfg.slam.known_threshold
        seen: set[tuple[int, int]] = set()
        for _ in range(40):
            batch.step(STAND, rng)
            rows, cols = np.nonzero(batch.grids.grid(0) > thr)
            centres = np.column_stack([(cols + 0.5) * res, (rows + 0.5) * res])
            off_walls = distance_to_obstacles(centres, batch.segments, batch.circles) > 0.15
            off_mover = np.hypot(*(centres - batch.movers.pos[0, 0]).T) > 0.25 + 0.05
            seen |= set(zip(rows[off_walls & off_mover].tolist(), cols[off_walls & off_mover].tolist()))
        return len(seen)

    assert ghosts(0.0) == 0  # a still mover is mapped where it is, and nowhere else
    assert ghosts(0.5) >= 3  # a moving one leaves occupied cells behind, kept until a scan sees through them


def test_the_capsule_query_agrees_with_nearest_obstacle_inside_outside_and_on_the_geometry():
    segments = np.array([[0.0, 0.0, 4.0, 0.0], [4.0, 0.0, 4.0, 3.0]])
    circles = np.array([[1.0, 2.0, 0.5], [3.0, 5.0, 0.2]])
    caps = Capsules(segments, circles)
    # by hand: above the first wall, inside the first disc, right of the corner, on a wall
    dist, normal = caps.nearest(np.array([[2.0, 0.3], [1.1, 2.0], [5.0, -1.0], [2.0, 0.0]]))
    np.testing.assert_allclose(dist, [0.3, 0.0, np.sqrt(2.0), 0.0], atol=1e-12)
    np.testing.assert_allclose(normal[:3], [[0.0, 1.0], [1.0, 0.0], [np.sqrt(0.5), -np.sqrt(0.5)]], atol=1e-12)
    np.testing.assert_allclose(normal[3], [1.0, 0.0])  # on the centre line: the documented arbitrary normal
    points = np.random.default_rng(3).uniform(-2.0, 6.0, (500, 2))
    ref_dist, ref_normal = nearest_obstacle(points[None], segments, circles)
    dist, normal = caps.nearest(points)
    np.testing.assert_allclose(dist, ref_dist[0], atol=1e-12)
    np.testing.assert_allclose(normal, ref_normal[0], atol=1e-9)

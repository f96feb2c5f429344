"""Both map formats, sampling with clearance, and clear errors for bad map files."""

import textwrap

import cv2
import numpy as np
import pytest

from zenav.common.lidar import cast_rays
from zenav.common.maps import MapError, load_map


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("name", ["train", "sparse", "cluttered", "empty", "validation", "rooms"])
def test_builtin_maps_load_with_eval_protocol(name):
    m = load_map(name)
    assert m.segments.shape[1] == 4 and len(m.segments) >= 4
    assert m.start is not None and m.goals is not None and len(m.goals) == 64
    assert m.is_clear(np.array([m.start[0]]), np.array([m.start[1]]), 0.45)[0]
    assert m.is_clear(m.goals[:, 0], m.goals[:, 1], 0.3).all()


def test_native_map_geometry(tmp_path):
    path = write(tmp_path, "room.yaml", """
        zenav_map: 1
        bounds: [0, 0, 4, 2]
        rectangles: [{center: [3, 1], size: [0.4, 0.4]}]
        circles: [{center: [1, 1.5], radius: 0.2}]
    """)
    m = load_map(path)
    assert len(m.segments) == 4 + 4 and len(m.circles) == 1
    # a beam along y = 1 from x = 0.5 meets the rectangle's left face at x = 2.8
    ranges, _ = cast_rays(np.array([[0.5, 1.0]]), np.array([[0.0]]), m.segments, m.circles, 10.0)
    assert ranges[0, 0] == pytest.approx(2.3, abs=1e-5)
    # the rectangle's inside is not free, the open floor is
    assert not m.is_clear(np.array([3.0]), np.array([1.0]), 0.0)[0]
    assert m.is_clear(np.array([1.0]), np.array([0.6]), 0.3)[0]
    pts = m.sample_free(np.random.default_rng(0), 200, 0.3)
    assert m.is_clear(pts[:, 0], pts[:, 1], 0.25).all()


def ros_map(tmp_path, **overrides):
    img = np.full((60, 80), 254, np.uint8)  # free
    img[0, :] = img[-1, :] = 0  # occupied outer rows/cols
    img[:, 0] = img[:, -1] = 0
    img[20:40, 50:60] = 0  # a 1 x 0.5 m block (0.05 m pixels)
    cv2.imwrite(str(tmp_path / "map.pgm"), img)
    meta = dict(image="map.pgm", resolution=0.05, origin=[-1.0, -1.0, 0.0], negate=0, occupied_thresh=0.65, free_thresh=0.196)
    meta.update(overrides)
    lines = "\n".join(f"{k}: {v}" for k, v in meta.items())
    return write(tmp_path, "map.yaml", lines)


def test_ros_map_server_format(tmp_path):
    m = load_map(ros_map(tmp_path))
    assert m.bounds == pytest.approx((-1.0, -1.0, 3.0, 2.0))
    # the block spans image rows 20-39 (y from the top) and cols 50-59: world x in [1.5, 2.0)
    # a beam along the block's middle row from x = 0 stops at its left face (contour through pixel centres)
    y_mid = -1.0 + (60 - 30) * 0.05
    ranges, hit = cast_rays(np.array([[0.0, y_mid]]), np.array([[0.0]]), m.segments, m.circles, 5.0)
    assert hit[0, 0] and ranges[0, 0] == pytest.approx(1.5 + 0.025, abs=0.03)
    assert not m.is_clear(np.array([1.75]), np.array([y_mid]), 0.0)[0]
    assert m.is_clear(np.array([0.0]), np.array([0.5]), 0.3)[0]


def test_ros_map_negate(tmp_path):
    m = load_map(ros_map(tmp_path, negate=1))  # now the light pixels are occupied: almost no free space
    assert m.free_mask.sum() < 0.2 * m.free_mask.size


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(free_thresh=0.7, occupied_thresh=0.65), "free_thresh < occupied_thresh"),
        (dict(occupied_thresh=1.5), "occupied_thresh <= 1"),
        (dict(image="missing.pgm"), "not found"),
        (dict(resolution=0), "resolution must be positive"),
    ],
)
def test_bad_ros_maps(tmp_path, overrides, message):
    with pytest.raises(MapError, match=message) as err:
        load_map(ros_map(tmp_path, **overrides))
    assert "map.yaml" in str(err.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ("bounds: [0, 0, 4]\n", "bounds must be a list of 4"),
        ("bounds: [0, 0, -1, 4]\n", "xmax > xmin"),
        ("bounds: [0, 0, 4, 4]\nwals: []\n", "unknown key"),
        ("bounds: [0, 0, 4, 4]\ncircles: [{center: [1, 1], radius: -1}]\n", "radius must be positive"),
        ("bounds: [0, 0, 4, 4\n", "not valid YAML"),
        ("- just a list\n", "mapping"),
        ("name: nothing\n", "needs 'bounds"),
    ],
)
def test_bad_native_maps(tmp_path, text, message):
    path = write(tmp_path, "bad.yaml", text)
    with pytest.raises(MapError, match=message) as err:
        load_map(path)
    assert "bad.yaml" in str(err.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "nope.yaml")
    with pytest.raises(MapError, match="not a built-in map"):
        load_map("warehouse")


def test_map_without_free_space_is_rejected(tmp_path):
    from zenav.common.env import NavEnv

    path = write(tmp_path, "full.yaml", "bounds: [0, 0, 1, 1]\nrectangles: [{center: [0.5, 0.5], size: [0.9, 0.9]}]\n")
    with pytest.raises(MapError, match="no free space") as err:
        NavEnv(map=str(path))
    assert "full.yaml" in str(err.value)


def test_validation_map_ships_a_start_and_64_goals_over_the_whole_reachable_map():
    from zenav.deploy.runconfig import RunConfig

    nav_map = load_map("validation")
    assert nav_map.start is not None and len(nav_map.goals) == 64
    reachable = nav_map.reachable_from(nav_map.start[:2], 0.35)
    rows, cols = nav_map.world_to_cell(nav_map.goals[:, 0], nav_map.goals[:, 1])
    assert reachable[rows, cols].all()
    # coverage: goals in every quadrant of the 10 x 10 m map, and some far from the start
    quadrant = (nav_map.goals[:, 0] >= 5).astype(int) * 2 + (nav_map.goals[:, 1] >= 5)
    assert np.bincount(quadrant, minlength=4).min() >= 8
    assert np.hypot(*(nav_map.goals - nav_map.start[:2]).T).max() > 9.0
    assert RunConfig().eval_map == "validation"

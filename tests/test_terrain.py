"""Terrain generation (section 3.1, 2.4) and LIDAR casting (sections 3.2, 4.3.4)."""

import numpy as np
import pytest

from envs import constants as C
from envs.quadruped_walker import QuadrupedWalker, lidar_angles
from envs.terrain import cast_rays, generate_terrain, obstacle_centres


def _terrain(seed: int, kind: str = "rough", obstacles=None):
    return generate_terrain(np.random.default_rng(seed), kind, obstacles)


def test_course_length_and_flat_start_pad():
    terrain = _terrain(0)
    length = terrain.surface[-1, 0] - terrain.surface[0, 0]
    assert length == pytest.approx(93.33, abs=0.01)
    pad = terrain.surface[terrain.surface[:, 0] <= C.TERRAIN_STARTPAD * C.TERRAIN_STEP]
    assert np.all(pad[:, 1] == C.TERRAIN_HEIGHT)


@pytest.mark.parametrize("seed", range(20))
def test_exactly_four_evenly_spaced_obstacles_of_bounded_size(seed):
    terrain = _terrain(seed)
    assert len(terrain.obstacles) == C.NUM_OBSTACLES
    centres = np.array([o.x + o.width / 2 for o in terrain.obstacles]) / C.TERRAIN_STEP
    np.testing.assert_allclose(centres, obstacle_centres(), atol=0.51)
    for obstacle in terrain.obstacles:
        if obstacle.kind == "pit":
            assert C.PIT_WIDTH_RANGE[0] <= obstacle.width <= C.PIT_WIDTH_RANGE[1]
            floor = terrain.ground_height(obstacle.x + obstacle.width / 2)
            assert floor == pytest.approx(obstacle.ground_y - C.PIT_DEPTH)
        else:
            assert obstacle.kind == "stump"
            assert C.STUMP_SIZE_RANGE[0] <= obstacle.width <= C.STUMP_SIZE_RANGE[1]
            assert obstacle.height == obstacle.width


def test_both_obstacle_kinds_occur():
    kinds = {o.kind for seed in range(10) for o in _terrain(seed).obstacles}
    assert kinds == {"pit", "stump"}


def test_rough_is_perturbed_and_flat_is_level():
    rough, flat = _terrain(3, "rough"), _terrain(3, "flat")
    assert np.ptp(rough.surface[:, 1]) > 0.5  # pits included
    ground = flat.surface[:, 1]
    level = ground[ground > C.TERRAIN_HEIGHT - C.PIT_DEPTH / 2]
    assert np.all(level == C.TERRAIN_HEIGHT)
    # The same seed places the same obstacles on both kinds of ground.
    assert [(o.kind, o.x, o.width) for o in rough.obstacles] == [
        (o.kind, o.x, o.width) for o in flat.obstacles
    ]


def test_obstacles_can_be_pinned():
    terrain = _terrain(0, obstacles=["pit", "stump", "none", "random"])
    assert [o.kind for o in terrain.obstacles][:2] == ["pit", "stump"]
    assert len(terrain.obstacles) == 3
    assert _terrain(0, obstacles=[]).obstacles == ()


def test_near_obstacle_covers_each_obstacle_and_its_margin_only():
    terrain = _terrain(0)
    for o in terrain.obstacles:
        for x in (o.x - 1.0, o.x + o.width / 2, o.x + o.width + 1.0):
            assert terrain.near_obstacle(x, margin=1.0)
        assert not terrain.near_obstacle(o.x - 1.1, margin=1.0)
        assert not terrain.near_obstacle(o.x + o.width + 1.1, margin=1.0)
    assert not terrain.near_obstacle(C.START_X, margin=1.5)  # the start pad is clear


def test_a_downward_ray_measures_the_height_above_flat_ground():
    terrain = _terrain(0, "flat", obstacles=[])
    origins = np.array([[10.0, C.TERRAIN_HEIGHT + 2.0], [10.0, C.TERRAIN_HEIGHT + 9.0]])
    down = np.array([[0.0, -1.0], [0.0, -1.0]])
    np.testing.assert_allclose(cast_rays(terrain, origins, down, C.LIDAR_RANGE), [2.0, C.LIDAR_RANGE])


def test_rays_see_a_stump_before_the_ground_behind_it():
    terrain = _terrain(0, "flat", obstacles=["stump", "none", "none", "none"])
    stump = terrain.obstacles[0]
    origin = np.array([[stump.x - 1.0, stump.ground_y + stump.height / 2]])
    ahead = np.array([[1.0, 0.0]])
    assert cast_rays(terrain, origin, ahead, C.LIDAR_RANGE)[0] == pytest.approx(1.0)


def test_vertical_ray_parallel_to_a_pit_wall_is_handled():
    terrain = _terrain(0, "flat", obstacles=["pit", "none", "none", "none"])
    pit = terrain.obstacles[0]
    origin = np.array([[pit.x + pit.width / 2, pit.ground_y + 1.0]])
    distance = cast_rays(terrain, origin, np.array([[0.0, -1.0]]), C.LIDAR_RANGE)[0]
    assert distance == pytest.approx(1.0 + C.PIT_DEPTH)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rays_agree_with_pymunk_segment_queries_along_the_course(seed):
    """cast_rays tests only the segments in the rays' x-extent; pymunk, an independent
    implementation, tests every segment."""
    import pymunk

    terrain = _terrain(seed)
    space = pymunk.Space()
    space.add(
        *(pymunk.Segment(space.static_body, (x1, y1), (x2, y2), 0.0) for x1, y1, x2, y2 in terrain.segments)
    )
    rng = np.random.default_rng(seed)
    x = rng.uniform(1.0, terrain.surface[-1, 0] - 1.0, 400)
    origins = np.stack([x, terrain.ground_height(x) + rng.uniform(0.2, 3.0, 400)], axis=1)
    angles = rng.uniform(-np.pi, np.pi, 400)
    directions = np.stack([np.sin(angles), -np.cos(angles)], axis=1)
    distances = np.concatenate(
        [
            cast_rays(terrain, o, d, C.LIDAR_RANGE)
            for o, d in zip(np.split(origins, 20), np.split(directions, 20))
        ]
    )
    expected = []
    for origin, direction in zip(origins, directions):
        hit = space.segment_query_first(
            tuple(origin), tuple(origin + C.LIDAR_RANGE * direction), 0.0, pymunk.ShapeFilter()
        )
        expected.append(C.LIDAR_RANGE if hit is None else hit.alpha * C.LIDAR_RANGE)
    assert (np.array(expected) < C.LIDAR_RANGE).mean() > 0.3  # rays in every direction: about 40 % hit
    np.testing.assert_allclose(distances, expected, atol=1e-6)


def test_lidar_presets_match_section_4_3_4():
    old, new = np.degrees(lidar_angles("old")), np.degrees(lidar_angles("new"))
    assert (old[0], old[9], old[10], old[19]) == pytest.approx((0, 58, -20, 58))
    assert (new[0], new[9], new[10], new[19]) == pytest.approx((-20, 50, -45, 34))


def test_lidar_observation_sees_the_ground_below_the_standing_robot():
    env = QuadrupedWalker(lidar="old", terrain="flat")
    env.reset(seed=0, options={"obstacles": []})
    origins, directions, distances = env.lidar_rays()
    assert np.all(distances < C.LIDAR_RANGE)  # every ray of the old preset reaches the ground
    hits = origins + directions * distances[:, None]
    np.testing.assert_allclose(hits[:, 1], C.TERRAIN_HEIGHT, atol=1e-9)
    straight_down = distances[0]  # front sensor, 0 degrees
    assert straight_down == pytest.approx(origins[0, 1] - C.TERRAIN_HEIGHT)

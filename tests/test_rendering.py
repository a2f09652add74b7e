"""rgb_array rendering: the scene's elements are drawn with their colours."""

import numpy as np
import pytest

from envs import rendering
from envs.quadruped_walker import QuadrupedWalker


def _pixels_of(frame: np.ndarray, colour) -> int:
    return int(np.all(frame == np.array(colour, dtype=np.uint8), axis=-1).sum())


def test_frame_shows_sky_ground_robot_rays_and_obstacles():
    env = QuadrupedWalker(render_mode="rgb_array", lidar="new")
    env.reset(seed=0, options={"obstacles": ["stump"]})
    right_legs_forward = np.array([0, 0, 0.8, 0, 0, 0, 0.8, 0], dtype=np.float32)
    for _ in range(3):  # swing the right legs out from behind the left ones
        env.step(right_legs_forward)
    frame = env.render()
    assert frame.shape == (rendering.VIEWPORT_H, rendering.VIEWPORT_W, 3) and frame.dtype == np.uint8
    for colour in (
        rendering.SKY,
        rendering.GROUND,
        rendering.BODY,
        rendering.LIDAR,
        rendering.LEFT_LEG,
        rendering.RIGHT_LEG,
        *rendering.MARKER_GREENS,
    ):
        assert _pixels_of(frame, colour) > 20, colour
    assert _pixels_of(frame, rendering.FLAG) > 20  # the start flag is in view at the start


def test_render_without_render_mode_warns_and_returns_none():
    env = QuadrupedWalker()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_frames_follow_the_robot():
    env = QuadrupedWalker(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    env.body.position = (env.body.position.x + 30.0, env.body.position.y)
    assert not np.array_equal(first, env.render())

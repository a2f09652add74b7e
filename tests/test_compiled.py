"""The compiled loops (envs/pd_loop.c, envs/lidar.c) against the Python ones of envs/robot.py
and envs/terrain.py: the same episodes and rays bit for bit, the default where they build,
the Python loops where they do not."""

import logging
import shlex
import shutil
import struct
import sys
import threading

import numpy as np
import pytest

from envs import compiled, robot, terrain
from envs import constants as C
from envs.config import EnvConfig
from envs.open_loop import SinusoidalGait
from envs.quadruped_walker import QuadrupedWalker

STEPS = 400
SHORT_EPISODE = 150  # max_episode_steps: every run has resets, falls or not
# Where a C compiler is found, the compiled loop must build: these tests fail if it does not.
needs_compiler = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler: the Python loop runs")


def _assert_identical(ours, theirs, where: str = "") -> None:
    """Equal to the bit: same types, same shapes, same bytes (a NaN equals a NaN)."""
    assert type(ours) is type(theirs), where
    if isinstance(ours, dict):
        assert ours.keys() == theirs.keys(), where
        for key in ours:
            _assert_identical(ours[key], theirs[key], f"{where}.{key}")
    elif isinstance(ours, tuple | list):
        assert len(ours) == len(theirs), where
        for index, (one, other) in enumerate(zip(ours, theirs)):
            _assert_identical(one, other, f"{where}[{index}]")
    elif isinstance(ours, np.ndarray):
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, where
        assert ours.tobytes() == theirs.tobytes(), where
    elif isinstance(ours, float):
        assert struct.pack("<d", ours) == struct.pack("<d", theirs), where
    else:
        assert ours == theirs, where


def _alternating_extreme(step: int, rng: np.random.Generator) -> np.ndarray:
    """Every joint slammed from one end of its range to the other every 5 steps: collisions
    and swinging legs that push joints past their speed limits."""
    sign = 1.0 if (step // 5) % 2 == 0 else -1.0
    return sign * np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float32)


def _random(step: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1, 1, 8).astype(np.float32)


def _trot(step: int, rng: np.random.Generator) -> np.ndarray:
    return SinusoidalGait().action(step)


@pytest.fixture
def clip_calls(monkeypatch) -> list[int]:
    """How often the Python loop's velocity clip set a link's velocity."""
    calls = [0]
    original = robot.Robot._clip_joint_velocities

    def counted(self, qd, body_angular_velocity):
        clipped = original(self, qd, body_angular_velocity)
        calls[0] += int((clipped != qd).any())
        return clipped

    monkeypatch.setattr(robot.Robot, "_clip_joint_velocities", counted)
    return calls


def _lockstep(policy, seed: int, options: dict, steps: int = STEPS, **env_config) -> int:
    """Both loops through the same episodes, every return of reset and step compared;
    returns the number of resets after the first."""
    envs = [
        QuadrupedWalker(inner_loops=kind, max_episode_steps=SHORT_EPISODE, **env_config)
        for kind in ("compiled", "python")
    ]
    compiled, python = envs
    _assert_identical(*(env.reset(seed=seed, options=options) for env in envs), "reset")
    assert compiled._robot.compiled_loop is not None and python._robot.compiled_loop is None
    assert isinstance(compiled._lidar, terrain.CompiledLidar) and not isinstance(
        python._lidar, terrain.CompiledLidar
    )
    rng, resets, episode_step = np.random.default_rng(seed), 0, 0
    for step in range(steps):
        action = policy(episode_step, rng)
        ours, theirs = compiled.step(action), python.step(action)
        _assert_identical(ours, theirs, f"step {step}")
        episode_step += 1
        if ours[2] or ours[3]:
            _assert_identical(*(env.reset(options=options) for env in envs), f"reset after {step}")
            resets, episode_step = resets + 1, 0
    np.testing.assert_array_equal(compiled._robot.state(), python._robot.state())
    return resets


@needs_compiler
@pytest.mark.parametrize(
    ("seed", "terrain", "policy"),
    [
        (0, "rough", _random),
        (1, "flat", _random),
        (2, "rough", _alternating_extreme),
        (3, "flat", _alternating_extreme),
    ],
)
def test_both_implementations_give_the_same_episodes_bit_for_bit(seed, terrain, policy, clip_calls):
    resets = _lockstep(policy, seed, {}, terrain=terrain)
    assert resets >= 2
    assert clip_calls[0] > 0  # the velocity clip acted (in the Python loop; the C one matched it)


@needs_compiler
def test_both_loops_give_the_same_open_loop_trot():
    assert _lockstep(_trot, 5, {}, steps=300, terrain="flat") >= 1


@needs_compiler
def test_both_loops_give_the_same_swings_with_the_body_held(clip_calls):
    assert _lockstep(_alternating_extreme, 6, {"hold_body": True}) >= 2
    assert clip_calls[0] > 0


@pytest.mark.smoke
@needs_compiler
def test_the_compiled_loop_is_the_default_where_it_builds(monkeypatch):
    assert not isinstance(compiled.load(), str), compiled.load()
    env = QuadrupedWalker()
    env.reset(seed=0)
    assert isinstance(env._robot.compiled_loop, robot.CompiledPdLoop)

    def python_loop_ran(*args):
        raise AssertionError("the Python PD loop ran")

    monkeypatch.setattr(robot.Robot, "apply_torques", python_loop_ran)
    for _ in range(5):
        env.step(np.zeros(8, np.float32))
    python = QuadrupedWalker(inner_loops="python")  # where the patch does catch the Python loop
    python.reset(seed=0)
    with pytest.raises(AssertionError, match="the Python PD loop ran"):
        python.step(np.zeros(8, np.float32))


@pytest.fixture
def fresh_load(monkeypatch, tmp_path):
    """An empty cache directory and no library loaded yet in this process; afterwards the
    process loads the user's library again."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    compiled.load.cache_clear()
    compiled._warn_fallback.cache_clear()
    yield tmp_path
    compiled.load.cache_clear()
    compiled._warn_fallback.cache_clear()


# No compiler, and one that is there but fails (exit status 1, whatever its arguments).
FAILING_COMPILER = f"{shlex.quote(sys.executable)} -c 'raise SystemExit(1)'"


@pytest.mark.parametrize(
    ("compiler", "reason"),
    [("/nonexistent/cc", "no C compiler"), (FAILING_COMPILER, "failed")],
    ids=["no-compiler", "compiler-fails"],
)
def test_without_the_compiled_loops_auto_runs_python_and_compiled_refuses(
    compiler, reason, fresh_load, monkeypatch, caplog
):
    monkeypatch.setenv("CC", compiler)
    with caplog.at_level(logging.WARNING, logger="envs.compiled"):
        env, python = QuadrupedWalker(), QuadrupedWalker(inner_loops="python")
        _assert_identical(env.reset(seed=0), python.reset(seed=0))
    assert env._robot.compiled_loop is None and not isinstance(env._lidar, terrain.CompiledLidar)
    assert "runs its Python loops" in caplog.text and reason in caplog.text
    rng = np.random.default_rng(0)
    for step in range(20):
        action = _random(step, rng)
        _assert_identical(env.step(action), python.step(action))
    assert not list(fresh_load.rglob("*.so")) and not list(fresh_load.rglob("*.partial"))
    with pytest.raises(compiled.CompiledUnavailable, match=reason):
        QuadrupedWalker(inner_loops="compiled").reset(seed=0)


@needs_compiler
def test_processes_compiling_at_once_each_load_a_whole_library(fresh_load):
    """Two builds at once (two env runners on a fresh machine): each renames its own file
    into place, the library is whole, no partial file is left."""
    path, start = compiled.library_path(), threading.Barrier(2)
    errors = []

    def build():
        start.wait()
        try:
            compiled._build(path)
        except Exception as error:  # reported below
            errors.append(error)

    threads = [threading.Thread(target=build) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    assert [p.name for p in path.parent.iterdir()] == [path.name]
    assert not isinstance(compiled.load(), str)
    assert QuadrupedWalker(inner_loops="compiled").reset(seed=0)


def test_inner_loops_is_validated():
    assert EnvConfig().inner_loops == "auto"
    with pytest.raises(ValueError, match="inner_loops must be one of"):
        EnvConfig(inner_loops="c")


def _ray_poses(rng: np.random.Generator, course: terrain.Terrain, count: int) -> list[tuple[float, tuple]]:
    """Body poses along the course: any angle, from just above the ground to high up, and
    some on the exact x of a segment's end, where u is 0 or 1."""
    x = rng.uniform(0.5, course.surface[-1, 0] - 0.5, count)
    x[: count // 4] = rng.choice(course.segments[:, 0], count // 4)
    y = course.ground_height(x) + rng.uniform(0.05, 3.0, count)
    angle = rng.uniform(-np.pi, np.pi, count)
    angle[: count // 8] = 0.0  # level: vertical rays along vertical pit walls and stump sides
    return [(float(a), (float(px), float(py))) for a, px, py in zip(angle, x, y)]


@needs_compiler
@pytest.mark.parametrize(
    ("seed", "kind", "lidar"), [(0, "rough", "new"), (1, "flat", "old"), (2, "rough", "old")]
)
def test_both_lidars_give_the_same_rays_bit_for_bit(seed, kind, lidar):
    """envs/lidar.c against lidar_rays of envs/terrain.py on 600 poses over a course with
    pits and stumps."""
    from envs.quadruped_walker import lidar_angles
    from envs.robot import LIDAR_ORIGINS_LOCAL

    rng = np.random.default_rng(seed)
    course = terrain.generate_terrain(rng, kind, ["pit", "stump", "pit", "stump"])
    angles = lidar_angles(lidar)
    directions_local = np.stack([np.sin(angles), -np.cos(angles)], axis=1)
    library = compiled.compiled_library("compiled")
    ours = terrain.terrain_lidar(library, course, LIDAR_ORIGINS_LOCAL, directions_local)
    theirs = terrain.terrain_lidar(None, course, LIDAR_ORIGINS_LOCAL, directions_local)
    hits = 0
    for angle, position in _ray_poses(rng, course, 600):
        compiled_rays, python_rays = (
            ours(angle, position, C.LIDAR_RANGE),
            theirs(angle, position, C.LIDAR_RANGE),
        )
        _assert_identical(compiled_rays, python_rays, f"pose {angle}, {position}")
        hits += int((compiled_rays[2] < C.LIDAR_RANGE).sum())
    assert hits > 600  # most poses see the ground


def _course(segments: list[tuple[float, float, float, float]]) -> terrain.Terrain:
    """A Terrain of just these segments (x1, y1, x2, y2), sorted by their min x as
    generate_terrain sorts them."""
    edges = np.array(segments, dtype=np.float64)
    x1, y1, ex, ey = edges[:, 0], edges[:, 1], edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1]
    columns = np.stack([x1, y1, ey, -ex, x1 * ey - y1 * ex])
    surface = edges[:, :2]
    return terrain.Terrain("flat", surface, (), edges, np.minimum(edges[:, 0], edges[:, 2]).tolist(), columns)


@needs_compiler
@pytest.mark.parametrize("library", ["compiled", "python"])
def test_a_ray_through_a_segment_end_hits_it(library):
    """Rays straight down onto the ends of a step's segments (u exactly 0 or 1) hit them,
    past the wall's foot too (parallel to it); one past the course sees nothing."""
    course = _course([(0.0, 0.0, 1.0, 0.0), (1.0, 0.0, 1.0, 0.5), (1.0, 0.5, 2.0, 0.5)])
    down = np.array([[0.0, -1.0]])
    lidar = terrain.terrain_lidar(compiled.compiled_library(library), course, np.zeros((1, 2)), down)
    seen = {x: lidar(0.0, (x, 1.0), C.LIDAR_RANGE)[2][0] for x in (0.0, 0.5, 0.75, 2.0, 2.5)}
    assert seen == {0.0: 1.0, 0.5: 1.0, 0.75: 1.0, 2.0: 0.5, 2.5: C.LIDAR_RANGE}

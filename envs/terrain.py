"""Terrain of section 3.1 as plain geometry: a ground polyline, 4 obstacles, LIDAR casting.

The same arrays build the pymunk shapes and answer the LIDAR rays, so what the robot
collides with and what it sees cannot drift apart.
"""

import bisect
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from envs.compiled import CompiledLibrary
from envs.constants import (
    NUM_OBSTACLES,
    PIT_DEPTH,
    PIT_WIDTH_RANGE,
    ROUGHNESS,
    STUMP_SIZE_RANGE,
    TERRAIN_FINISH,
    TERRAIN_HEIGHT,
    TERRAIN_LENGTH,
    TERRAIN_STARTPAD,
    TERRAIN_STEP,
)

TERRAIN_KINDS = ("rough", "flat")
OBSTACLE_KINDS = ("pit", "stump", "none")
FLAT_MARGIN_STEPS = 2  # flat ground kept on each side of an obstacle
MAX_SEGMENT_WIDTH = max(PIT_WIDTH_RANGE[1], STUMP_SIZE_RANGE[1], TERRAIN_STEP)


@dataclass(frozen=True)
class Obstacle:
    kind: str  # "pit" or "stump"
    x: float  # left edge, m
    width: float  # m
    height: float  # stump height or pit depth, m
    ground_y: float  # ground level at the obstacle, m


@dataclass(frozen=True)
class Terrain:
    kind: str
    surface: np.ndarray  # (n, 2) ground polyline, left to right, pit walls included
    obstacles: tuple[Obstacle, ...]
    segments: np.ndarray  # (m, 4) x1, y1, x2, y2 of every edge a ray can hit, by min x
    segments_xmin_list: list[float]  # sorted min x of each segment, for windowing
    segment_columns: np.ndarray  # (5, m) for cast_rays: x1, y1, and with e = end - start, ey, -ex, p1 x e

    def ground_height(self, x: float | np.ndarray) -> float | np.ndarray:
        """Height of the ground surface (pit floors included, stump tops not) at x."""
        return np.interp(x, self.surface[:, 0], self.surface[:, 1])

    def near_obstacle(self, x: float, margin: float) -> bool:
        """Whether x lies on an obstacle or within `margin` m before or after it."""
        return any(o.x - margin <= x <= o.x + o.width + margin for o in self.obstacles)

    def stumps(self) -> list[Obstacle]:
        return [o for o in self.obstacles if o.kind == "stump"]

    def solid_polygons(self) -> list[list[tuple[float, float]]]:
        """Convex polygons filling the ground and the stumps, ordered by their left edge:
        one quad under each surface segment (pit walls are the sides of their
        neighbours), one box per stump."""
        bottom = float(self.surface[:, 1].min()) - 1.0
        polygons = [
            [(x1, y1), (x2, y2), (x2, bottom), (x1, bottom)]
            for (x1, y1), (x2, y2) in zip(self.surface[:-1].tolist(), self.surface[1:].tolist())
            if x2 > x1
        ]
        for stump in self.stumps():
            x0, y0, x1, y1 = stump.x, stump.ground_y, stump.x + stump.width, stump.ground_y + stump.height
            polygons.append([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
        return sorted(polygons, key=lambda polygon: polygon[0][0])


def obstacle_centres() -> np.ndarray:
    """Centres (in terrain steps) of the evenly spaced obstacle slots on the course."""
    course = TERRAIN_LENGTH - TERRAIN_FINISH - TERRAIN_STARTPAD
    return TERRAIN_STARTPAD + course * (np.arange(NUM_OBSTACLES) + 0.5) / NUM_OBSTACLES


def generate_terrain(
    rng: np.random.Generator, kind: str = "rough", obstacles: list[str] | None = None
) -> Terrain:
    """Build a terrain. The random draws are the same whatever `kind` and `obstacles` say,
    so one seed gives the same obstacle sizes on rough and flat ground."""
    if kind not in TERRAIN_KINDS:
        raise ValueError(f"terrain must be one of {TERRAIN_KINDS}, got {kind!r}")
    random_kinds = rng.choice(["pit", "stump"], size=NUM_OBSTACLES)
    pit_widths = rng.uniform(*PIT_WIDTH_RANGE, size=NUM_OBSTACLES)
    stump_sizes = rng.uniform(*STUMP_SIZE_RANGE, size=NUM_OBSTACLES)
    slope_noise = rng.uniform(-1.0, 1.0, size=TERRAIN_LENGTH + 1) * ROUGHNESS
    kinds = _resolve_obstacle_kinds(obstacles, random_kinds)

    # Where each obstacle sits, in grid steps, and the flat ground it needs around it.
    flat = np.zeros(TERRAIN_LENGTH + 1, dtype=bool)
    flat[: TERRAIN_STARTPAD + 1] = True
    placed: list[tuple[str, int, float]] = []  # kind, left grid index, width
    for slot, (centre, obstacle_kind) in enumerate(zip(obstacle_centres(), kinds)):
        if obstacle_kind == "none":
            continue
        width = pit_widths[slot] if obstacle_kind == "pit" else stump_sizes[slot]
        left = round(centre - width / TERRAIN_STEP / 2)
        right = int(np.ceil(left + width / TERRAIN_STEP))
        flat[left - FLAT_MARGIN_STEPS : right + FLAT_MARGIN_STEPS + 1] = True
        placed.append((obstacle_kind, left, width))

    ys = _ground_profile(kind, flat, slope_noise)
    xs = np.arange(TERRAIN_LENGTH + 1) * TERRAIN_STEP

    surface = [(x, y) for x, y in zip(xs, ys)]
    built: list[Obstacle] = []
    for obstacle_kind, left, width in placed:
        x0, y0 = xs[left], ys[left]
        if obstacle_kind == "pit":
            built.append(Obstacle("pit", x0, width, PIT_DEPTH, y0))
            surface = [p for p in surface if not x0 < p[0] < x0 + width]
            at = surface.index((x0, y0)) + 1
            surface[at:at] = [
                (x0, y0 - PIT_DEPTH),
                (x0 + width, y0 - PIT_DEPTH),
                (x0 + width, y0),
            ]
        else:
            built.append(Obstacle("stump", x0, width, width, y0))
    surface_array = np.array(surface, dtype=np.float64)

    segments = [np.hstack([surface_array[:-1], surface_array[1:]])]
    for stump in (o for o in built if o.kind == "stump"):
        x0, y0, x1, y1 = stump.x, stump.ground_y, stump.x + stump.width, stump.ground_y + stump.height
        segments.append(np.array([[x0, y0, x0, y1], [x0, y1, x1, y1], [x1, y1, x1, y0]]))
    all_segments = np.vstack(segments)
    xmin = np.minimum(all_segments[:, 0], all_segments[:, 2])
    order = np.argsort(xmin, kind="stable")
    segments_sorted = all_segments[order]
    (px, py), (ex, ey) = segments_sorted[:, :2].T, (segments_sorted[:, 2:] - segments_sorted[:, :2]).T
    columns = np.ascontiguousarray(np.stack([px, py, ey, -ex, px * ey - py * ex]))
    return Terrain(kind, surface_array, tuple(built), segments_sorted, xmin[order].tolist(), columns)


def _resolve_obstacle_kinds(requested: list[str] | None, random_kinds: np.ndarray) -> list[str]:
    if requested is None:
        return [str(k) for k in random_kinds]
    requested = list(requested)
    if len(requested) > NUM_OBSTACLES:
        raise ValueError(f"at most {NUM_OBSTACLES} obstacles, got {len(requested)}")
    requested += ["none"] * (NUM_OBSTACLES - len(requested))
    kinds = [str(random_kinds[i]) if k == "random" else k for i, k in enumerate(requested)]
    for k in kinds:
        if k not in OBSTACLE_KINDS:
            raise ValueError(f"obstacle kinds are {OBSTACLE_KINDS} or 'random', got {k!r}")
    return kinds


def _ground_profile(kind: str, flat: np.ndarray, slope_noise: np.ndarray) -> np.ndarray:
    """BipedalWalker's ground: a damped random walk of the slope pulled back to the mean
    height; held level on the start pad and around obstacles, level everywhere if flat."""
    ys = []
    y, slope = TERRAIN_HEIGHT, 0.0
    for is_flat, noise in zip(flat.tolist(), slope_noise.tolist()):  # Python floats: 4x faster
        if kind == "rough" and not is_flat:
            slope = 0.8 * slope + 0.01 * ((y < TERRAIN_HEIGHT) - (y > TERRAIN_HEIGHT)) + noise  # sign(H - y)
            y += slope
        else:
            slope = 0.0
        ys.append(y)
    return np.array(ys)


def cast_rays(terrain: Terrain, origins: np.ndarray, directions: np.ndarray, max_range: float) -> np.ndarray:
    """Distance along each ray (origins, unit directions: (k, 2)) to the first segment hit,
    max_range where nothing is hit. Only segments within the rays' x-extent are tested.
    Every 2-vector product is written out rather than left to BLAS, whose kernels round
    differently on different CPUs; envs/lidar.c does the same operations in the same order."""
    ray_x = np.concatenate([origins[:, 0], origins[:, 0] + max_range * directions[:, 0]])
    lo = bisect.bisect_left(terrain.segments_xmin_list, float(ray_x.min()) - MAX_SEGMENT_WIDTH)
    hi = bisect.bisect_right(terrain.segments_xmin_list, float(ray_x.max()))
    px, py, nx, ny, point_cross_edge = terrain.segment_columns[:, lo:hi]
    # Ray o + t d meets segment p + u e where t = (p - o) x e / (d x e), u = (p - o) x d / (d x e);
    # a x e = a . (ey, -ex) = a . n, and (p - o) x d = p . r - o . r with r = (dy, -dx).
    ox, oy, dx, dy = origins[:, 0:1], origins[:, 1:2], directions[:, 0:1], directions[:, 1:2]
    rx, ry = dy, -dx
    denom = dx * nx + dy * ny
    denom[denom == 0.0] = 1e-300  # parallel: pushes the hit beyond range
    inverse = 1.0 / denom
    t = (point_cross_edge - (ox * nx + oy * ny)) * inverse
    u = ((rx * px + ry * py) - (ox * rx + oy * ry)) * inverse
    t[(u < 0.0) | (u > 1.0) | (t < 0.0)] = max_range
    return np.minimum(t.min(axis=1, initial=max_range), max_range)


def lidar_rays(
    terrain: Terrain,
    origins_local: np.ndarray,
    directions_local: np.ndarray,
    body_angle: float,
    body_position: tuple[float, float],
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays of body-frame origins and directions (k, 2) turned by the body's angle and
    moved to its position, and cast_rays's distances along them."""
    cos, sin = math.cos(body_angle), math.sin(body_angle)
    x, y = body_position
    origins = np.stack(
        [
            origins_local[:, 0] * cos - origins_local[:, 1] * sin + x,
            origins_local[:, 0] * sin + origins_local[:, 1] * cos + y,
        ],
        axis=1,
    )
    directions = np.stack(
        [
            directions_local[:, 0] * cos - directions_local[:, 1] * sin,
            directions_local[:, 0] * sin + directions_local[:, 1] * cos,
        ],
        axis=1,
    )
    return origins, directions, cast_rays(terrain, origins, directions, max_range)


class CompiledLidar:
    """lidar_rays on one terrain as one call into envs/lidar.c: the same results bit for bit."""

    def __init__(
        self,
        library: CompiledLibrary,
        terrain: Terrain,
        origins_local: np.ndarray,
        directions_local: np.ndarray,
    ) -> None:
        ffi = library.ffi
        self._run, self._from_buffer = library.lib.drs_lidar, ffi.from_buffer
        self._arrays = [  # kept alive: the C structs point into them
            np.array(terrain.segments_xmin_list, dtype=np.float64),
            np.ascontiguousarray(terrain.segment_columns, dtype=np.float64),
            np.ascontiguousarray(origins_local, dtype=np.float64),
            np.ascontiguousarray(directions_local, dtype=np.float64),
        ]
        xmin, columns, origins_local, directions_local = self._arrays
        self._terrain = ffi.new(
            "drs_terrain *",
            {
                "count": len(xmin),
                "xmin": ffi.from_buffer("double[]", xmin),
                "columns": ffi.from_buffer("double[]", columns),
                "max_segment_width": MAX_SEGMENT_WIDTH,
            },
        )
        self._origins_local = ffi.from_buffer("double[]", origins_local)
        self._directions_local = ffi.from_buffer("double[]", directions_local)
        self._rays = len(origins_local)

    def __call__(
        self, body_angle: float, body_position: tuple[float, float], max_range: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        origins, directions, distances = (
            np.empty((self._rays, 2)),
            np.empty((self._rays, 2)),
            np.empty(self._rays),
        )
        x, y = body_position
        self._run(
            self._terrain,
            self._rays,
            self._origins_local,
            self._directions_local,
            math.cos(body_angle),
            math.sin(body_angle),
            x,
            y,
            max_range,
            *(self._from_buffer("double[]", values) for values in (origins, directions, distances)),
        )
        return origins, directions, distances


def terrain_lidar(
    library: CompiledLibrary | None, terrain: Terrain, origins_local: np.ndarray, directions_local: np.ndarray
) -> Callable[[float, tuple[float, float], float], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """lidar_rays on `terrain` as a function of the body's angle and position and the range:
    envs/lidar.c's where `library` holds it, else the Python code's."""
    if library is None:
        return functools.partial(lidar_rays, terrain, origins_local, directions_local)
    return CompiledLidar(library, terrain, origins_local, directions_local)

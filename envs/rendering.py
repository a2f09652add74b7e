"""rgb_array rendering of QuadrupedWalker with pygame, drawn off-screen (no display).

Colours follow section 3.1-3.2: blue-grey sky, green ground with a 1 m distance marker in
alternating greens, grey obstacles, the start flag, left legs red-grey, right legs dark
red, and the LIDAR rays in red.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from envs import constants as C

if TYPE_CHECKING:
    from envs.quadruped_walker import QuadrupedWalker

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame

VIEWPORT_W, VIEWPORT_H = 600, 400  # px
PIXELS_PER_METRE = 1 / C.SCALE
CAMERA_LEAD = 0.25  # fraction of the view kept behind the robot
SKY = (215, 215, 235)
GROUND = (102, 153, 76)
MARKER_GREENS = ((76, 204, 76), (40, 130, 40))
OBSTACLE, OBSTACLE_EDGE = (153, 153, 153), (90, 90, 90)
BODY, BODY_EDGE = (127, 51, 229), (77, 77, 128)
LEFT_LEG, RIGHT_LEG, LEG_EDGE = (178, 120, 120), (120, 20, 20), (60, 30, 30)
LIDAR = (255, 0, 0)
FLAG, FLAG_POLE = (230, 51, 0), (0, 0, 0)
MARKER_WIDTH = 3  # px


class Renderer:
    def __init__(self) -> None:
        self.surface = pygame.Surface((VIEWPORT_W, VIEWPORT_H))

    def draw(self, env: QuadrupedWalker) -> np.ndarray:
        view_w = VIEWPORT_W / PIXELS_PER_METRE
        left = max(0.0, env.body.position.x - CAMERA_LEAD * view_w)

        def screen(x: float, y: float) -> tuple[float, float]:
            return ((x - left) * PIXELS_PER_METRE, VIEWPORT_H - y * PIXELS_PER_METRE)

        surf = self.surface
        surf.fill(SKY)
        terrain = env.terrain
        surface = terrain.surface
        visible = (surface[:, 0] >= left - C.TERRAIN_STEP * 4) & (
            surface[:, 0] <= left + view_w + 4 * C.TERRAIN_STEP
        )
        points = surface[visible]
        if len(points) >= 2:
            outline = [screen(x, y) for x, y in points]
            pygame.draw.polygon(
                surf, GROUND, [*outline, (outline[-1][0], VIEWPORT_H), (outline[0][0], VIEWPORT_H)]
            )
            self._distance_marker(points, screen)

        for stump in terrain.stumps():
            if stump.x + stump.width < left or stump.x > left + view_w:
                continue
            x0, y0 = screen(stump.x, stump.ground_y + stump.height)
            rect = pygame.Rect(x0, y0, stump.width * PIXELS_PER_METRE, stump.height * PIXELS_PER_METRE)
            pygame.draw.rect(surf, OBSTACLE, rect)
            pygame.draw.rect(surf, OBSTACLE_EDGE, rect, width=1)
        for pit in (o for o in terrain.obstacles if o.kind == "pit"):
            if left <= pit.x <= left + view_w:
                top_left = screen(pit.x, pit.ground_y)
                rect = pygame.Rect(*top_left, pit.width * PIXELS_PER_METRE, pit.height * PIXELS_PER_METRE)
                pygame.draw.rect(surf, OBSTACLE_EDGE, rect, width=1)

        for x_flag in (C.TERRAIN_STEP * 3, C.FINISH_X):
            base = screen(x_flag, float(terrain.ground_height(x_flag)))
            top = (base[0], base[1] - 50)
            pygame.draw.line(surf, FLAG_POLE, base, top)
            pygame.draw.polygon(surf, FLAG, [top, (top[0], top[1] + 10), (top[0] + 25, top[1] + 5)])

        origins, directions, distances = env.lidar_rays()
        for start, end in zip(origins, origins + directions * distances[:, None]):
            pygame.draw.line(surf, LIDAR, screen(*start), screen(*end))

        right_legs = [1, 3]
        for leg in right_legs:
            self._leg(env, leg, RIGHT_LEG, screen)
        self._polygon(env.hull_shape, BODY, screen, edge=BODY_EDGE)
        for leg in (0, 2):
            self._leg(env, leg, LEFT_LEG, screen)
        return np.transpose(pygame.surfarray.array3d(surf), axes=(1, 0, 2))

    def _distance_marker(self, points: np.ndarray, screen) -> None:
        """A line along the ground, one colour per metre, alternating."""
        for x0 in np.arange(np.floor(points[0, 0]), points[-1, 0] + 1.0):
            inside = (points[:, 0] > x0) & (points[:, 0] < x0 + 1.0)
            ends = np.interp([x0, x0 + 1.0], points[:, 0], points[:, 1])
            line = [(x0, ends[0]), *map(tuple, points[inside]), (x0 + 1.0, ends[1])]
            colour = MARKER_GREENS[int(x0) % 2]
            pygame.draw.lines(self.surface, colour, False, [screen(x, y) for x, y in line], MARKER_WIDTH)

    def _leg(self, env: QuadrupedWalker, leg: int, colour: tuple[int, int, int], screen) -> None:
        for shape in env.leg_shapes[leg]:
            self._polygon(shape, colour, screen)

    def _polygon(self, shape, fill: tuple[int, int, int], screen, edge=LEG_EDGE) -> None:
        points = [screen(*shape.body.local_to_world(v)) for v in shape.get_vertices()]
        pygame.draw.polygon(self.surface, fill, points)
        pygame.draw.polygon(self.surface, edge, points, width=1)

"""`drs render`: one episode as an MP4 or GIF, with distance and velocity overlaid.

drs render CHECKPOINT|open-loop [--terrain rough|flat] [--seed S] [--out FILE.mp4|.gif]
"""

import os
import pathlib

import imageio.v2 as imageio
import numpy as np

from analysis.episode import Episode, load_policy, run_episode
from envs.constants import POLICY_HZ

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame

VIDEO_SUFFIXES = (".mp4", ".gif")
TEXT, TEXT_BACKGROUND = (20, 20, 20), (255, 255, 255, 170)
FONT_SIZE = 22  # px, pygame's bundled default font


def overlay(frame: np.ndarray, lines: list[str], font: pygame.font.Font) -> np.ndarray:
    """The frame with `lines` written in its top-left corner on a translucent panel."""
    surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
    rendered = [font.render(line, True, TEXT) for line in lines]
    panel = pygame.Surface(
        (max(r.get_width() for r in rendered) + 12, sum(r.get_height() for r in rendered) + 8),
        pygame.SRCALPHA,
    )
    panel.fill(TEXT_BACKGROUND)
    surface.blit(panel, (4, 4))
    y = 8
    for text in rendered:
        surface.blit(text, (10, y))
        y += text.get_height()
    return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2))


def captions(episode: Episode) -> list[list[str]]:
    """Overlay text for each frame: frame 0 is before the first action."""
    returns = np.concatenate([[0.0], np.cumsum(episode.rewards)])
    distances = [0.0, *episode.distances]
    velocities = [0.0, *episode.x_velocities]
    return [
        [
            f"{episode.terrain} terrain, seed {episode.seed}",
            f"t {step / POLICY_HZ:.1f} s  distance {distances[step]:.1f} m",
            f"v_x {velocities[step]:+.2f} m/s  return {returns[step]:.0f}",
        ]
        for step in range(len(episode.frames))
    ]


def render(
    source: str | pathlib.Path,
    out: pathlib.Path,
    terrain: str = "rough",
    seed: int = 0,
    every: int = 1,
    max_steps: int | None = None,
) -> Episode:
    """Record one episode of `source` (checkpoint or "open-loop") to `out`, keeping one
    frame in `every`; the video plays in real time either way."""
    if out.suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"--out must end in .mp4 or .gif, got {out}")
    policy, env_config = load_policy(source)
    episode = run_episode(policy, env_config, terrain, seed, render=True, max_steps=max_steps)
    pygame.font.init()
    font = pygame.font.Font(None, FONT_SIZE)
    frames = [
        overlay(frame, lines, font)
        for step, (frame, lines) in enumerate(zip(episode.frames, captions(episode)))
        if step % every == 0
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = POLICY_HZ / every
    if out.suffix == ".gif":
        imageio.mimsave(out, frames, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(out, frames, fps=fps, macro_block_size=8)
    return episode

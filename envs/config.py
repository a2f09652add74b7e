"""The env's parameters as one typed, validated config: what an experiment's `env_config`
holds and what `gym.make("QuadrupedWalker-v0", **env_config)` passes on. Each default is
here once (the reward's own come from envs/rewards.py's RewardConfig)."""

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from envs import constants as C
from envs.compiled import INNER_LOOPS
from envs.rewards import RewardConfig
from envs.terrain import TERRAIN_KINDS

LIDAR_KINDS = tuple(C.LIDAR_PRESETS)


@dataclass(frozen=True)
class EnvConfig:
    """reward: "baseline" (eq. 4.1) or "velocity" (eq. 4.5); target_velocity: v_x* in m/s;
    velocity_dims: "xy" tracks [v_x, v_y] against [v_x*, 0] (experiments 1-4), "x" tracks
    v_x alone (5-6); penalty: "static" or "drs" (algorithm 5); drs_coefficients: "text"
    (contact gets the smaller coefficient) or "table" (table B.1 as printed);
    joint_acceleration_unit: q-double-dot of eq. 4.5 as the change of joint velocity per
    policy step ("per_step", docs/fidelity.md) or in rad/s^2 ("per_second"); lidar: "old"
    or "new" (section 4.3.4); terrain: "rough" or "flat"; fall_penalty: P_falling;
    reward_scale multiplies the reward; success_threshold: the return a finished episode
    must beat; max_episode_steps: the time limit in policy steps; episode_seeds and
    episode_terrains: a fixed schedule of episodes (evaluation during training): when
    episode_seeds is not empty, the n-th reset builds the world of seed
    episode_seeds[n % S] on terrain episode_terrains[(n // S) % T] (`terrain` if empty),
    whatever seed the caller passes: every terrain with every seed, in turn. inner_loops:
    which implementation of the PD ticks and the LIDAR runs (envs/compiled.py), "auto"
    (compiled where a C compiler builds them, else Python), "compiled" or "python"; both
    give the same results bit for bit."""

    reward: str = RewardConfig.kind
    target_velocity: float = RewardConfig.target_velocity
    velocity_dims: str = RewardConfig.velocity_dims
    penalty: str = RewardConfig.penalty
    drs_coefficients: str = RewardConfig.drs_coefficients
    joint_acceleration_unit: str = RewardConfig.joint_acceleration_unit
    lidar: str = "new"
    terrain: str = "rough"
    fall_penalty: float = RewardConfig.fall_penalty
    reward_scale: float = RewardConfig.scale
    success_threshold: float = C.SUCCESS_THRESHOLD
    max_episode_steps: int = C.MAX_EPISODE_STEPS
    episode_seeds: tuple[int, ...] = ()
    episode_terrains: tuple[str, ...] = ()
    inner_loops: str = "auto"

    def __post_init__(self) -> None:
        if self.terrain not in TERRAIN_KINDS:
            raise ValueError(f"terrain must be one of {TERRAIN_KINDS}, got {self.terrain!r}")
        if self.lidar not in LIDAR_KINDS:
            raise ValueError(f"lidar must be one of {LIDAR_KINDS}, got {self.lidar!r}")
        if self.inner_loops not in INNER_LOOPS:
            raise ValueError(f"inner_loops must be one of {INNER_LOOPS}, got {self.inner_loops!r}")
        object.__setattr__(self, "episode_seeds", tuple(self.episode_seeds))
        object.__setattr__(self, "episode_terrains", tuple(self.episode_terrains))
        for seed in self.episode_seeds:
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ValueError(f"episode_seeds must be non-negative integers, got {seed!r}")
        for kind in self.episode_terrains:
            if kind not in TERRAIN_KINDS:
                raise ValueError(f"episode_terrains must be of {TERRAIN_KINDS}, got {kind!r}")
        if self.episode_terrains and not self.episode_seeds:
            raise ValueError("episode_terrains needs episode_seeds")
        if isinstance(self.max_episode_steps, bool) or not isinstance(self.max_episode_steps, int):
            raise ValueError(f"max_episode_steps must be an integer, got {self.max_episode_steps!r}")
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be positive, got {self.max_episode_steps}")
        for name in ("target_velocity", "fall_penalty", "reward_scale", "success_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not math.isfinite(float(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not float(self.reward_scale) > 0:  # 0 trains on a zero reward, < 0 on its opposite
            raise ValueError(f"reward_scale must be positive, got {self.reward_scale!r}")
        self.reward_config  # noqa: B018 - the reward's own checks (kinds, units)

    @property
    def reward_config(self) -> RewardConfig:
        return RewardConfig(
            kind=self.reward,
            target_velocity=float(self.target_velocity),
            velocity_dims=self.velocity_dims,
            penalty=self.penalty,
            drs_coefficients=self.drs_coefficients,
            joint_acceleration_unit=self.joint_acceleration_unit,
            fall_penalty=float(self.fall_penalty),
            scale=float(self.reward_scale),
        )

    @property
    def scaled_success_threshold(self) -> float:
        """The success threshold in the units of the returns RLlib logs and `drs evaluate`
        writes: those are of the scaled reward, the threshold is the unscaled return's."""
        return float(self.success_threshold) * float(self.reward_scale)

    @classmethod
    def parameters(cls) -> tuple[str, ...]:
        return tuple(field.name for field in dataclasses.fields(cls))

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        return dataclasses.asdict(cls())

"""An open-loop sinusoidal gait: shows that the physics allows locomotion before any
learning, and gives the demo something to render."""

from dataclasses import dataclass

import numpy as np

from envs.constants import NUM_JOINTS, POLICY_HZ
from envs.robot import targets_to_action

# Phase of each leg (front-left, front-right, rear-left, rear-right): diagonal pairs.
TROT = (0.0, np.pi, np.pi, 0.0)


@dataclass(frozen=True)
class SinusoidalGait:
    """Hip: offset + amplitude * sin(phase); knee: offset + lift while the leg swings
    forward (cos(phase) > 0), so the foot clears the ground on the way forward."""

    # Chosen by a grid search for the gait that stays up longest when its actions are
    # perturbed (N(0, 0.02) noise): it finishes the flat course at about 1.3 m/s.
    frequency: float = 2.0  # Hz
    hip_offset: float = 0.5  # rad
    hip_amplitude: float = 0.5  # rad
    knee_offset: float = 0.5  # rad
    knee_lift: float = 1.4  # rad
    leg_phases: tuple[float, float, float, float] = TROT

    def joint_targets(self, step: int) -> np.ndarray:
        phase = 2 * np.pi * self.frequency * step / POLICY_HZ + np.asarray(self.leg_phases)
        targets = np.empty(NUM_JOINTS)
        targets[0::2] = self.hip_offset + self.hip_amplitude * np.sin(phase)
        targets[1::2] = self.knee_offset + self.knee_lift * np.maximum(0.0, np.cos(phase))
        return targets

    def action(self, step: int) -> np.ndarray:
        return targets_to_action(self.joint_targets(step)).astype(np.float32)

"""The QuadrupedWalker-v0 environment; importing this package registers it."""

from gymnasium.envs.registration import register, registry

from envs.quadruped_walker import QuadrupedWalker

ENV_ID = "QuadrupedWalker-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="envs.quadruped_walker:QuadrupedWalker")

__all__ = ["ENV_ID", "QuadrupedWalker"]

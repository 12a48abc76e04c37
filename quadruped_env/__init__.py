"""
A MuJoCo quadruped on flat and rough terrain, registered with Gymnasium.

``import quadruped_env`` registers ``QuadrupedFlat-v0`` (training ground) and ``QuadrupedRough-v0`` (unseen test
ground); ``gym.make("quadruped_env:QuadrupedFlat-v0")`` imports and makes in one go.
"""

from gymnasium.envs.registration import register

from quadruped_env.quadruped import QuadrupedEnv

#: T_max of the paper's reward (the env's ``episode_length``) and the TimeLimit of both registrations.
MAX_EPISODE_STEPS = 1000

register(
    id="QuadrupedFlat-v0",
    entry_point="quadruped_env.quadruped:QuadrupedEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"terrain": "flat", "episode_length": MAX_EPISODE_STEPS},
)
register(
    id="QuadrupedRough-v0",
    entry_point="quadruped_env.quadruped:QuadrupedEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"terrain": "rough", "episode_length": MAX_EPISODE_STEPS},
)

__all__ = ["MAX_EPISODE_STEPS", "QuadrupedEnv"]

"""Equation 1 of McAteer & Mason (ICCRE 2026), as named terms that sum to the reward."""

from dataclasses import dataclass

import numpy as np

#: Keys of the reward terms in ``info``, in the order they are summed.
REWARD_TERMS: tuple[str, ...] = (
    "reward_forward",
    "reward_survival",
    "reward_z_deviation",
    "reward_y_deviation",
    "reward_roll",
    "reward_pitch",
    "reward_joint_change",
)


@dataclass(frozen=True)
class RewardWeights:
    """
    The weights of equation 1: r = 75 v_x + 25 T_s/T_max - 10|z_dev| - 5|y_dev| - 5|roll| - 5|pitch|
    - 0.05 sum_i ||p_t,i| - |p_t-1,i||.

    :param forward: weight of the forward torso velocity v_x
    :param survival: weight of T_s / T_max (time step in the episode over the episode length)
    :param z_deviation: weight of |z - z_0|, the torso's height change since reset
    :param y_deviation: weight of |y - y_0|, the torso's sideways drift since reset
    :param roll: weight of |roll|
    :param pitch: weight of |pitch|
    :param joint_change: weight of sum_i ||p_t,i| - |p_t-1,i||, over the 8 joint angles
    """

    forward: float = 75.0
    survival: float = 25.0
    z_deviation: float = 10.0
    y_deviation: float = 5.0
    roll: float = 5.0
    pitch: float = 5.0
    joint_change: float = 0.05


def reward_terms(
    weights: RewardWeights,
    forward_velocity: float,
    step_in_episode: int,
    max_episode_steps: int,
    z_deviation: float,
    y_deviation: float,
    roll: float,
    pitch: float,
    joint_angles: np.ndarray,
    previous_joint_angles: np.ndarray,
) -> dict[str, float]:
    """
    The signed terms of equation 1 (penalties are negative), keyed as :data:`REWARD_TERMS`.

    :param weights: the equation's weights
    :param forward_velocity: v_x, the torso's velocity along x over the control step (m/s)
    :param step_in_episode: T_s, 1 on the first step after reset
    :param max_episode_steps: T_max
    :param z_deviation: torso height minus its height at reset (m)
    :param y_deviation: torso y minus its y at reset (m)
    :param roll: torso roll (rad)
    :param pitch: torso pitch (rad)
    :param joint_angles: p_t, the joint angles after the step (rad)
    :param previous_joint_angles: p_t-1, the joint angles before the step (rad)
    :return: the terms; the reward is their sum in this order
    """
    joint_change = float(np.abs(np.abs(joint_angles) - np.abs(previous_joint_angles)).sum())
    return {
        "reward_forward": weights.forward * forward_velocity,
        "reward_survival": weights.survival * step_in_episode / max_episode_steps,
        "reward_z_deviation": -weights.z_deviation * abs(z_deviation),
        "reward_y_deviation": -weights.y_deviation * abs(y_deviation),
        "reward_roll": -weights.roll * abs(roll),
        "reward_pitch": -weights.pitch * abs(pitch),
        "reward_joint_change": -weights.joint_change * joint_change,
    }

"""An open-loop reference gait: proof that the robot can walk under its torque cap before any learning."""

import numpy as np

#: Phase offsets of fl, fr, rl, rr: the diagonal pairs (fl, rr) and (fr, rl) move together, half a cycle apart.
TROT_PHASES = np.array([0.0, np.pi, np.pi, 0.0])


def open_loop_trot(
    time: float | np.ndarray, frequency: float = 2.5, hip_amplitude: float = 0.2, knee_amplitude: float = 0.5
) -> np.ndarray:
    """
    Sinusoidal joint targets of a trot: each hip swings as a sine, each knee folds during its leg's swing half.

    :param time: seconds since the start (a scalar, or an array of times for a whole sequence)
    :param frequency: stride frequency (Hz)
    :param hip_amplitude: hip swing amplitude (rad)
    :param knee_amplitude: peak knee fold (rad)
    :return: actions, shape (8,) for a scalar time or (len(time), 8), in the env's joint order
    """
    phase = 2 * np.pi * frequency * np.asarray(time, dtype=np.float64)[..., None] + TROT_PHASES
    action = np.empty((*phase.shape[:-1], 8))
    action[..., 0::2] = hip_amplitude * np.sin(phase)
    action[..., 1::2] = -knee_amplitude * np.maximum(0.0, np.cos(phase))
    return action

"""sb3-cem: CEM-RL (CEM-TD3, CEM-DDPG) as Stable-Baselines3 algorithms."""

from sb3_cem.sep_cem import SepCEM

__all__ = ["SepCEM"]

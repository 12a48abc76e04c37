"""sb3-cem: CEM-RL (CEM-TD3, CEM-DDPG) as Stable-Baselines3 algorithms."""

# DDPG hyperparameters in rl-zoo3's format: one entry per Gymnasium id, plus `default`.
# `sb3-cem train --algo ddpg --env ID` reads this file unless --conf-file names another.
#
# Sources:
#   [zoo-mujoco]   rl-zoo3 2.9.2 hyperparams/ddpg.yml, `HalfCheetah-v4: &mujoco-defaults` (DDPG on MuJoCo, same values as TD3)
#   [zoo-pendulum] rl-zoo3 2.9.2 hyperparams/ddpg.yml, `Pendulum-v1`
#   [sb3]          Stable-Baselines3 2.9.2 DDPG constructor defaults (used where a key is left out:
#                  buffer_size 1e6, tau 0.005, gamma 0.99; DDPG has one critic, no policy delay, no target smoothing)

# The paper's training terrain. The paper gives no step budget or network size, so this is rl-zoo's
# MuJoCo setting unchanged [zoo-mujoco].
QuadrupedFlat-v0:
  n_timesteps: !!float 1e6        # [zoo-mujoco]
  policy: 'MlpPolicy'
  learning_starts: 10000          # [zoo-mujoco]; CEM-RL's start_steps is the same 10000
  noise_type: 'normal'            # [zoo-mujoco]
  noise_std: 0.1                  # [zoo-mujoco]
  train_freq: 1                   # [zoo-mujoco]
  gradient_steps: 1               # [zoo-mujoco]
  learning_rate: !!float 1e-3     # [zoo-mujoco]
  batch_size: 256                 # [zoo-mujoco]
  policy_kwargs: "dict(net_arch=[400, 300])"  # [zoo-mujoco]

# Small classic-control task: handy for tests and smoke runs [zoo-pendulum].
Pendulum-v1:
  n_timesteps: 20000              # [zoo-pendulum]
  policy: 'MlpPolicy'
  gamma: 0.98                     # [zoo-pendulum]
  buffer_size: 200000             # [zoo-pendulum]
  learning_starts: 10000          # [zoo-pendulum]
  noise_type: 'normal'            # [zoo-pendulum]
  noise_std: 0.1                  # [zoo-pendulum]
  gradient_steps: 1               # [zoo-pendulum]
  train_freq: 1                   # [zoo-pendulum]
  learning_rate: !!float 1e-3     # [zoo-pendulum]
  policy_kwargs: "dict(net_arch=[400, 300])"  # [zoo-pendulum]

# Any other environment: rl-zoo's MuJoCo setting [zoo-mujoco].
default:
  n_timesteps: !!float 1e6        # [zoo-mujoco]
  policy: 'MlpPolicy'
  learning_starts: 10000          # [zoo-mujoco]
  noise_type: 'normal'            # [zoo-mujoco]
  noise_std: 0.1                  # [zoo-mujoco]
  train_freq: 1                   # [zoo-mujoco]
  gradient_steps: 1               # [zoo-mujoco]
  learning_rate: !!float 1e-3     # [zoo-mujoco]
  batch_size: 256                 # [zoo-mujoco]
  policy_kwargs: "dict(net_arch=[400, 300])"  # [zoo-mujoco]

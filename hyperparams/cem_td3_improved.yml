# The improved CEM-TD3 (issue 14, "a CEM-RL whose gradient actors count"), in rl-zoo3's format:
#   sb3-cem train --algo cem_td3 --env QuadrupedFlat-v0 --conf-file hyperparams/cem_td3_improved.yml
# hyperparams/cem_td3.yml stays the CEM-RL reference. This file is that entry with the changes marked
# [improved]; benchmarks/cem_ablation.py's configuration `learner_steps_h200_td3_updates_relu` is the same but for `deploy`
# (a test checks it), and benchmarks/README.md ("What makes CEM-TD3 learn") has the measurements behind each change:
#   - a persistent TD3 learner (ERL, Khadka & Tumer 2018) trained as the env steps come in, that joins every
#     gradient generation's population and explores with its own policy for learner_steps env steps;
#   - no gradient phase on the CEM samples (n_grad 0): the learner is the gradient actor;
#   - SB3's uniform-random warm-up for learning_starts, TD3's policy delay;
#   - the H-step fitness of ERL-Re2 (Hao et al. 2023; its run script's time_steps 200), bootstrapped with the
#     shared critic, so that scoring the population costs 10 x 200 env steps, not 10 x 1000;
#   - the deployed actor: the average of the CEM mean's and the learner's actions (ED2, Januszewski et al. 2021). The
#     training is that of 'mean_or_latest_learner' (the CEM mean, or the learner as it is at the generation's end when
#     its fitness beat the mean's), which the committed runs deployed; over their 5 quadruped seeds at 300k the
#     average scored 107,307 rough and 132,104 flat against the deployed actor's 85,572 and 130,134
#     (benchmarks/README.md, "The CEM mean and the learner together");
#   - TD3's updates for the learner: rl-zoo's minibatch of 256 and SB3's target schedule (the critic target moved
#     with each actor update), where the reference has 100 and moves it after every critic update;
#   - SB3's TD3 networks (ReLU actor and critic, 400-300), not the reference's tanh actor and leaky-ReLU critic: with
#     the reference's actor and a layer-normalised critic the hybrid, and TD3 itself, improve slowly after 100k steps
#     on the quadruped (benchmarks/README.md, "The network control at 200k").
# Sources of the other values: [cem-rl] and [zoo-mujoco] as in hyperparams/cem_td3.yml.

QuadrupedFlat-v0: &improved
  n_timesteps: !!float 1e6        # [zoo-mujoco] (the paper gives no budget)
  policy: 'MlpPolicy'
  pop_size: 10                    # [cem-rl]
  n_grad: 0                       # [improved] the learner is the gradient actor
  sigma_init: !!float 1e-3        # [cem-rl]
  damp: !!float 1e-3              # [cem-rl]
  damp_limit: !!float 1e-5        # [cem-rl]
  elitism: False                  # [cem-rl]
  gradient_budget: 'reference'    # [cem-rl] (no effect with n_grad 0)
  n_eval_episodes: 1              # [cem-rl]
  learning_starts: 10000          # [cem-rl] start_steps
  batch_size: 256                 # [improved] TD3's [zoo-mujoco]; CEM-RL's is 100
  gamma: 0.99                     # [cem-rl]
  tau: 0.005                      # [cem-rl]
  learning_rate: !!float 1e-3     # [cem-rl]
  buffer_size: 1000000            # [cem-rl]
  warmup: 'random'                # [improved] SB3's uniform-random warm-up
  policy_delay: 2                 # [improved] TD3's
  critic_target_update: 'with_actor'  # [improved] SB3's TD3 schedule
  rl_learner: True                # [improved]
  learner_updates: 'online'       # [improved] one update per env step, as TD3
  learner_episodes: 0             # [improved] its exploration is counted in env steps:
  learner_steps: 10000            # [improved] as many as 10 whole-episode fitness evaluations
  fitness_horizon: 200            # [improved] ERL-Re2's H-step fitness
  deploy: 'mean_and_learner'     # [improved]; to deploy one actor, the one chosen by validation episodes when
  # training ends (sb3_cem/validated_deployment.py, benchmarks/README.md "Which actor to deploy"), set
  # deploy: 'mean_or_latest_learner' and add
  # callback: [{sb3_cem.validated_deployment.ValidatedDeployment: {eval_env: 'quadruped_env:QuadrupedFlat-v0'}}]
  policy_kwargs: "dict(net_arch=[400, 300])"  # [improved] SB3's TD3 networks (ReLU), see above

# Any other environment (HalfCheetah-v5 in benchmarks/cem_ablation.py): the same.
default: *improved

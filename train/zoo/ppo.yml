# RL Baselines3 Zoo hyperparameters for PPO on the rmp_gym environments: the values of
# train/configs/*.toml (tests/test_zoo.py keeps the two equal), in RL Zoo's format.
#
#   python -m rl_zoo3.train --algo ppo --env rmp_gym/GoalReaching2D-v0 --gym-packages rmp_gym \
#       --conf-file train/zoo/ppo.yml --device cpu
#
# RL Zoo steps a DummyVecEnv (or SubprocVecEnv) of n_envs single envs; python -m train.ppo
# trains the same PPO on the native batched vector env instead (README, "RL Baselines3 Zoo").
rmp_gym/GoalReaching2D-v0:
  n_envs: 16
  n_timesteps: !!float 9e5
  policy: MlpPolicy
  env_kwargs:
    nominal: potential
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=0.0)"

rmp_gym/MultiRobotGoalReaching-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  env_kwargs:
    nominal: potential
    num_robots: 10
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 1e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"

rmp_gym/FormationPreservation-v0:
  n_envs: 16
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  env_kwargs:
    nominal: potential
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-5
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"

rmp_gym/ClutteredGoalReaching2D-v0:
  n_envs: 16
  n_timesteps: !!float 6e5
  policy: MlpPolicy
  env_kwargs:
    nominal: potential
    action_frame: velocity
    observation_frame: velocity
    action_scale: 4.0
    num_nearest: 6
    path_clearance: 0.3
    path_observation: true
    steer_gain: 3.0
    max_episode_steps: 600  # gym.make's time limit: train.ppo's training horizon
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.998
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"

# Hyperparameters of the Ray RLlib runs (`python -m finstab train --backend rllib`), one entry
# per algorithm, chosen to match the SB3 runs of ppo.yml / sac.yml so that the two backends
# learn the same problem with the same budget:
# - n_timesteps: the default budget (env steps).
# - num_env_runners / num_envs_per_env_runner: the default sampling layout (the CLI's
#   --num-env-runners / --envs-per-runner replace them); every EnvRunner steps one native
#   FinStabVectorEnv of num_envs_per_env_runner envs.
# - normalize_observations: RLlib's MeanStdFilter env-to-module connector (running mean and
#   std, merged across EnvRunners after every iteration, with finstab's exact merge:
#   finstab.rl._rllib_filter; clip 10), the counterpart of SB3's VecNormalize on observations. RLlib has no reward normalisation on its new API stack, so
#   the rewards stay raw: vf_clip_param is set high enough not to clip the value loss of
#   returns of this size (-10 .. -100), and vf_loss_coeff is SB3's vf_coef.
# - log_std_init: the initial log std of PPO's Gaussian (a free parameter, as in SB3), -1 as in
#   ppo.yml (std 0.37: the fins saturate at |a| = 1).
# - training / model: passed to AlgorithmConfig.training(...) and DefaultModelConfig(...) as
#   they are (RLlib's own names).
ppo:
  n_timesteps: 2000000
  num_env_runners: 2
  num_envs_per_env_runner: 8
  normalize_observations: true
  log_std_init: -1.0
  training:
    gamma: 0.98
    lambda_: 0.95
    lr: 3.0e-4
    clip_param: 0.2
    train_batch_size_per_learner: 8192
    minibatch_size: 512
    num_epochs: 10
    grad_clip: 0.5
    grad_clip_by: global_norm
    use_kl_loss: false
    entropy_coeff: 0.0
    vf_loss_coeff: 0.5
    vf_clip_param: 10000.0
  model:
    fcnet_hiddens: [64, 64]
    fcnet_activation: tanh
    vf_share_layers: false
    free_log_std: true
sac:
  n_timesteps: 1000000
  num_env_runners: 1
  num_envs_per_env_runner: 16
  normalize_observations: true
  training:
    gamma: 0.98
    tau: 0.005
    actor_lr: 3.0e-4
    critic_lr: 3.0e-4
    alpha_lr: 3.0e-4
    train_batch_size_per_learner: 256
    num_steps_sampled_before_learning_starts: 10000
    # SB3's sac.yml: 4 gradient steps of 256 per 16 env steps = 64 trained per sampled.
    training_intensity: 64
    replay_buffer_config:
      type: EpisodeReplayBuffer
      capacity: 1000000
  model:
    fcnet_hiddens: [256, 256]
    fcnet_activation: relu

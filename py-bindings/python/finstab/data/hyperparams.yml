# Hyperparameters of `python -m finstab train`, in the style of RL Baselines3 Zoo: one block
# per algorithm; keys are the SB3 constructor's, plus n_envs, n_timesteps, normalize
# (VecNormalize) and policy_kwargs (a Python expression, as in the Zoo).
#
# Reasoning (the task: 10 Hz control, 2000-step episodes, a 9 s roll period, an immediate
# reward (roll²) whose response to a fin command lags by a few steps through the 20°/s rate
# limit and the roll dynamics):
# - gamma 0.98: an effective horizon of ~50 steps (5 s, about half a roll period) is enough to
#   see the consequence of a fin command; longer horizons only add variance.
# - normalize: observations mix rad, rad/s, s and m/s with very different spreads, and the
#   reward's scale depends on the sea state; VecNormalize (saved with the model) handles both.
# - PPO: 16 envs × 512 steps = 8192 samples per update, batch 512, 10 epochs; log_std_init
#   -1 (initial action std 0.37: the fins saturate at |a| = 1, so a unit std would mostly
#   explore the limits); a 64-64 network (the task is low-dimensional).
# - SAC: 16 envs, 4 gradient steps per vector step (one per 4 env steps), batch 256, a 1M
#   buffer (the whole run), 10k random steps first, 1M steps; gamma as PPO. A first run with
#   one gradient step per env step (4 envs, 300k buffer) gained little per env step over PPO
#   (held-out return -973 at 180k steps, PPO about -900 at 200k) and ran at ~100 steps/s,
#   so convergence (PPO needed ~1M steps) would have taken hours; a quarter of the gradient
#   steps per env step gave 234 env steps/s per run (two runs side by side, one torch thread
#   each) and about the same return per env step. After 1M steps (71 min) SAC is still
#   improving: see the README.
# - TD3: one gradient step per env step over 4 envs, a 300k buffer, 10k random steps, Gaussian
#   action noise 0.1 (smoke-tested only; not yet tuned or run to convergence).
# The README ("Learning against the reference") gives the runs made with these values.
ppo:
  n_envs: 16
  n_timesteps: 2000000
  policy: MlpPolicy
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  normalize: true
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

sac:
  n_envs: 16
  n_timesteps: 1000000
  policy: MlpPolicy
  learning_rate: 3.0e-4
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.98
  tau: 0.005
  train_freq: 1
  gradient_steps: 4
  normalize: true
  policy_kwargs: "dict(net_arch=[256, 256])"

td3:
  n_envs: 4
  n_timesteps: 300000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.98
  tau: 0.005
  train_freq: 1
  gradient_steps: -1
  action_noise_std: 0.1
  normalize: true
  policy_kwargs: "dict(net_arch=[256, 256])"

# Hyperparameters of PPO for finstab, in the format of RL Baselines3 Zoo (one entry per
# env id), so that one file serves both
#   python -m finstab train --algo ppo ...
# and
#   python -m rl_zoo3.train --algo ppo --env finstab/FinStab-v0 --gym-packages finstab \
#       -conf $(python -c "import finstab.rl as r; print(r.hyperparams_file('ppo'))")
# Keys are the SB3 constructor's plus the Zoo's n_envs, n_timesteps, normalize (VecNormalize),
# policy_kwargs (a Python expression), noise_type/noise_std (action noise) and env_kwargs (the
# env's arguments: the `train` preset). `python -m finstab train --config` replaces env_kwargs.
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
# The README ("Learning against the reference") gives the runs made with these values.
finstab/FinStab-v0:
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
  env_kwargs:
    config: train

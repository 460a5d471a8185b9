# Hyperparameters of TD3 for finstab, in the format of RL Baselines3 Zoo (one entry per
# env id), so that one file serves both
#   python -m finstab train --algo td3 ...
# and
#   python -m rl_zoo3.train --algo td3 --env finstab/FinStab-v0 --gym-packages finstab \
#       -conf $(python -c "import finstab.rl as r; print(r.hyperparams_file('td3'))")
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
# - TD3: one gradient step per env step over 4 envs, a 300k buffer, 10k random steps, Gaussian
#   action noise 0.1 (smoke-tested only; not yet tuned or run to convergence).
# The README ("Learning against the reference") gives the runs made with these values.
finstab/FinStab-v0:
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
  noise_type: normal
  noise_std: 0.1
  normalize: true
  policy_kwargs: "dict(net_arch=[256, 256])"
  env_kwargs:
    config: train

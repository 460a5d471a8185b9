# Hyperparameters of SAC for finstab, in the format of RL Baselines3 Zoo (one entry per
# env id), so that one file serves both
#   python -m finstab train --algo sac ...
# and
#   python -m rl_zoo3.train --algo sac --env finstab/FinStab-v0 --gym-packages finstab \
#       -conf $(python -c "import finstab.rl as r; print(r.hyperparams_file('sac'))")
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
# - SAC: 16 envs, 4 gradient steps per vector step (one per 4 env steps), batch 256, a 1M
#   buffer (the whole run), 10k random steps first, 1M steps; gamma as PPO. A first run with
#   one gradient step per env step (4 envs, 300k buffer) gained little per env step over PPO
#   (held-out return -973 at 180k steps, PPO about -900 at 200k) and ran at ~100 steps/s,
#   so convergence (PPO needed ~1M steps) would have taken hours; a quarter of the gradient
#   steps per env step gave 234 env steps/s per run (two runs side by side, one torch thread
#   each) and about the same return per env step. After 1M steps (71 min) SAC is still
#   improving: see the README.
# The README ("Learning against the reference") gives the runs made with these values.
finstab/FinStab-v0:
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
  env_kwargs:
    config: train

# Hyperparameters of RecurrentPPO (sb3-contrib; RL Baselines3 Zoo's algo name `ppo_lstm`) for
# finstab, in the Zoo's format (see ppo.yml for the keys):
#   python -m finstab train --algo ppo_lstm ...
#   python -m rl_zoo3.train --algo ppo_lstm --env finstab/FinStab-v0 --gym-packages finstab \
#       -conf $(python -c "import finstab.rl as r; print(r.hyperparams_file('ppo_lstm'))")
#
# Reasoning: a memoryless policy sees the roll now but not the wave's phase, which decides
# the next seconds' excitation; an LSTM can carry the phase of the band-limited sea and of the
# uncertainty (a 1 rad/s sinusoid) from its past observations. The PPO values of ppo.yml
# (gamma 0.98, VecNormalize, log_std_init -1, 10 epochs), with the rollout and minibatch
# sized for sequences: 16 envs x 256 steps per update, minibatches of 2048 steps (eight
# 256-step sequences, the LSTM unrolled over each: the unroll is sequential, so wider
# minibatches cost little more than narrow ones; 1024 trained 2.2x slower per step here), a
# 64-unit LSTM for the actor and one for the critic, a 64-unit layer after each.
finstab/FinStab-v0:
  n_envs: 16
  n_timesteps: 2000000
  policy: MlpLstmPolicy
  n_steps: 256
  batch_size: 2048
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  normalize: true
  policy_kwargs: "dict(log_std_init=-1.0, lstm_hidden_size=64, enable_critic_lstm=True, net_arch=dict(pi=[64], vf=[64]))"
  env_kwargs:
    config: train

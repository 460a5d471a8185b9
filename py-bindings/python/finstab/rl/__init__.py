"""Reinforcement learning against the reference controllers (the ``sb3`` extra).

- :mod:`finstab.rl.train`: :func:`train` SB3 agents (``python -m finstab train``);
- :mod:`finstab.rl.imitate`: :func:`imitate` ``mpc`` by DAgger into a policy with wave
  preview (``python -m finstab imitate``);
- :mod:`finstab.rl.evaluate`: :func:`evaluate` policies on the held-out grid of
  :mod:`finstab.rl.grid` (``python -m finstab evaluate``);
- :mod:`finstab.rl.report`: the tables, CSV, JSON and plots of an evaluation;
- :mod:`finstab.rl.analysis`: learning curves (``python -m finstab curves``) and a policy as
  a linear feedback;
- :mod:`finstab.rl.rllib`: training with Ray RLlib (``train --backend rllib``, the ``rllib``
  extra; imported on its own, not here).
"""

from finstab.rl.analysis import GAP_REFERENCE, feedback_fit, feedback_table, gap_closed, learning_curves, reference_returns
from finstab.rl.evaluate import evaluate
from finstab.rl.grid import EVAL_SEED, SEA_STATES, SPEEDS_KN, conditions, env_configs
from finstab.rl.imitate import imitate
from finstab.rl.report import comparison, group, summary, table, write
from finstab.rl.train import ENV_ID, hyperparams, hyperparams_file, train

__all__ = [
    "EVAL_SEED",
    "SEA_STATES",
    "SPEEDS_KN",
    "comparison",
    "conditions",
    "env_configs",
    "GAP_REFERENCE",
    "evaluate",
    "gap_closed",
    "feedback_fit",
    "feedback_table",
    "group",
    "hyperparams",
    "hyperparams_file",
    "imitate",
    "ENV_ID",
    "learning_curves",
    "reference_returns",
    "summary",
    "table",
    "train",
    "write",
]

#!/usr/bin/env bash
# Regenerates the README's "Learning against the reference": trains PPO and SAC with the
# hyperparameters of hyperparams.yml on the `train` preset in both constraint modes, then
# evaluates them beside rbf-coop, PID and passive on the held-out grid of the `realistic`
# preset, and plots an episode. Not part of CI (about 3 hours on a 2-core machine, most of it
# SAC's gradient steps).
#
#   baselines/scripts/learn_vs_reference.sh [OUT_DIR]    (default: runs/)
set -euo pipefail
out="${1:-runs}"
mkdir -p "$out"
cd "$out"
for mode in project penalize; do
  for algo in ppo sac; do
    [ -f "${algo}_${mode}/model.zip" ] && continue  # resume: keep finished runs
    python -m finstab train --algo "$algo" --config train --constraint "$mode" --out "${algo}_${mode}" \
      --no-progress > "${algo}_${mode}.log" 2>&1
  done
done
python -m finstab evaluate --policy rbf-coop pid passive ppo_project/model.zip sac_project/model.zip \
  --config realistic --episodes 2 --out eval_project | tee eval_project.log
python -m finstab evaluate --policy rbf-coop pid passive ppo_penalize/model.zip sac_penalize/model.zip \
  ppo_project/model.zip sac_project/model.zip --config realistic --constraint penalize --episodes 2 \
  --out eval_penalize | tee eval_penalize.log
python -m finstab plot --policy ppo_project/model.zip rbf-coop --config realistic --seed 1000000 \
  --window 0 100 --out plot_ppo_project.png --frames
python -m finstab plot --policy ppo_penalize/model.zip rbf-coop --config realistic --constraint penalize \
  --seed 1000000 --window 0 100 --out plot_ppo_penalize.png

#!/usr/bin/env bash
# Regenerates every figure of docs/ from the command that makes it (docs/pictures.md lists
# them). The reference-controller figures take a few minutes; the learned-policy figures need
# the RL runs of scripts/learn_vs_reference.sh (hours: pass their directory).
#   scripts/figures.sh            # demo, episode plots and frames, the paper's figures
#   scripts/figures.sh RUNS_DIR   # ... and the learning curves and learned-policy episodes
set -euo pipefail
cd "$(dirname "$0")/.."
python -m finstab demo --png docs/demo.png
python -m finstab plot --policy rbf-coop pid --config realistic --seed 0 --out docs/episode.png --frames
rm -f docs/episode_max_roll.png  # the third frame is not shown
python -m finstab reproduce --out docs/paper
if [ $# -ge 1 ]; then
  runs="$1"
  cp "$runs/learning_curves.png" docs/learning_curves.png
  cp "$runs/learning_curves_sensors.png" docs/learning_curves_sensors.png
  cp "$runs/plot_ppo_project.png" docs/learned_episode.png
  cp "$runs/plot_penalize.png" docs/learned_penalize.png
fi

#!/usr/bin/env bash
# Regenerates the README's "Learning against the reference": trains PPO and SAC with the
# hyperparameters of py-bindings/python/finstab/data/hyperparams/*.yml on the `train` preset in both constraint modes, then
# evaluates them beside rbf-coop, PID and passive on the held-out grid of the `realistic`
# preset (with the clairvoyant bound and each policy's share of the gap to it), plots the learning
# curves against the reference controllers and the bound, and an episode. Not part
# of CI (on a 2-core machine: PPO 3 min per mode; SAC about an hour per mode, the two modes in
# parallel, one torch thread each). With ray[rllib] installed (the `rllib` extra), also the
# RLlib PPO run of docs/learning.md ("PPO on Ray RLlib"; about 18 min), its evaluation beside
# the SB3 PPO and the two learning curves on one figure.
#
#   scripts/learn_vs_reference.sh [OUT_DIR]    (default: runs/)
set -euo pipefail
out="${1:-runs}"
mkdir -p "$out"
cd "$out"
run() {  # algo mode [torch threads]; keeps finished runs (resume after an interruption)
  [ -f "$1_$2/model.zip" ] && return 0
  rm -rf "$1_$2"
  OMP_NUM_THREADS="${3:-$(nproc)}" python -m finstab train --algo "$1" --config train --constraint "$2" --out "$1_$2" \
    --no-progress > "$1_$2.log" 2>&1
}
for mode in project penalize; do run ppo "$mode"; done
run sac project 1 & p1=$!
run sac penalize 1 & p2=$!
wait "$p1"; wait "$p2"
python -m finstab curves ppo_project sac_project ppo_penalize sac_penalize --out learning_curves.png \
  | tee curves.log
python -m finstab evaluate --policy rbf-coop pid passive ppo_project/model.zip sac_project/model.zip \
  --config realistic --episodes 2 --out eval_project | tee eval_project.log
python -m finstab evaluate --policy rbf-coop pid passive ppo_penalize/model.zip sac_penalize/model.zip \
  ppo_project/model.zip sac_project/model.zip --config realistic --constraint penalize --episodes 2 \
  --out eval_penalize | tee eval_penalize.log
if python -c "import ray.rllib" 2>/dev/null; then
  [ -f rllib_ppo_project/policy/policy.json ] || python -m finstab train --algo ppo --backend rllib --config train \
    --constraint project --out rllib_ppo_project --no-progress > rllib_ppo_project.log 2>&1
  python -m finstab curves ppo_project rllib_ppo_project --out learning_curves_rllib.png | tee curves_rllib.log
  python -m finstab evaluate --policy rbf-coop pid passive ppo_project/model.zip rllib_ppo_project/policy \
    --config realistic --episodes 2 --out eval_rllib | tee eval_rllib.log
fi
# Memory, preview and residual control (docs/learning.md): PPO with 16 past observations, with
# the 5 s wave preview, on top of rbf-coop (residual), preview + residual, and with the shield
# penalty; then the default sea with 256 wave components (the caveat); two runs at a
# time with one torch thread each (about 10 min a pair here), then the default sea's 16
# held-out episodes and the grid, every run beside the bound, and their curves.
configs="$(cd "$(dirname "$0")/.." && pwd)/py-bindings/python/finstab/experiments/configs"
run_cfg() {  # name config
  [ -f "$1/model.zip" ] && return 0
  rm -rf "$1"
  OMP_NUM_THREADS=1 python -m finstab train --algo ppo --config "$2" --out "$1" --no-progress > "$1.log" 2>&1
}
run_cfg ppo_history16 "$configs/history16.toml" & p1=$!
run_cfg ppo_residual "$configs/residual.toml" & p2=$!
wait "$p1"; wait "$p2"
run_cfg ppo_preview5 "$configs/preview5.toml" & p1=$!
run_cfg ppo_preview5_residual "$configs/preview5_residual.toml" & p2=$!
wait "$p1"; wait "$p2"
run_cfg ppo_shield "$configs/shield_weight.toml"
sensors="ppo_project/model.zip ppo_shield/model.zip ppo_history16/model.zip ppo_residual/model.zip ppo_preview5/model.zip ppo_preview5_residual/model.zip"
# shellcheck disable=SC2086
python -m finstab evaluate --policy pid $sensors --config realistic --grid default --episodes 16 \
  --out eval_sensors_default | tee eval_sensors_default.log
# shellcheck disable=SC2086
python -m finstab evaluate --policy pid $sensors --config realistic --episodes 2 --out eval_sensors \
  | tee eval_sensors.log
python -m finstab curves ppo_project ppo_shield ppo_history16 ppo_residual ppo_preview5 ppo_preview5_residual \
  --out learning_curves_sensors.png | tee curves_sensors.log
python -m finstab evaluate --policy ppo_project/model.zip ppo_preview5/model.zip ppo_shield/model.zip \
  --config "$configs/realistic256.toml" --grid default --episodes 16 --out eval_default_256 | tee eval_default_256.log
# The preview with a 128-128 network, 4 M steps; docs/learning.md reports its 2.4 M-step
# checkpoint (the run of the table was stopped there for time).
if [ ! -f ppo_preview5_wide/run.json ]; then
  OMP_NUM_THREADS=1 python -m finstab train --algo ppo --config "$configs/preview5.toml" --timesteps 4000000 \
    --hyperparams 'policy_kwargs=dict(log_std_init=-1.0, net_arch=dict(pi=[128, 128], vf=[128, 128]))' \
    --out ppo_preview5_wide --no-progress > ppo_preview5_wide.log 2>&1
fi
mkdir -p ppo_preview5_wide_2m4
cp ppo_preview5_wide/checkpoints/ppo_2400000_steps.zip ppo_preview5_wide_2m4/model.zip
cp ppo_preview5_wide/checkpoints/ppo_vecnormalize_2400000_steps.pkl ppo_preview5_wide_2m4/vecnormalize.pkl
python -m finstab evaluate --policy ppo_preview5_wide_2m4/model.zip ppo_preview5/model.zip \
  --config "$configs/realistic_preview5.toml" --grid default --episodes 16 --out eval_default_preview_wide \
  | tee eval_default_preview_wide.log
# What the wave preview misses (docs/learning.md, "What the wave preview misses"): the
# wave-preview policies on the default sea without the model uncertainty f; PPO with the
# preview of f too (what mpc sees; a linear learning-rate decay), with the wave preview and 4
# past observations (stopped at 1.65 M steps for time in the documented run), and
# RecurrentPPO without preview (1.6 M steps, under an hour).
python -m finstab evaluate --policy ppo_preview5_wide_2m4/model.zip ppo_preview5/model.zip \
  --config "$configs/realistic_preview5_no_uncertainty.toml" --grid default --episodes 16 \
  --out eval_default_no_uncertainty | tee eval_default_no_uncertainty.log
wide='policy_kwargs=dict(log_std_init=-1.0, net_arch=dict(pi=[128, 128], vf=[128, 128]))'
if [ ! -f ppo_preview5_unc_lin/model.zip ]; then
  OMP_NUM_THREADS=1 python -m finstab train --algo ppo --config "$configs/preview5_unc.toml" --timesteps 3000000 \
    --hyperparams "$wide" learning_rate=lin_3e-4 --out ppo_preview5_unc_lin --no-progress > ppo_preview5_unc_lin.log 2>&1 &
  p1=$!
fi
if [ ! -f ppo_lstm/model.zip ]; then
  OMP_NUM_THREADS=1 python -m finstab train --algo ppo_lstm --config train --timesteps 1600000 \
    --out ppo_lstm --no-progress > ppo_lstm.log 2>&1 &
  p2=$!
fi
wait ${p1:-} ${p2:-}
if [ ! -f ppo_preview5_hist4/model.zip ]; then
  OMP_NUM_THREADS=1 python -m finstab train --algo ppo --config "$configs/preview5_hist4.toml" --timesteps 3000000 \
    --hyperparams "$wide" --out ppo_preview5_hist4 --no-progress > ppo_preview5_hist4.log 2>&1
fi
python -m finstab evaluate --policy ppo_preview5_unc_lin/model.zip --grid default --episodes 16 \
  --out eval_default_preview_unc | tee eval_default_preview_unc.log
python -m finstab evaluate --policy ppo_preview5_unc_lin/model.zip --episodes 2 --out eval_preview_unc \
  | tee eval_preview_unc.log
python -m finstab evaluate --policy ppo_lstm/model.zip ppo_project/model.zip --grid default --episodes 16 \
  --out eval_default_lstm | tee eval_default_lstm.log
python -m finstab evaluate --policy ppo_lstm/model.zip --episodes 2 --out eval_lstm | tee eval_lstm.log
python -m finstab curves ppo_project ppo_lstm ppo_preview5 ppo_preview5_unc_lin \
  --references bound mpc mpc-wave rbf-coop pid passive --out learning_curves_memory.png | tee curves_memory.log
# Imitating mpc (docs/learning.md, "Imitating mpc: DAgger"): 4 rounds of 48 episodes of 60 s
# on the train preset, with the preview of the wave and of f, and with the wave preview alone
# (trained side by side, ~32 min each), then the default sea beside mpc itself.
imitate() {  # out config rounds; keeps a finished run; 48 episodes of 60 s per round, one core
  [ -f "$1/model.zip" ] && return 0
  rm -rf "$1"
  OMP_NUM_THREADS=1 RAYON_NUM_THREADS=1 python -m finstab imitate --config "$configs/$2" --episode-s 60 \
    --episodes 48 --rounds "$3" --out "$1" > "$1.log" 2>&1
}
both() {  # waits for two background jobs, then fails if either did
  local rc=0
  wait "$1" || rc=$?
  wait "$2" || rc=$?
  return "$rc"
}
imitate dagger_unc preview5_unc.toml 4 & p3=$!
imitate dagger_wave preview5.toml 4 & p4=$!
both "$p3" "$p4"
python -m finstab evaluate --policy dagger_unc/model.zip dagger_wave/model.zip mpc --grid default --episodes 16 \
  --out eval_default_dagger | tee eval_default_dagger.log
# The wave preview alone, and memory (docs/learning.md): mpc planning with f = 0; DAgger of
# mpc with the wave preview and 8 past observations, and with 32 past observations and no
# preview (5 rounds each, side by side, ~45 min each); the wave forecaster from 64 past
# observations folded into the 128-128 preview PPO (about a minute).
python -m finstab evaluate --policy mpc-wave mpc --grid default --episodes 16 --out eval_mpc_wave | tee eval_mpc_wave.log
imitate dagger_wave_hist8 preview5_hist8.toml 5 & p5=$!
imitate dagger_hist32 history32.toml 5 & p6=$!
both "$p5" "$p6"
OMP_NUM_THREADS=1 python -m finstab.experiments.forecast_fold ppo_preview5_wide_2m4 forecast64 | tee forecast64.log
python -m finstab evaluate --policy dagger_wave_hist8/model.zip dagger_hist32/model.zip forecast64/model.zip \
  --grid default --episodes 16 --out eval_default_memory | tee eval_default_memory.log
python -m finstab evaluate --policy forecast64/model.zip --episodes 2 --out eval_grid_forecast64 \
  | tee eval_grid_forecast64.log
# Imitating mpc-observer (docs/learning.md, "Imitating mpc-observer"): the controller without
# clairvoyance as the teacher of a policy with 6.4 s of memory and no preview, 8 rounds of 16
# whole episodes each, on the default sea and on the train preset's seas, each with exact and
# with realistic sensors (two side by side, ~30-47 min each), and on the train preset's seas
# with 32 episodes a round for 5 rounds (~22 min alone); then their evaluations with exact and
# with realistic sensors.
observer() {  # out config [episodes rounds]; keeps a finished run
  [ -f "$1/model.zip" ] && return 0
  rm -rf "$1"
  OMP_NUM_THREADS=1 python -m finstab imitate --config "$configs/$2" --expert mpc-observer --episodes "${3:-16}" \
    --rounds "${4:-8}" --out "$1" > "$1.log" 2>&1
}
observer dagger_observer realistic_history64.toml & p7=$!
observer dagger_observer_sensors sensors_realistic_history64.toml & p8=$!
both "$p7" "$p8"
observer dagger_observer_train history64.toml & p7=$!
observer dagger_observer_train_sensors sensors_history64.toml & p8=$!
both "$p7" "$p8"
observer dagger_observer_train_sensors32 sensors_history64.toml 32 5
# The same two with the sea's statistics in the observation (observation.sea_statistics: what
# the teacher knows of the sea), 32 episodes a round for 5 rounds, side by side (~40 min each).
observer dagger_observer_train_sea history64_sea.toml 32 5 & p7=$!
observer dagger_observer_train_sensors_sea sensors_history64_sea.toml 32 5 & p8=$!
both "$p7" "$p8"
observer dagger_observer_train_sensors_sea48 sensors_history64_sea.toml 48 5  # ~43 min
students="dagger_observer/model.zip dagger_observer_sensors/model.zip dagger_observer_train/model.zip"
students="$students dagger_observer_train_sensors/model.zip dagger_observer_train_sensors32/model.zip"
students="$students dagger_observer_train_sea/model.zip dagger_observer_train_sensors_sea/model.zip"
students="$students dagger_observer_train_sensors_sea48/model.zip"
for c in realistic sensors-realistic; do
  # shellcheck disable=SC2086
  python -m finstab evaluate --policy rbf-coop mpc-observer $students --config "$c" --grid default --episodes 16 \
    --out "eval_default_observer_$c" | tee "eval_default_observer_$c.log"
  # shellcheck disable=SC2086
  python -m finstab evaluate --policy rbf-coop $students --config "$c" --episodes 2 --no-bound \
    --out "eval_grid_observer_$c" | tee "eval_grid_observer_$c.log"
done
# What a real radar buys PPO: preview5.toml's run again with the radar's error.
run_cfg ppo_preview5_radar "$configs/preview5_radar.toml"
radar="ppo_preview5/model.zip ppo_preview5_radar/model.zip"
for c in realistic_preview5 realistic_preview5_radar; do
  # shellcheck disable=SC2086
  python -m finstab evaluate --policy $radar --config "$configs/$c.toml" --grid default --episodes 16 --no-bound \
    --out "eval_default_radar_$c" | tee "eval_default_radar_$c.log"
  # shellcheck disable=SC2086
  python -m finstab evaluate --policy $radar --config "$configs/$c.toml" --episodes 2 --no-bound \
    --out "eval_grid_radar_$c" | tee "eval_grid_radar_$c.log"
done
python -m finstab plot --policy ppo_project/model.zip rbf-coop --config realistic --seed 1000000 \
  --window 0 100 --out plot_ppo_project.png --frames
python -m finstab plot --policy ppo_penalize/model.zip ppo_project/model.zip rbf-coop --config realistic \
  --constraint penalize --seed 1000003 --window 150 180 --out plot_penalize.png

#!/usr/bin/env bash
# Regenerates the datasets and the results of the manual's "Offline RL" (docs/offline.md):
# Minari datasets of rbf-coop (clean and with exploration noise, the `train` preset) and of mpc
# (with its 5 s wave and uncertainty preview in the observation), d3rlpy's BC, TD3+BC and IQL
# trained on them (one torch thread each, two at a time; on mpc's logs with and without the
# preview), and the learned policies evaluated beside rbf-coop on the 16 held-out default-sea
# episodes and on the 96-episode grid. Not part of CI: about 2 h on a 2-core machine (the
# training), of which the datasets take 20 s (rbf-coop) and 20 min (mpc).
#
#   scripts/offline.sh [OUT_DIR]    (default: offline_runs/; finished runs are kept)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-offline_runs}"
mkdir -p "$out"
cd "$out"
export MINARI_DATASETS_PATH="$PWD/datasets"
dataset() {  # id, then the flags of `finstab dataset`
  [ -d "datasets/$1" ] && return 0
  python -m finstab dataset --id "$@" > "$(basename "$1").log" 2>&1
}
dataset finstab/rbf-coop-v0 --policy rbf-coop --config train --episodes 1000 --seed 0
dataset finstab/rbf-coop-noise0p2-v0 --policy rbf-coop --config train --episodes 1000 --seed 0 --noise 0.2
dataset finstab/mpc-preview5-v0 --policy mpc --config "$here/py-bindings/python/finstab/experiments/configs/preview5_unc.toml" \
  --episodes 100 --seed 0
offline() {  # run name, dataset id, then the flags of `finstab offline`
  [ -f "$1/policy.d3" ] && return 0
  OMP_NUM_THREADS=1 python -m finstab offline --out "$1" --dataset "$2" "${@:3}" > "$1.log" 2>&1
}
offline td3bc_rbf finstab/rbf-coop-v0 --algo td3+bc --steps 60000 & a=$!
offline bc_rbf finstab/rbf-coop-v0 --algo bc --steps 20000 & b=$!
wait "$b"
offline bc_mpc_preview finstab/mpc-preview5-v0 --algo bc --steps 20000
offline bc_mpc_plain finstab/mpc-preview5-v0 --algo bc --steps 20000 --observation plain
wait "$a"
offline td3bc_rbf_noise finstab/rbf-coop-noise0p2-v0 --algo td3+bc --steps 60000 & a=$!
offline td3bc_mpc_preview finstab/mpc-preview5-v0 --algo td3+bc --steps 40000 & b=$!
wait "$a"; wait "$b"
offline td3bc_mpc_plain finstab/mpc-preview5-v0 --algo td3+bc --steps 40000 --observation plain
offline iql_rbf finstab/rbf-coop-v0 --algo iql --steps 40000 & a=$!
offline iql_rbf_noise finstab/rbf-coop-noise0p2-v0 --algo iql --steps 40000 & b=$!
wait "$a"; wait "$b"
policies=(rbf-coop pid {bc_rbf,td3bc_rbf,td3bc_rbf_noise,iql_rbf,iql_rbf_noise,bc_mpc_plain,td3bc_mpc_plain,bc_mpc_preview,td3bc_mpc_preview}/policy.d3)
python -m finstab evaluate --policy "${policies[@]}" --grid default --episodes 16 --no-bound --out eval_default \
  | tee eval_default.log
python -m finstab evaluate --policy "${policies[@]}" --episodes 2 --no-bound --out eval_grid | tee eval_grid.log

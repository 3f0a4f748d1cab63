#!/usr/bin/env bash
# Grasping with demonstrations (issue 57): the paper's BC + DAPG against its controls, side by side, Adroit, 8192 envs,
# seed 0, from scratch. PAIRS holds make_demos.py's replayed pairs as OBS/<object>.npz folders, one per observation
# preset (`python train/make_demos.py --replay --obs OBS --out DIR`: DIR/pairs), carried to the machine (demo pairs
# derive from GRAB: they stay out of git): with the tree (.device_ckpt/grasp_pairs), or copied to /tmp by an earlier
# call when they do not fit beside it. Arms: DexRep with DAPG, PPO alone (no demos) and BC alone; DexRep with DAPG on
# the demos and their noisy copies (dexrep_copies: make_demos.py --copies), Hand2obj and pGlo with DAPG, where those
# pairs are there.
#   bash tools/device/windows/grasp_dapg.sh MINUTES PAIRS      # e.g. PAIRS=/tmp/grasp_pairs; then collect
set -euo pipefail
m=${1:?minutes of training per arm}
pairs=${2:?folder of OBS/ folders of demo pairs}
[ -d "$pairs/dexrep" ] || { echo "grasp_dapg.sh: no $pairs/dexrep (make_demos.py --replay --obs dexrep)"; exit 2; }
# a path in the tree resolves in arms.sh's copy of it (which the next call's tree does not replace); /tmp/... stays
g="--task grasp --num_envs 8192 --seed 0"
arms=(G_dapg_dexrep "$g --obs dexrep --preset dapg --demos $pairs/dexrep"
      G_ppo_dexrep "$g --obs dexrep --preset ppo"
      G_bc_dexrep "$g --obs dexrep --preset bc --demos $pairs/dexrep --max_iterations 1")
[ -d "$pairs/dexrep_copies" ] && arms+=(G_dapg_dexrep_copies "$g --obs dexrep --preset dapg --demos $pairs/dexrep_copies")
for obs in hand2obj pglo; do
  [ -d "$pairs/$obs" ] && arms+=("G_dapg_$obs" "$g --obs $obs --preset dapg --demos $pairs/$obs")
done
bash tools/device/arms.sh start "$m" "${arms[@]}"

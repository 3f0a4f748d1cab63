#!/usr/bin/env bash
# The runs to the paper's budget (issue 52, deliverable 3) on the default task and preset, side by side, one arm per
# OBS:SEED (named <obs>_seed<seed>). An arm whose RESUME_DIR/<name>/ holds a checkpoint (model_N.pt; the slim copies
# kept in train/runs/reorient/, which travel with the tree) continues it in a new run folder that names the
# checkpoint it continues; the others start from scratch. More arms can join later with arms.sh add. EXTRA holds
# more run.py words for every arm (EXTRA="--set env.step_graph=True").
#   bash tools/device/windows/reorient_seeds.sh MINUTES RESUME_DIR|- OBS:SEED [OBS:SEED ...]
#   e.g. bash tools/device/windows/reorient_seeds.sh 21 train/runs/reorient dexrep:0 base:0 dexrep:1
set -euo pipefail
m=${1:?minutes of training per arm}
resume=${2:?RESUME_DIR or -}
shift 2
[ $# -ge 1 ] || { echo "reorient_seeds.sh: name at least one OBS:SEED arm"; exit 2; }
arms=()
for arm in "$@"; do
  obs=${arm%%:*} seed=${arm##*:} name="${arm%%:*}_seed${arm##*:}"
  r=""
  if [ "$resume" != - ]; then
    ckpt=$(ls -v "$resume/$name"/model_*.pt 2>/dev/null | tail -1)
    [ -n "$ckpt" ] && r="--resume $ckpt"
  fi
  arms+=("$name" "--obs $obs --seed $seed --max_iterations 100000 $r ${EXTRA:-}")
done
bash tools/device/arms.sh start "$m" "${arms[@]}"

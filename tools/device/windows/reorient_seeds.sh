#!/usr/bin/env bash
# The runs to the paper's budget (issue 52, deliverable 3) on the default task and preset, side by side, one arm per
# OBS:SEED. An arm starts from scratch as <obs>_seed<seed>, unless RESUME_DIR holds a segment of it (a folder
# <obs>_seed<seed> or <obs>_seed<seed>_from<N> with model_<M>.pt checkpoints, full or slim): then it continues the
# newest checkpoint of those as <obs>_seed<seed>_from<M>, so the segments can be kept side by side and
# train/plot_curves.py joins them. More arms can join later with arms.sh add. EXTRA holds more run.py words for every
# arm (EXTRA="--set env.step_graph=True"). TASK=reorient_real trains the real-size row instead: its arms and segments
# are named real_<obs>_seed<seed>[_from<M>].
#   bash tools/device/windows/reorient_seeds.sh MINUTES RESUME_DIR|- OBS:SEED [OBS:SEED ...]
#   e.g. bash tools/device/windows/reorient_seeds.sh 21 /tmp/ckpt dexrep:0 base:0 dexrep:1
set -euo pipefail
m=${1:?minutes of training per arm}
resume=${2:?RESUME_DIR or -}
shift 2
[ $# -ge 1 ] || { echo "reorient_seeds.sh: name at least one OBS:SEED arm"; exit 2; }
arms=()
for arm in "$@"; do
  obs=${arm%%:*} seed=${arm##*:} name="${arm%%:*}_seed${arm##*:}"
  [ "${TASK:-reorient}" = reorient ] || name="${TASK#reorient_}_$name"
  r=""
  if [ "$resume" != - ]; then
    # the newest checkpoint over the arm's segments, by iteration
    ckpt=$(for f in "$resume/$name"/model_*.pt "$resume/${name}_from"*/model_*.pt; do
      if [ -f "$f" ]; then i=${f##*/model_}; echo "${i%.pt} $f"; fi
    done | sort -n | tail -1 | cut -d' ' -f2-)
    if [ -n "$ckpt" ]; then
      r="--resume $ckpt"
      i=${ckpt##*/model_}
      name="${name}_from${i%.pt}"
    fi
  fi
  arms+=("$name" "--task ${TASK:-reorient} --num_envs 8192 --obs $obs --seed $seed --max_iterations 100000 $r ${EXTRA:-}")
done
bash tools/device/arms.sh start "$m" "${arms[@]}"

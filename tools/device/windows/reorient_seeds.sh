#!/usr/bin/env bash
# The runs to the paper's budget (issue 52, deliverable 3): DexRep and Base on the default task, one seed per arm,
# side by side; each later window resumes them from the slim copies the last window kept (RESUME_DIR/<name>/model_N.pt,
# carried in an ignored folder), in new run folders that name the checkpoint they continue.
#   bash tools/device/windows/reorient_seeds.sh MINUTES SEED [RESUME_DIR]
set -euo pipefail
m=${1:?minutes of training per arm}
seed=${2:?seed}
resume=${3:-}
args() {  # name obs
  local r=""
  if [ -n "$resume" ]; then
    ckpt=$(ls -v "$resume/$1"/model_*.pt 2>/dev/null | tail -1)
    [ -n "$ckpt" ] && r="--resume $ckpt"
  fi
  echo "--obs $2 --seed $seed --max_iterations 100000 $r"
}
bash tools/device/arms.sh start "$m" "dexrep_seed$seed" "$(args "dexrep_seed$seed" dexrep)" \
  "base_seed$seed" "$(args "base_seed$seed" base)"

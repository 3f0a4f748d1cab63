#!/usr/bin/env bash
# The partial-cloud student of a trained full-cloud reorientation policy: rsl-rl's distillation with the teacher
# TEACHER (a checkpoint in this tree with its run_config.json beside it, e.g. the slim copy of the dexrep_seed0 run in
# train/runs/reorient/), the student on prop + DexRep of one depth camera per env (--obs dexrep_partial), one arm per
# SEED (named dagger_seed<seed>; default 0). EXTRA holds more run.py words for every arm (EXTRA="--set
# env.camera.bvh=True env.camera.localgeo=partial"). Evaluate the collected checkpoints with train/eval.py.
#   bash tools/device/windows/reorient_dagger.sh MINUTES TEACHER [SEED ...]
#   e.g. bash tools/device/windows/reorient_dagger.sh 20 train/runs/reorient/dexrep_seed0/model_4999.pt 0 1
set -euo pipefail
m=${1:?minutes of training per arm}
teacher=${2:?TEACHER checkpoint (model_N.pt with run_config.json beside it)}
shift 2
[ -f "$teacher" ] || { echo "reorient_dagger.sh: no teacher checkpoint $teacher"; exit 2; }
[ -f "$(dirname "$teacher")/run_config.json" ] || { echo "reorient_dagger.sh: no run_config.json beside $teacher"; exit 2; }
seeds=("$@")
[ ${#seeds[@]} -ge 1 ] || seeds=(0)
arms=()
for seed in "${seeds[@]}"; do
  arms+=("dagger_seed$seed" "--obs dexrep_partial --teacher $teacher --seed $seed --max_iterations 100000 ${EXTRA:-}")
done
bash tools/device/arms.sh start "$m" "${arms[@]}"

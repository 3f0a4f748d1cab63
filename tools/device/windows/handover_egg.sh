#!/usr/bin/env bash
# The handover's known-good check: --task handover_egg (Bi-DexHands' ShadowHandOver as this env: the OpenAI egg, their
# reward, resets, success test and PPO, 2048 envs, Base observations), one arm per seed side by side, each up to the
# published run's 6500 iterations (106 M env-steps). Their curve (10 seeds): mean episode return 2.6 / 16.1 / 27.1 /
# 30.8 at 1 / 8 / 32 / 106 M env-steps.
#   bash tools/device/windows/handover_egg.sh MINUTES [SEED ...]      # after staging; seeds 0 1 2 unless named
#   bash tools/device/arms.sh collect 300                             # then, here, beside the published points:
#   python train/plot_curves.py DIR/egg_seed* --reference bidexhands_handover --at 1,8,32,106 --out egg.png
set -euo pipefail
m=${1:?minutes of training per arm}
shift
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
arms=()
for s in "${seeds[@]}"; do
  [[ $s =~ ^[0-9]+$ ]] || { echo "handover_egg.sh: seeds are whole numbers, got '$s'"; exit 2; }
  arms+=("egg_seed$s" "--task handover_egg --seed $s --max_iterations 6500")
done
bash tools/device/arms.sh start "$m" "${arms[@]}"

#!/usr/bin/env bash
# Allegro in-hand reorientation (issue 58): the default task with the palm-up Allegro hand, DexRep and Base, seed 0,
# 8192 envs, side by side.
#   bash tools/device/windows/allegro_reorient.sh MINUTES        # after staging; then arms.sh collect
set -euo pipefail
m=${1:?minutes of training per arm}
bash tools/device/arms.sh start "$m" \
  allegro_dexrep "--task reorient --hand allegro --obs dexrep" \
  allegro_base "--task reorient --hand allegro --obs base"

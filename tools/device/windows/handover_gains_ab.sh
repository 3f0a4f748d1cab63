#!/usr/bin/env bash
# Which drive gains let the handover learn (issue 55, deliverable 1): Dual DexRep, 4096 envs, seed 0, from scratch;
# Isaac Lab's Newton Shadow reorientation gains (the default) against its Newton handover finger gains (20 / 2), and
# a stiffer wrist with them.
#   bash tools/device/windows/handover_gains_ab.sh MINUTES        # after staging; then arms.sh collect
set -euo pipefail
m=${1:?minutes of training per arm}
fingers="env.scene.hands.0.drive.finger_stiffness=20.0 env.scene.hands.0.drive.finger_damping=2.0"
fingers="$fingers env.scene.hands.1.drive.finger_stiffness=20.0 env.scene.hands.1.drive.finger_damping=2.0"
wrist="env.scene.hands.0.drive.wrist_stiffness=20.0 env.scene.hands.0.drive.wrist_damping=2.0"
wrist="$wrist env.scene.hands.1.drive.wrist_stiffness=20.0 env.scene.hands.1.drive.wrist_damping=2.0"
bash tools/device/arms.sh start "$m" \
  H0_default "--task handover --num_envs 4096 --obs dual" \
  H1_fingers20 "--task handover --num_envs 4096 --obs dual --set $fingers" \
  H2_fingers20_wrist20 "--task handover --num_envs 4096 --obs dual --set $fingers $wrist"

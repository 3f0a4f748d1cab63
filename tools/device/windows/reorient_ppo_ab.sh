#!/usr/bin/env bash
# Which parts of the isaaclab PPO preset make the reorientation learn (issue 52, deliverable 1): the default task,
# DexRep, 8192 envs, seed 0, from scratch, six arms side by side on one card, each reverting one part to the authors'.
#   bash tools/device/windows/reorient_ppo_ab.sh MINUTES        # after staging; then arms.sh collect
set -euo pipefail
m=${1:?minutes of training per arm}
bash tools/device/arms.sh start "$m" \
  P0_isaaclab "--obs dexrep" \
  P1_no_obs_norm "--obs dexrep --set agent.actor.obs_normalization=False agent.critic.obs_normalization=False" \
  P2_gamma096 "--obs dexrep --set agent.algorithm.gamma=0.96" \
  P3_no_entropy "--obs dexrep --set agent.algorithm.entropy_coef=0.0" \
  P4_8_steps "--obs dexrep --set agent.num_steps_per_env=8" \
  P5_authors_value_loss "--obs dexrep --set agent.algorithm.use_clipped_value_loss=False agent.algorithm.value_loss_coef=2.0"

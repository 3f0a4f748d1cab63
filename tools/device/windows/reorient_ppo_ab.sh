#!/usr/bin/env bash
# Which parts of the isaaclab PPO preset make the reorientation learn (issue 52, deliverable 1): the default task,
# DexRep, 8192 envs, seed 0, from scratch, six arms side by side on one card, each ablation reverting one part to the
# authors'. With LONG_MINUTES the isaaclab arm is the DexRep seed-0 run to the paper's budget (named dexrep_seed0, so
# that windows/reorient_seeds.sh resumes it) and trains on after the ablations end.
#   bash tools/device/windows/reorient_ppo_ab.sh MINUTES [LONG_MINUTES]     # after staging; then arms.sh collect
#   later, once memory allows: bash tools/device/arms.sh add LONG_MINUTES base_seed0 "--obs base --seed 0 ..."
set -euo pipefail
m=${1:?minutes of training per ablation arm}
long=${2:-}
if [ -n "$long" ]; then
  first=(dexrep_seed0 "--obs dexrep --seed 0 --max_iterations 100000 --minutes $long")
else
  first=(P0_isaaclab "--obs dexrep")
fi
bash tools/device/arms.sh start "$m" "${first[@]}" \
  P1_no_obs_norm "--obs dexrep --set agent.actor.obs_normalization=False agent.critic.obs_normalization=False" \
  P2_gamma096 "--obs dexrep --set agent.algorithm.gamma=0.96" \
  P3_no_entropy "--obs dexrep --set agent.algorithm.entropy_coef=0.0" \
  P4_8_steps "--obs dexrep --set agent.num_steps_per_env=8" \
  P5_authors_value_loss "--obs dexrep --set agent.algorithm.use_clipped_value_loss=False agent.algorithm.value_loss_coef=2.0"

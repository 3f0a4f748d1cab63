#!/usr/bin/env bash
# Training throughput of one run alone on the card (issue 52, deliverable 5): DexRep on the default task and preset,
# eager, then with the whole control step as one CUDA graph, then that with torch.compile'd actor and critic, each
# alone for MINUTES of training with env.time_parts (the progress log's "parts" lines: each part of the env step,
# the time between steps, the update). One call of about 3 x (MINUTES + 1.5) minutes; the runs come back in
# $OUT/arms.tgz.N.
#   bash tools/device/windows/reorient_throughput.sh MINUTES
set -euo pipefail
m=${1:?minutes of training per run}
a=tools/device/arms.sh
bash $a start "$m" T_eager "--obs dexrep --seed 0 --set env.time_parts=True"
bash $a collect 600 >/dev/null
bash $a add "$m" T_step_graph "--obs dexrep --seed 0 --set env.time_parts=True env.step_graph=True"
bash $a collect 600 >/dev/null
bash $a add "$m" T_compile "--obs dexrep --seed 0 --set env.time_parts=True env.step_graph=True agent.torch_compile_mode=default"
bash $a collect 600
for run in /tmp/arms/T_*/; do
  echo "== $(basename "$run"): median env-steps/s $(grep '^it ' "$run/train.log" | awk '{print $4}' | sort -n \
    | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}') over $(grep -c '^it ' "$run/train.log") iterations"
  grep '^parts ' "$run/train.log" | tail -n 2
done

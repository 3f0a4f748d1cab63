#!/usr/bin/env bash
# Training throughput of one run alone on the card (issue 52, deliverable 5): DexRep on the default task and preset,
# one run per VARIANT, one after the other, each alone for MINUTES of training with env.time_parts (the progress
# log's "parts" lines: each part of the env step, the time between steps, the update). Variants: eager; step_graph
# (the whole control step as one CUDA graph); compile (step_graph and torch.compile'd actor and critic). One call of
# about N x (MINUTES + 1.5) minutes; the runs come back in $OUT/arms.tgz.N.
#   bash tools/device/windows/reorient_throughput.sh MINUTES [VARIANT ...]     (default: all three)
set -euo pipefail
m=${1:?minutes of training per run}
shift
variants=("$@")
[ ${#variants[@]} -gt 0 ] || variants=(eager step_graph compile)
a=tools/device/arms.sh
verb=start
for v in "${variants[@]}"; do
  case $v in
  eager) extra="" ;;
  step_graph) extra="env.step_graph=True" ;;
  compile) extra="env.step_graph=True agent.torch_compile_mode=default" ;;
  *) echo "reorient_throughput.sh: unknown variant $v (eager, step_graph, compile)"; exit 2 ;;
  esac
  bash $a $verb "$m" "T_$v" "--obs dexrep --seed 0 --set env.time_parts=True $extra"
  verb=add
  bash $a collect 600 >/dev/null
done
bash $a collect 0
for run in /tmp/arms/T_*/; do
  echo "== $(basename "$run"): median env-steps/s $(grep '^it ' "$run/train.log" | awk '{print $4}' | sort -n \
    | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}') over $(grep -c '^it ' "$run/train.log") iterations"
  grep '^parts ' "$run/train.log" | tail -n 2
done

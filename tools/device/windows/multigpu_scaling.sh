#!/usr/bin/env bash
# Training throughput against the number of GPUs (train/run.py --distributed under torchrun): DexRep on the default
# task and preset, 8192 envs per GPU, one run of MINUTES of training for each GPU count in turn (1 2 4 8 by default,
# those the machine has), all on one multi-GPU machine. Staged as every window (tools/device/README.md, steps 1-2).
#   bash tools/device/windows/multigpu_scaling.sh start MINUTES [COUNTS]   # e.g. start 3 "1 2 4 8"; returns at once
#   bash tools/device/arms.sh collect 300                                  # every five minutes, until all have ended
#   bash tools/device/windows/multigpu_scaling.sh report                   # the table (also in $OUT/scaling.md)
# Each count is a run folder /tmp/arms/G<N> (train.log, run_config.json, events; arms.sh collect returns them). Rank
# 0's progress line gives the env-steps/s summed over the ranks; report takes each run's median over its iterations
# after the first 5 (the first iterations include warm-up), and the speed-up and per-GPU efficiency against the
# 1-GPU run of the same window. The runs go one after the other (never two at once), about MINUTES + 2 minutes each.
set -euo pipefail
a=tools/device/arms.sh
arms=/tmp/arms
out=${OUT:-/tmp/out}
# NVLink multicast stays off on the lent machines (tools/device/README.md): NCCL, PyTorch and NVSHMEM
export NCCL_NVLS_ENABLE=0 TORCH_SYMM_MEM_DISABLE_MULTICAST=1 NVSHMEM_DISABLE_NVLS=1
case "${1:-}" in
start)
  m=${2:?minutes of training per GPU count}
  gpus=$(nvidia-smi -L | wc -l)
  counts=()
  for n in ${3:-1 2 4 8}; do [ "$n" -le "$gpus" ] && counts+=("$n"); done
  [ ${#counts[@]} -gt 0 ] || { echo "multigpu_scaling.sh: $gpus GPU(s) here, none of the counts '${3:-}' fits"; exit 2; }
  bash $a start "$m"  # installs this tree (no arms)
  chain=""
  for n in "${counts[@]}"; do
    run=$arms/G$n
    [ -e "$run" ] && { echo "G$n: $run exists (a scaling run of this count ran on this machine)"; exit 2; }
    mkdir -p "$run"  # arms.sh collect waits for every folder without an exit_code
    chain+="python3 -m torch.distributed.run --standalone --nproc_per_node=$n train/run.py --task reorient \
--num_envs 8192 --obs dexrep --seed 0 --minutes $m --distributed --log_dir $run >$run/train.log 2>&1; \
echo \$? >$run/exit_code; "
  done
  (cd /tmp/arms_tree && PYTHONPATH=/tmp/arms_pkg:/tmp/site PYTHONUNBUFFERED=1 DEXREP_ASSETS=/tmp/arms_tree/assets_usd \
    WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp_cache} setsid nohup bash -c "$chain" </dev/null >/dev/null 2>&1 &)
  echo "started, one after the other: ${counts[*]} GPU(s), $m minutes each, 8192 envs per GPU" ;;
report)
  mkdir -p "$out"
  {
    echo "| GPUs | envs | iterations | median env-steps/s (sum over GPUs) | speed-up | per-GPU efficiency |"
    echo "|---:|---:|---:|---:|---:|---:|"
    base=""
    for run in $(ls -d $arms/G* 2>/dev/null | sort -t G -k2 -n); do
      n=${run##*/G}
      [ -f "$run/train.log" ] || continue
      rates=$(grep '^it ' "$run/train.log" | awk 'NR > 5 {print $4}' | sort -n)
      count=$(echo "$rates" | grep -c . || true)
      [ "$count" -gt 0 ] || { echo "| $n | $((8192 * n)) | 0 | – | – | – |"; continue; }
      median=$(echo "$rates" | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}')
      [ "$n" = 1 ] && base=$median
      if [ -n "$base" ]; then
        echo "| $n | $((8192 * n)) | $count | $median | $(awk -v a="$median" -v b="$base" 'BEGIN {printf "%.2f", a/b}') |" \
          "$(awk -v a="$median" -v b="$base" -v n="$n" 'BEGIN {printf "%.2f", a/b/n}') |"
      else
        echo "| $n | $((8192 * n)) | $count | $median | – | – |"
      fi
    done
    nvidia-smi --query-gpu=name --format=csv,noheader | sort | uniq -c | sed 's/^ */cards: /'
    git log -1 --format='commit %h' 2>/dev/null || true
  } | tee "$out/scaling.md" ;;
*)
  echo "multigpu_scaling.sh start MINUTES [COUNTS] | report"; exit 2 ;;
esac

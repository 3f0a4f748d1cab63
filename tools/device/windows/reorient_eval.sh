#!/usr/bin/env bash
# Evaluation of training arms (issue 52, deliverable 3) on the machine that trained them: the newest checkpoint of
# each NAMEd arm (/tmp/arms/NAME, after arms.sh), on the seen (train) and unseen (test) objects, EPISODES per object
# (eval seed 1000), JOBS evaluations at a time on the card. Each comes back as $OUT/eval_NAME_<iteration>/eval.json
# and eval.md; one line per run and split is printed.
#   bash tools/device/windows/reorient_eval.sh EPISODES JOBS NAME [NAME ...]
set -euo pipefail
episodes=${1:?episodes per object} jobs=${2:?evaluations at a time}
shift 2
[ $# -ge 1 ] || { echo "reorient_eval.sh: name at least one arm (a folder of /tmp/arms)"; exit 2; }
[ -d /tmp/arms_pkg ] || { echo "reorient_eval.sh: nothing installed on this machine: arms.sh start first"; exit 3; }
out=${OUT:-/tmp/out}
mkdir -p "$out"
export PYTHONPATH=/tmp/arms_pkg:/tmp/site PYTHONUNBUFFERED=1 WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp_cache}
export DEXREP_ASSETS=/tmp/arms_tree/assets_usd
for name in "$@"; do
  ckpt=$(ls -v /tmp/arms/"$name"/model_*.pt 2>/dev/null | tail -1 || true)
  [ -n "$ckpt" ] || { echo "== $name: no checkpoint in /tmp/arms/$name" >&2; continue; }
  i=${ckpt##*/model_}
  echo "$ckpt $out/eval_${name}_${i%.pt}"
done | (cd /tmp/arms_tree && xargs -P "$jobs" -L 1 sh -c 'python3 train/eval.py --checkpoint "$0" \
  --episodes_per_object '"$episodes"' --splits train,test --out "$1" >"$1.log" 2>&1 || echo "== $0: eval failed: $(tail -n 1 "$1.log")"')
for f in "$out"/eval_*/eval.md; do
  if [ -f "$f" ]; then grep -E '^\| (train|test) ' "$f" | sed "s#^#$(basename "$(dirname "$f")") #"; fi
done

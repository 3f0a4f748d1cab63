#!/usr/bin/env bash
# Run here, not on the GPU machine. A device call carries the working tree and its carried paths, 64 MiB in all;
# the bundle parts are 58 MiB each, so the staging calls need a tree of a few MiB:
#   bash tools/device/tree.sh hide [PATH ...]   # moves the large folders (or the PATHs) to /tmp/dexrep_hidden
#   bash tools/device/tree.sh restore           # puts them back (run it before anything else touches the tree)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
stash=/tmp/dexrep_hidden
case "${1:-}" in
hide)
  [ -e "$stash" ] && { echo "tree.sh: $stash exists: restore first"; exit 2; }
  shift
  paths=("$@")
  [ ${#paths[@]} -gt 0 ] || paths=(assets_usd dexrep_warp/weights train/runs docs/curves)
  mkdir -p "$stash"
  for p in "${paths[@]}"; do
    [ -e "$p" ] || continue
    mkdir -p "$stash/$(dirname "$p")"
    mv "$p" "$stash/$p"
    echo "$p" >>"$stash/.hidden"
  done
  echo "tree: $(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1) bytes tracked and present" ;;
restore)
  [ -f "$stash/.hidden" ] && while read -r p; do mv "$stash/$p" "$p"; done <"$stash/.hidden"
  rm -rf "$stash"
  git status --short | head ;;
*)
  echo "tree.sh hide [PATH ...] | restore"; exit 2 ;;
esac

#!/usr/bin/env bash
# Run here, not on the GPU machine. A device call carries the working tree and its carried paths, 64 MiB in all;
# the bundle parts are 58 MiB each, so the staging calls need a tree of a few MiB:
#   bash tools/device/tree.sh hide      # moves the large tracked folders to /tmp/dexrep_hidden
#   bash tools/device/tree.sh restore   # puts them back (run it before anything else touches the tree)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
big=(assets_usd dexrep_warp/weights train/runs docs/curves)
stash=/tmp/dexrep_hidden
case "${1:-}" in
hide)
  [ -e "$stash" ] && { echo "tree.sh: $stash exists: restore first"; exit 2; }
  for p in "${big[@]}"; do [ -e "$p" ] || continue; mkdir -p "$stash/$(dirname "$p")"; mv "$p" "$stash/$p"; done
  echo "tree: $(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1) bytes tracked and present" ;;
restore)
  for p in "${big[@]}"; do [ -e "$stash/$p" ] && mv "$stash/$p" "$p"; done
  rm -rf "$stash"
  git status --short | head ;;
*)
  echo "tree.sh hide | restore"; exit 2 ;;
esac

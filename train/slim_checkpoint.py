"""Copy a PPO checkpoint without its optimizer state: a third of the size, for keeping a run in the repo.

    python train/slim_checkpoint.py logs/reorient/dexrep_seed0/model_721.pt train/runs/reorient/dexrep_seed0/

Writes DST/model_N.pt (actor, critic, iteration, infos; earlier model_*.pt there are removed) and copies
run_config.json and the TensorBoard event files beside it, so that ``run.py --resume DST/model_N.pt`` continues the
run and its curve on a fresh checkout (Adam's moments start afresh; run.py says so).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import torch


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        raise SystemExit("usage: python train/slim_checkpoint.py SRC/model_N.pt DST_DIR")
    src, dst = Path(argv[0]), Path(argv[1])
    if not src.is_file() or not (src.parent / "run_config.json").is_file():
        raise SystemExit(f"slim_checkpoint: {src} is not a checkpoint with a run_config.json beside it")
    saved = torch.load(src, map_location="cpu", weights_only=False)
    dst.mkdir(parents=True, exist_ok=True)
    for old in dst.glob("model_*.pt"):  # a kept run is its newest checkpoint: the tree (and each carry) stays small
        if old.name != src.name:
            old.unlink()
    torch.save({k: v for k, v in saved.items() if "optimizer" not in k}, dst / src.name)
    for f in [src.parent / "run_config.json", *src.parent.glob("events.out.tfevents.*")]:
        shutil.copy2(f, dst / f.name)
    mb = (dst / src.name).stat().st_size / 2**20
    print(f"wrote {dst / src.name} ({mb:.1f} MiB, iteration {saved['iter']}) with run_config.json and the events")


if __name__ == "__main__":
    main()

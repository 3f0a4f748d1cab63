"""Copy a checkpoint without its optimizer state (a third of the size), with its run_config.json and curves.

    python train/slim_checkpoint.py logs/reorient/RUN/model_721.pt kept/reorient_dexrep_seed0/

Writes DST/model_N.pt (actor, critic, iteration, infos; written atomically) and copies run_config.json and the
TensorBoard event files beside it, so that ``eval.py`` evaluates it and ``run.py --resume DST/model_N.pt`` continues
it (Adam's moments start afresh; run.py says so). DST may already hold copies of the same run; a DST that holds
another run is refused.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import torch

from dexrep_warp.cli import checked_main
from dexrep_warp.runs import RUN_CONFIG, RunError, read_checkpoint, read_run_config


def main(argv=None):
    return checked_main("slim_checkpoint.py", slim, argv)


def slim(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        raise ValueError("usage: python train/slim_checkpoint.py SRC/model_N.pt DST_DIR")
    src, dst = Path(argv[0]), Path(argv[1])
    saved = read_checkpoint(src, "SRC")
    read_run_config(src, "SRC")
    theirs = dst / RUN_CONFIG
    if theirs.is_file() and theirs.read_bytes() != (src.parent / RUN_CONFIG).read_bytes():
        raise RunError(f"DST {dst}: holds another run ({RUN_CONFIG} differs); pick a new folder")
    if dst.exists() and not dst.is_dir():
        raise RunError(f"DST {dst}: is a file; give a folder")
    dst.mkdir(parents=True, exist_ok=True)
    tmp = dst / f"{src.name}.tmp"
    torch.save({k: v for k, v in saved.items() if "optimizer" not in k}, tmp)
    os.replace(tmp, dst / src.name)
    for f in [src.parent / RUN_CONFIG, *src.parent.glob("events.out.tfevents.*")]:
        shutil.copy2(f, dst / f.name)
    mb = (dst / src.name).stat().st_size / 2**20
    print(f"wrote {dst / src.name} ({mb:.1f} MiB, iteration {saved['iter']}) with {RUN_CONFIG} and the events")


if __name__ == "__main__":
    main()

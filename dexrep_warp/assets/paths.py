"""Output paths of the converters (robot_usd, objects), checked before any work is done."""

from __future__ import annotations

import os
from pathlib import Path

USD_EXTENSIONS = (".usda", ".usdc", ".usd")  # what Usd.Stage.CreateNew writes (.usdz is a read-only package)


def check_usd_out_path(out_path: str | os.PathLike, example: str) -> Path:
    """The output path, or a one-line ValueError naming it and the fix (``example``: a file name to suggest)."""
    out = Path(out_path)
    if out.suffix.lower() not in USD_EXTENSIONS:
        raise ValueError(f"out_path: {out} must end in .usda, .usdc or .usd (USD text, binary, or either)")
    if out.is_dir():
        raise ValueError(f"out_path: {out} is a directory; name a file in it, e.g. {out / example}")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"out_path: cannot create {out}: {parent} is a file, not a folder")
    return out

"""What every command-line script shares: bad input is one line on stderr and exit code 2, never a traceback.

    def main(argv=None):
        return checked_main("bench_env.py", run, argv)     # run(argv) raises ValueError for bad input

``DEXREP_TRACEBACK=1`` shows the traceback instead (for developers).
"""

from __future__ import annotations

import math
import os
import sys


def checked_main(prog: str, fn, argv=None):
    """``fn(argv)``, with a ValueError (ConfigError, RunError, ...) turned into ``prog: message`` and exit code 2."""
    try:
        return fn(argv)
    except ValueError as e:
        if os.environ.get("DEXREP_TRACEBACK"):
            raise
        fail(prog, (str(e).splitlines() or [type(e).__name__])[0])


def fail(prog: str, message: str) -> None:
    print(f"{prog}: {message}", file=sys.stderr)
    sys.exit(2)


def at_least(flag: str, value, low):
    """``value`` if it is at least ``low``, else a ValueError naming the flag."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= low):
        raise ValueError(f"{flag} {value}: give a number >= {low}")
    return value


def positive(flag: str, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{flag} {value}: give a positive number")
    return value


def number_list(flag: str, text: str, kind=float) -> list:
    """Comma-separated positive numbers (ints with ``kind=int``), or a ValueError naming the flag."""
    try:
        values = [kind(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        what, example = ("whole numbers", "8,16") if kind is int else ("numbers", "0.01,0.02")
        raise ValueError(f"{flag} {text!r}: give comma-separated positive {what}, e.g. {flag} {example}")
    return values


def device(flag: str, name: str | None) -> str | None:
    """A usable torch/Warp device name (None stays None), or a ValueError naming the flag."""
    import torch

    if name is None or name == "cpu":
        return name
    if not name.startswith("cuda"):
        raise ValueError(f"{flag} {name}: use cpu or cuda:N")
    if not torch.cuda.is_available():
        raise ValueError(f"{flag} {name}: torch finds no CUDA device here; use {flag} cpu")
    index = name.partition(":")[2] or "0"
    if not index.isdigit() or int(index) >= torch.cuda.device_count():
        raise ValueError(f"{flag} {name}: {torch.cuda.device_count()} CUDA device(s) here")
    return name

"""Training runs on disk: one folder per run, run_config.json, checkpoints written atomically and checked on read.

    logs/<task>/<YYYY-mm-dd_HH-MM-SS>_<obs>_seed<seed>[_<name>]/
        run_config.json        the task, hand, presets, the whole env and agent config, the Local-Geo weights' digest
        model_<iteration>.pt   rsl-rl checkpoints (actor, critic, optimizer, iteration), each written to a temporary
                               file and renamed, so a kill never leaves a truncated checkpoint under its final name
        events.out.tfevents.*  TensorBoard curves
        exported/              policy.pt (TorchScript) and policy.onnx, with the encoders

A resumed run is a new folder whose run_config.json names the checkpoint it continued (``resumed_from``), as Isaac
Lab does: no run ever writes into another run's folder.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch

RUN_CONFIG = "run_config.json"


class RunError(ValueError):
    """A bad run folder or checkpoint: the message names the file and what to do."""


def new_run_dir(root: Path, task: str, name: str) -> Path:
    """A fresh folder ``root/<task>/<date>_<time>_<name>`` (``_2``, ``_3``, ... if two runs start in one second)."""
    base = Path(root) / task / f"{time.strftime('%Y-%m-%d_%H-%M-%S')}_{name}"
    path, k = base, 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            k += 1
            path = base.with_name(f"{base.name}_{k}")


def claim_run_dir(path: Path) -> Path:
    """A folder given by the user (--log_dir): created, or empty, or a refusal that names it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunError(f"--log_dir {path}: is a file; give a folder")
    if path.is_dir() and (any(path.glob("model_*.pt")) or (path / RUN_CONFIG).exists()):
        raise RunError(f"--log_dir {path}: holds another run (its checkpoints or {RUN_CONFIG}); pick a new folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = Path(path).with_name(Path(path).name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str))
    os.replace(tmp, path)


def read_checkpoint(path: str | Path, flag: str) -> dict:
    """The checkpoint's contents (on the CPU), or a one-line RunError naming it (missing, truncated, not a torch file,
    not an rsl-rl checkpoint: neither a PPO actor nor a distilled student)."""
    path = Path(path)
    if not path.is_file():
        raise RunError(f"{flag} {path}: no such checkpoint")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises EOFError, RuntimeError, UnpicklingError, ... for broken files
        first = (str(e).splitlines() or [type(e).__name__])[0][:120]
        raise RunError(f"{flag} {path}: not a readable checkpoint (truncated or not a torch file: {first})") from None
    if not isinstance(saved, dict) or not {"actor_state_dict", "student_state_dict"} & set(saved):
        raise RunError(f"{flag} {path}: not an rsl-rl checkpoint (no actor_state_dict, nor a student's)")
    return saved


def read_run_config(checkpoint: str | Path, flag: str) -> dict:
    path = Path(checkpoint).parent / RUN_CONFIG
    if not path.is_file():
        raise RunError(f"{flag} {checkpoint}: no {RUN_CONFIG} beside it; cannot rebuild what it was trained with")
    try:
        cfg = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RunError(f"{flag} {checkpoint}: {path} is not readable JSON ({e})") from None
    for key in ("task", "obs", "env", "agent"):
        if key not in cfg:
            raise RunError(f"{flag} {checkpoint}: {path} has no {key!r} (a run of an older version of dexrep-warp?)")
    return cfg


class AtomicSaves:
    """Mixin for an rsl-rl runner: ``save`` writes a temporary file and renames it onto the checkpoint's name."""

    def save(self, path: str, infos: dict | None = None) -> None:
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = infos
        tmp = f"{path}.tmp"
        torch.save(saved, tmp)
        os.replace(tmp, path)
        self.logger.save_model(path, self.current_learning_iteration)


def runner_class(class_name: str):
    """The rsl-rl runner ``class_name`` ("OnPolicyRunner", or "package.module:Class") with atomic saves, taking the
    process group of a torchrun launch where one is open (``dexrep_warp.distributed``)."""
    from rsl_rl.utils import resolve_callable

    from dexrep_warp.distributed import ProcessGroupRunner

    base = resolve_callable(class_name)  # a simple name is searched within rsl_rl
    return type(f"Atomic{base.__name__}", (AtomicSaves, ProcessGroupRunner, base), {})

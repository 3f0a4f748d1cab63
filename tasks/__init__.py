"""Task registry: a task name -> its env config, env class, observation presets, PPO presets and headline metrics.

    spec = get_task("reorient")
    env_cfg = spec.env_cfg(hand="shadow")      # a fresh config (a dataclass; --set env.<field>=... changes it)
    agent_cfg = spec.agent(preset, env_cfg)    # a RunnerCfg for that config's observation groups
    env = spec.env(env_cfg)                    # an rsl-rl VecEnv

A new task is one new file in this folder that builds its ``TaskSpec`` and registers it in ``_TASKS``.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str
    env_cfg: Callable[..., Any]  # (hand=...) -> the task's HandEnvCfg subclass, with its defaults
    env: Callable[..., Any]  # (env_cfg, verbose=True) -> the env
    agent: Callable[..., Any]  # (preset, env_cfg) -> dexrep_warp.rl.RunnerCfg
    hands: tuple[str, ...]  # hands the task can be built with; the first is the default
    obs_presets: dict[str, tuple[str, ...]]  # --obs name -> observation groups; the first is the default
    presets: tuple[str, ...]  # --preset names; the first is the default
    metrics: tuple[str, ...]  # per-episode outcomes the env logs and eval.py reports; the first is the headline
    feature_sets: tuple[str, ...]  # what eval.py --shuffle may name (the env's observation_slices)


_TASKS = {
    "reorient": "dexrep_warp.tasks.reorient",
    "reorient_real": "dexrep_warp.tasks.reorient",
    "handover": "dexrep_warp.tasks.handover",
    "grasp": "dexrep_warp.tasks.grasp",
}


def task_names() -> list[str]:
    return sorted(_TASKS)


def get_task(name: str) -> TaskSpec:
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {task_names()}")
    return importlib.import_module(_TASKS[name]).TASKS[name]

"""Task registry: one place that maps a task name to its env config, env class and PPO presets."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    env_cfg: Callable[[], Any]
    env: Callable[..., Any]
    agent: Callable[..., dict]  # (preset, obs preset) -> rsl-rl train config


def _reorient() -> TaskSpec:
    from dexrep_warp.tasks.agents import reorient_ppo
    from dexrep_warp.tasks.reorient import ReorientEnv, ReorientEnvCfg

    return TaskSpec(ReorientEnvCfg, ReorientEnv, reorient_ppo)


TASKS: dict[str, Callable[[], TaskSpec]] = {"reorient": _reorient}


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(TASKS)}")
    return TASKS[name]()

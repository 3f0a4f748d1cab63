"""PPO presets per task, as ``dexrep_warp.rl.RunnerCfg`` instances.

``tuned`` (the default): ``isaaclab`` with the authors' value loss (no value clipping, coefficient 2). Reverting
each part of ``isaaclab`` to the authors' one at a time, this was the change that mattered: with the success bonus of
250, returns reach thousands, and a value clipped to move 0.2 per update cannot follow them (docs/results.md, the PPO
A/B: goal reached 41 % against 6 % at 25 M env-steps).

``isaaclab``: Isaac Lab's rsl-rl settings for its Shadow-hand reorientation (``ShadowHandPPORunnerCfg``): 16 steps per
env and iteration, running observation normalisation, MLP [512, 512, 256, 128], initial std 1.0, lr 5e-4 adaptive on
KL 0.016, gamma 0.99, lambda 0.95, entropy 0.005, value-loss coefficient 1 with value clipping, 5 epochs x 4
mini-batches, grad norm 1 -- with the DexRep per-group encoders in front of the MLP.

``paper``: the authors' PPO (docs/paper_fidelity.md): 8 steps per env, no observation normalisation, MLP [512, 512,
128], initial std 0.8, lr 3e-4, gamma 0.96, no entropy bonus, value-loss coefficient 2 without value clipping. It does
not learn this task on Newton (docs/results.md).

All: one Linear -> 128 encoder per observation group, LayerNorm after the DexRep ones, Local-Geo standardised by
running statistics before its encoder (the authors' BatchNorm without its batch dependence; dexrep_warp/policy.py).

Students (docs/paper_fidelity.md, partial clouds): an observation preset with ``*_partial`` groups gets
``distillation(...)``, rsl-rl's DistillationRunner: the student sees the task's groups and the partial ones, the teacher
(the preset's actor, replaced by the trained teacher's own config in run.py --teacher) the full-cloud ones.

Learning from demonstrations (docs/dapg.md): ``dapg(cfg)`` turns a PPO preset into BC pre-training + DAPG
(``dexrep_warp.dapg:DAPG``); ``demo_preset(name, cfg)`` gives the grasp task's presets ``DEMO_PRESETS``.
"""

from __future__ import annotations

import copy
import dataclasses

from dexrep_warp.dapg import DAPG
from dexrep_warp.rl import AlgorithmCfg, DistillationCfg, DistributionCfg, ModelCfg, RunnerCfg
from dexrep_warp.tasks.hand_env import PARTIAL

PRESETS = ("tuned", "isaaclab", "paper")
DEMO_PRESETS = ("ppo", "dapg", "bc")  # ppo first: the default runs without demos
# pglo: the grasp task's global PointNet feature, standardised as Local-Geo is
ENCODERS = {"dexrep": {"norm": "layer"}, "localgeo": {"norm": "layer", "standardize": True},
            "pglo": {"norm": "layer", "standardize": True}}  # fmt: skip


def _encoders(groups) -> dict:
    """The encoder settings of each DexRep group (a hand's groups may carry its name: dexrep_throw)."""
    return {g: dict(ENCODERS[kind]) for g in groups for kind in ENCODERS if g == kind or g.startswith(kind + "_")}


def ppo(preset: str, groups, hidden_dims: tuple[int, ...] | None = None) -> RunnerCfg:
    """A preset for an actor and critic that both see ``groups``; ``hidden_dims`` replaces the preset's MLP."""
    if preset not in PRESETS:
        raise ValueError(f"unknown PPO preset {preset!r}; known: {PRESETS}")
    groups = list(groups)
    model = ModelCfg(encoders=_encoders(groups))
    cfg = RunnerCfg(
        num_steps_per_env=16,
        obs_groups={"actor": groups, "critic": groups},
        actor=dataclasses.replace(model, distribution=DistributionCfg(init_std=1.0)),
        critic=model,
        algorithm=AlgorithmCfg(),
    )
    if preset == "tuned":
        cfg.algorithm = dataclasses.replace(cfg.algorithm, use_clipped_value_loss=False, value_loss_coef=2.0)
    if preset == "paper":
        for net in ("actor", "critic"):
            setattr(cfg, net, dataclasses.replace(getattr(cfg, net), hidden_dims=(512, 512, 128),
                                                  obs_normalization=False))  # fmt: skip
        cfg.actor.distribution.init_std = 0.8
        cfg.num_steps_per_env = 8
        cfg.algorithm = AlgorithmCfg(learning_rate=3e-4, gamma=0.96, entropy_coef=0.0, value_loss_coef=2.0,
                                     use_clipped_value_loss=False)  # fmt: skip
    if hidden_dims is not None:
        for net in ("actor", "critic"):
            setattr(cfg, net, dataclasses.replace(getattr(cfg, net), hidden_dims=tuple(hidden_dims)))
    return cfg


def for_groups(preset: str, groups, hidden_dims: tuple[int, ...] | None = None) -> RunnerCfg | DistillationCfg:
    """A task's agent for an observation preset: PPO on its groups, or for a preset with partial-cloud groups the
    distillation of a teacher trained with ``preset`` into a student of the same MLP."""
    student, teacher = student_teacher_groups(groups)
    if len(student) == len(groups):
        return ppo(preset, groups, hidden_dims)
    return distillation(ppo(preset, teacher, hidden_dims), student)


def student_teacher_groups(groups) -> tuple[list[str], list[str]]:
    """(the student's groups, the teacher's) of a preset: a group ``<kind>_partial[_hand]`` is the camera's view of
    ``<kind>[_hand]``; the student sees the task's own groups (prop) and the partial ones, the teacher every other
    group. Without partial groups, both are every group."""
    groups = list(groups)
    partial = [g for g in groups if f"_{PARTIAL}" in g]
    if not partial:
        return groups, groups
    student = [g for g in groups if g in partial or not g.startswith(("dexrep", "localgeo"))]
    return student, [g for g in groups if g not in partial]


def distillation(teacher: RunnerCfg, student_groups) -> DistillationCfg:
    """The student of a PPO config's actor: ``teacher.actor`` is the teacher (on ``teacher.obs_groups["actor"]``),
    the student the same MLP and encoder kinds on ``student_groups`` with a fixed exploration std of 0.1."""
    student_groups = list(student_groups)
    actor = teacher.actor
    student = dataclasses.replace(actor, encoders=_encoders(student_groups),
                                  distribution=DistributionCfg(init_std=0.1))  # fmt: skip
    return DistillationCfg(
        num_steps_per_env=teacher.num_steps_per_env,
        obs_groups={"student": student_groups, "teacher": list(teacher.obs_groups["actor"])},
        student=student,
        teacher=copy.deepcopy(actor),
    )


def dapg(cfg: RunnerCfg, **settings) -> RunnerCfg:
    """A copy of the PPO preset ``cfg`` that trains with ``dexrep_warp.dapg:DAPG``: BC pre-training (150 epochs, batch
    64, lr 1e-5), then PPO with the demo term lambda0 lambda1^k, (lambda0, lambda1) = (0.1, 0.95): the paper's values.
    ``settings`` change DAPG's (``DAPG.settings()``: demo_decay_interval, critic_warmup, ...); all of them land in
    ``algorithm.extra``, where ``--set agent.algorithm.extra.<name>=...`` reaches them; the demos: run.py --demos."""
    cfg = copy.deepcopy(cfg)
    extra = {**cfg.algorithm.extra, **DAPG.settings(**settings)}
    cfg.algorithm = dataclasses.replace(cfg.algorithm, class_name="dexrep_warp.dapg:DAPG", extra=extra)
    return cfg


def demo_preset(preset: str, cfg: RunnerCfg) -> RunnerCfg:
    """The grasp presets from its PPO preset ``cfg``: ``"dapg"`` (BC, then DAPG), ``"ppo"`` (``cfg``: no demos),
    ``"bc"`` (BC alone: the actor frozen after BC; the iterations train the critic and log the BC policy's rollouts,
    so ``--max_iterations 1`` is enough for its checkpoint)."""
    if preset not in DEMO_PRESETS:
        raise ValueError(f"unknown demo preset {preset!r}; known: {DEMO_PRESETS}")
    if preset == "ppo":
        return cfg
    return dapg(cfg, freeze_actor=preset == "bc")

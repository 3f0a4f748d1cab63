"""PPO presets per task, as ``dexrep_warp.rl.RunnerCfg`` instances.

``isaaclab`` (the default): Isaac Lab's rsl-rl settings for its Shadow-hand reorientation (``ShadowHandPPORunnerCfg``):
16 steps per env and iteration, running observation normalisation, MLP [512, 512, 256, 128], initial std 1.0, lr 5e-4
adaptive on KL 0.016, gamma 0.99, lambda 0.95, entropy 0.005, value-loss coefficient 1 with value clipping, 5 epochs x 4
mini-batches, grad norm 1 -- with the DexRep per-group encoders in front of the MLP.

``paper``: the authors' PPO (docs/paper_fidelity.md): 8 steps per env, no observation normalisation, MLP [512, 512,
128], initial std 0.8, lr 3e-4, gamma 0.96, no entropy bonus, value-loss coefficient 2 without value clipping. It does
not learn this task on Newton (docs/results.md).

Both: one Linear -> 128 encoder per observation group, LayerNorm after the DexRep ones, Local-Geo standardised by
running statistics before its encoder (the authors' BatchNorm without its batch dependence; dexrep_warp/policy.py).
"""

from __future__ import annotations

import dataclasses

from dexrep_warp.rl import AlgorithmCfg, DistributionCfg, ModelCfg, RunnerCfg

PRESETS = ("isaaclab", "paper")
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

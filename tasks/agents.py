"""rsl-rl PPO configurations per task (dicts, as rsl-rl 6.1's OnPolicyRunner takes them)."""

from __future__ import annotations

PRESETS = ("paper", "isaaclab")


def reorient_ppo(preset: str = "paper", obs: str = "dexrep") -> dict:
    """PPO with the DexRep actor-critic, per preset.

    ``paper``: the authors' PPO (REFERENCE.md section 1). 8 steps per env per iteration, 5 epochs x 4
    mini-batches, lr 3e-4 adaptive on KL 0.016, clip 0.2, no entropy bonus, gamma 0.96, lambda 0.95,
    value-loss coefficient 2, no value clipping, grad norm 1; per-group Linear -> 128 encoders (LayerNorm on
    the DexRep groups, Local-Geo standardised first: the authors' BatchNorm1d as running statistics, see
    dexrep_warp/policy.py), ELU MLP [512, 512, 128], state-independent std starting at 0.8.

    ``isaaclab``: the same encoders with Isaac Lab's rsl-rl settings for its Shadow-hand reorientation
    (``ShadowHandPPORunnerCfg``): 16 steps per env, running observation normalisation, MLP [512, 512, 256,
    128], std 1.0, lr 5e-4, gamma 0.99, entropy 0.005, value-loss coefficient 1 with value clipping. A
    candidate for a tuned preset, until a run on the same budget shows whether it learns faster.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown PPO preset {preset!r}; known: {PRESETS}")
    from dexrep_warp.tasks.reorient import OBS_PRESETS

    if obs not in OBS_PRESETS:
        raise ValueError(f"unknown obs preset {obs!r}; known: {sorted(OBS_PRESETS)}")
    groups = list(OBS_PRESETS[obs])
    all_encoders = {"dexrep": {"norm": "layer"}, "localgeo": {"norm": "layer", "standardize": True}}
    encoders = {g: e for g, e in all_encoders.items() if g in groups}
    model = {
        "class_name": "dexrep_warp.policy:DexRepModel",
        "encoders": encoders,
        "encoder_dim": 128,
        "hidden_dims": [512, 512, 128],
        "activation": "elu",
        "obs_normalization": False,
    }
    cfg = {
        "num_steps_per_env": 8,
        "save_interval": 50,
        "obs_groups": {"actor": groups, "critic": groups},
        "actor": {
            **model,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.8, "std_type": "scalar"},
        },  # fmt: skip
        "critic": dict(model),
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "clip_param": 0.2,
            "gamma": 0.96,
            "lam": 0.95,
            "value_loss_coef": 2.0,
            "entropy_coef": 0.0,
            "learning_rate": 3e-4,
            "max_grad_norm": 1.0,
            "use_clipped_value_loss": False,
            "schedule": "adaptive",
            "desired_kl": 0.016,
        },
        "logger": "tensorboard",
        "check_for_nan": True,
    }
    if preset == "isaaclab":
        for net in ("actor", "critic"):
            cfg[net] |= {"hidden_dims": [512, 512, 256, 128], "obs_normalization": True}
        cfg["actor"]["distribution_cfg"]["init_std"] = 1.0
        cfg["num_steps_per_env"] = 16
        cfg["algorithm"] |= {"learning_rate": 5e-4, "gamma": 0.99, "entropy_coef": 0.005, "value_loss_coef": 1.0,
                             "use_clipped_value_loss": True}  # fmt: skip
    return cfg

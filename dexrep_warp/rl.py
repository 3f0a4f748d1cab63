"""rsl-rl 6.1 training configs as dataclasses: the runner, the algorithm and the actor / critic models.

``RunnerCfg.to_rsl_rl()`` is the dict rsl-rl's ``OnPolicyRunner`` takes; ``DistillationCfg.to_rsl_rl()`` the one its
``DistillationRunner`` takes (a student behaviour-cloning a loaded teacher, ``runner_cfg_from_dict`` tells the two
apart in a saved run_config.json). Models and algorithms are resolved by rsl-rl
from ``class_name`` (``"package.module:Class"`` for classes outside rsl-rl), so another algorithm (a DAPG class, say)
plugs in through the config alone. Presets are instances (``tasks/agents.py``); ``--set agent.<field>=...`` changes any
field (``dexrep_warp.configs``).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar


def _algorithm_dict(cfg) -> dict:
    """An algorithm config as rsl-rl takes it: its fields, ``extra`` merged in."""
    d = dataclasses.asdict(cfg)
    return d | d.pop("extra")


def _runner_dict(cfg, seed: int) -> dict:
    """A runner config as rsl-rl takes it: every field but ``class_name`` (the runner class is chosen by it), the
    models and the algorithm converted, the observation groups as lists."""
    d = {}
    for f in dataclasses.fields(cfg):
        if f.name == "class_name":
            continue
        v = getattr(cfg, f.name)
        if f.name == "obs_groups":
            v = {k: list(g) for k, g in v.items()}
        elif hasattr(v, "to_rsl_rl"):
            v = v.to_rsl_rl()
        d[f.name] = v
    return d | {"seed": seed}


@dataclasses.dataclass
class DistributionCfg:
    class_name: str = "GaussianDistribution"
    init_std: float = 1.0
    std_type: str = "scalar"


@dataclasses.dataclass
class ModelCfg:
    """An actor or critic. The default is the DexRep actor-critic (``dexrep_warp.policy.DexRepModel``): one
    Linear -> encoder_dim encoder per observation group, normalised as ``encoders`` says, then an MLP."""

    class_name: str = "dexrep_warp.policy:DexRepModel"
    encoders: dict = dataclasses.field(default_factory=dict)  # group -> {"norm": "none"|"layer"|"l2", "standardize"}
    encoder_dim: int = 128
    hidden_dims: tuple[int, ...] = (512, 512, 256, 128)
    activation: str = "elu"
    obs_normalization: bool = True
    distribution: DistributionCfg | None = None  # the actor's; None for a critic

    def to_rsl_rl(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_dims"] = list(self.hidden_dims)
        dist = d.pop("distribution")
        if dist is not None:
            d["distribution_cfg"] = dist
        return d


@dataclasses.dataclass
class AlgorithmCfg:
    class_name: str = "PPO"
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 5e-4
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    schedule: str = "adaptive"
    desired_kl: float = 0.016
    extra: dict = dataclasses.field(default_factory=dict)  # more keyword arguments of the algorithm class

    def to_rsl_rl(self) -> dict:
        return _algorithm_dict(self)


@dataclasses.dataclass
class RunnerCfg:
    # what the trained policy is: its model's obs set, and what runner.load needs to evaluate it / to resume
    policy_set: ClassVar[str] = "actor"
    policy_load: ClassVar[dict] = {"actor": True, "critic": False, "optimizer": False, "iteration": False}
    resume_load: ClassVar[dict] = {"actor": True, "critic": True, "optimizer": True, "iteration": True}

    class_name: str = "OnPolicyRunner"  # rsl-rl's runner (dexrep_warp.runs.runner_class adds atomic saves)
    num_steps_per_env: int = 16
    save_interval: int = 50
    obs_groups: dict = dataclasses.field(default_factory=dict)  # {"actor": [groups], "critic": [groups]}
    actor: ModelCfg = dataclasses.field(default_factory=lambda: ModelCfg(distribution=DistributionCfg()))
    critic: ModelCfg = dataclasses.field(default_factory=ModelCfg)
    algorithm: AlgorithmCfg = dataclasses.field(default_factory=AlgorithmCfg)
    logger: str = "tensorboard"
    check_for_nan: bool = True
    # torch.compile of the actor and critic (rsl-rl: None, "default" or "max-autotune-no-cudagraphs")
    torch_compile_mode: str | None = None

    def to_rsl_rl(self, seed: int) -> dict:
        return _runner_dict(self, seed)


@dataclasses.dataclass
class DistillationAlgorithmCfg:
    """rsl-rl's ``Distillation``: after every rollout, ``num_learning_epochs`` passes over its steps in order, the
    loss between the student's mean action and the teacher's summed over ``gradient_length`` steps per optimizer
    step (num_learning_epochs x num_steps_per_env should be a multiple of it)."""

    class_name: str = "Distillation"
    num_learning_epochs: int = 5
    gradient_length: int = 4
    learning_rate: float = 5e-4
    max_grad_norm: float | None = 1.0
    loss_type: str = "mse"  # mse | huber
    extra: dict = dataclasses.field(default_factory=dict)  # more keyword arguments of the algorithm class

    def to_rsl_rl(self) -> dict:
        return _algorithm_dict(self)


@dataclasses.dataclass
class DistillationCfg:
    """rsl-rl's ``DistillationRunner``: the student acts (its Gaussian with a fixed std: the loss reads only its
    mean, so the std stays at its initial value), the teacher labels every visited state with its deterministic
    action, and the student regresses onto those labels -- DAgger with the expert's mixing weight at zero. The
    teacher is a trained PPO actor (its ``ModelCfg`` must be the one it was trained with; run.py copies it from the
    teacher's run_config.json and loads its actor weights, observation normaliser included, and never updates them).
    ``obs_groups``: {"student": [...], "teacher": [...]}."""

    policy_set: ClassVar[str] = "student"
    policy_load: ClassVar[dict] = {"student": True, "teacher": False, "optimizer": False, "iteration": False}
    resume_load: ClassVar[dict] = {"student": True, "teacher": True, "optimizer": True, "iteration": True}

    class_name: str = "DistillationRunner"
    num_steps_per_env: int = 16
    save_interval: int = 50
    obs_groups: dict = dataclasses.field(default_factory=dict)
    student: ModelCfg = dataclasses.field(default_factory=lambda: ModelCfg(distribution=DistributionCfg(init_std=0.1)))
    teacher: ModelCfg = dataclasses.field(default_factory=lambda: ModelCfg(distribution=DistributionCfg()))
    algorithm: DistillationAlgorithmCfg = dataclasses.field(default_factory=DistillationAlgorithmCfg)
    logger: str = "tensorboard"
    check_for_nan: bool = True

    def to_rsl_rl(self, seed: int) -> dict:
        return _runner_dict(self, seed)


def runner_cfg_from_dict(data: dict, where: str = "agent"):
    """The RunnerCfg or DistillationCfg (by its runner's class_name) of a saved ``dataclasses.asdict`` copy."""
    from dexrep_warp.configs import from_dict

    cls = DistillationCfg if isinstance(data, dict) and data.get("class_name") == "DistillationRunner" else RunnerCfg
    return from_dict(cls, data, where)

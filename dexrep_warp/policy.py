"""The DexRep actor-critic for rsl-rl: one encoder per observation group, then an ELU MLP.

As the paper and the authors' code (docs/paper_fidelity.md): every group goes through its own Linear -> 128; the
DexRep groups are normalised after it (the paper: LayerNorm; the authors' code: L2-normalise), the Local-Geo group is
standardised before it. The encoded groups are concatenated and fed to the MLP (the presets' hidden_dims).

The authors standardise Local-Geo with a BatchNorm1d. Here it is a per-feature running mean / std
(rsl-rl's ``EmpiricalNormalization``, updated once per iteration from the rollout, as rsl-rl updates its
observation normaliser): a BatchNorm in training mode would normalise each rollout step and each PPO
mini-batch by its own batch statistics, so the old and the new log-probabilities of the same action would
differ even with unchanged weights. BatchNorm's affine scale and shift are left out: the Linear after it
absorbs them.

Use it from an rsl-rl config as ``{"class_name": "dexrep_warp.policy:DexRepModel", "encoders": {...}}``.
The JIT/ONNX exports keep the encoders (rsl-rl's own MLPModel export would drop them).
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
import torch.nn.functional as F
from rsl_rl.models import MLPModel
from rsl_rl.modules import EmpiricalNormalization

NORMS = ("none", "layer", "l2")


class GroupEncoder(nn.Module):
    """Optional running standardisation, Linear -> dim, then none / LayerNorm / L2-normalise."""

    def __init__(self, in_dim: int, dim: int, norm: str = "none", standardize: bool = False):
        super().__init__()
        if norm not in NORMS:
            raise ValueError(f"GroupEncoder: norm={norm!r}; use one of {NORMS}")
        self.standardizer = EmpiricalNormalization(in_dim) if standardize else nn.Identity()
        self.linear = nn.Linear(in_dim, dim)
        self.layernorm = nn.LayerNorm(dim) if norm == "layer" else nn.Identity()
        self.l2 = norm == "l2"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.layernorm(self.linear(self.standardizer(x)))
        return F.normalize(y, dim=-1) if self.l2 else y


class DexRepModel(MLPModel):
    """MLPModel whose latent is the concatenation of per-group encodings instead of the raw groups.

    encoders: {group: {"norm": "none"|"layer"|"l2", "standardize": bool}}; groups not named get a plain
    Linear -> encoder_dim. ``encoder_dim=0`` feeds a group's raw observation to the MLP unchanged.
    """

    def __init__(self, obs, obs_groups, obs_set, output_dim, encoders: dict | None = None, encoder_dim: int = 128,
                 **kwargs):  # fmt: skip
        self._encoder_cfg = dict(encoders or {})
        self._encoder_dim = encoder_dim
        self._group_dims = {g: obs[g].shape[-1] for g in obs_groups[obs_set]}
        unknown = set(self._encoder_cfg) - set(self._group_dims)
        if unknown:
            raise ValueError(
                f"DexRepModel({obs_set}): encoders for {sorted(unknown)} but the {obs_set} groups are "
                f"{list(self._group_dims)}; fix the encoders config or obs_groups"
            )
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        self.encoders = nn.ModuleDict(
            {
                g: GroupEncoder(d, encoder_dim, **self._encoder_cfg.get(g, {})) if encoder_dim else nn.Identity()
                for g, d in self._group_dims.items()
            }
        )

    def _get_latent_dim(self) -> int:
        return self._encoder_dim * len(self._group_dims) if self._encoder_dim else sum(self._group_dims.values())

    def get_latent(self, obs, masks=None, hidden_state=None) -> torch.Tensor:
        x = self.obs_normalizer(torch.cat([obs[g] for g in self.obs_groups], dim=-1))
        return _encode(x, self.encoders, list(self._group_dims.values()))

    def update_normalization(self, obs) -> None:
        """rsl-rl calls it once per iteration with the rollout's observations (in training mode)."""
        super().update_normalization(obs)
        for g, enc in self.encoders.items():
            if isinstance(enc, GroupEncoder) and isinstance(enc.standardizer, EmpiricalNormalization):
                enc.standardizer.update(obs[g])

    def as_jit(self) -> nn.Module:
        return _ExportedDexRepModel(self)

    def as_onnx(self) -> nn.Module:
        return _ExportedDexRepModel(self)


def _encode(x: torch.Tensor, encoders: nn.ModuleDict, dims: list[int]) -> torch.Tensor:
    parts = torch.split(x, dims, dim=-1)
    return torch.cat([enc(p) for enc, p in zip(encoders.values(), parts)], dim=-1)


class _ExportedDexRepModel(nn.Module):
    """Deterministic policy on the concatenated groups (in obs_groups order), encoders included."""

    is_recurrent: bool = False

    def __init__(self, model: DexRepModel):
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.encoders = nn.ModuleList(copy.deepcopy(list(model.encoders.values())))
        self.dims = list(model._group_dims.values())
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = (
            model.distribution.as_deterministic_output_module() if model.distribution is not None else nn.Identity()
        )
        self.input_size = sum(self.dims)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.obs_normalizer(x)
        parts = torch.split(x, self.dims, dim=-1)
        encoded = []
        for i, enc in enumerate(self.encoders):  # TorchScript: index the parts, no zip over a ModuleList
            encoded.append(enc(parts[i]))
        return self.deterministic_output(self.mlp(torch.cat(encoded, dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        pass

    def get_dummy_inputs(self) -> tuple[torch.Tensor]:
        return (torch.zeros(1, self.input_size),)

    @property
    def input_names(self) -> list[str]:
        return ["obs"]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]

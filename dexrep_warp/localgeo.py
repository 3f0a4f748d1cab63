"""Local-Geo: the PointNet encoder whose per-point features (after the feature transform) DexRep gathers.

Architecture as in the paper and the authors' code (docs/paper_fidelity.md): an input T-Net (3 -> 64 -> 128
-> 1024, FC 512 -> 256 -> 9), a shared 3 -> 64 conv with BatchNorm and ReLU, a 64 x 64 feature T-Net, then
the global branch (64 -> 128 -> 1024, max-pool). Pre-training adds a reconstruction head and a class head,
trained with 2 CE + 0.1 Chamfer + 100 EMD. The encoder input is the cloud centred at its centroid and
scaled to unit max radius (:func:`normalize_cloud`).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from dexrep_warp.quat import quat_rotate

FEATURE_DIM = 64


def _check_cloud(points: torch.Tensor, what: str) -> None:
    if not isinstance(points, torch.Tensor) or points.ndim != 3 or points.shape[-1] != 3:
        shape = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"{what}: need a (B, N, 3) float tensor, got {shape}")
    if points.shape[1] < 2:
        raise ValueError(f"{what}: need at least 2 points per cloud, got {points.shape[1]}")
    if not torch.isfinite(points).all():
        raise ValueError(f"{what}: the cloud has non-finite coordinates")


def normalize_cloud(points: torch.Tensor) -> torch.Tensor:
    """Centre each (B, N, 3) cloud at its centroid and scale it to unit max radius (the encoder's input)."""
    centred = points - points.mean(dim=1, keepdim=True)
    radius = centred.norm(dim=-1).amax(dim=1).clamp_min(1e-9)
    return centred / radius[:, None, None]


class TNet(nn.Module):
    """Predicts a k x k transform from a (B, k, N) point set; initialised at the identity."""

    def __init__(self, k: int):
        super().__init__()
        self.k = k
        self.conv = nn.Sequential(
            nn.Conv1d(k, 64, 1), nn.BatchNorm1d(64), nn.ReLU(),
            nn.Conv1d(64, 128, 1), nn.BatchNorm1d(128), nn.ReLU(),
            nn.Conv1d(128, 1024, 1), nn.BatchNorm1d(1024), nn.ReLU(),
        )  # fmt: skip
        self.fc = nn.Sequential(
            nn.Linear(1024, 512), nn.BatchNorm1d(512), nn.ReLU(),
            nn.Linear(512, 256), nn.BatchNorm1d(256), nn.ReLU(),
            nn.Linear(256, k * k),
        )  # fmt: skip
        nn.init.zeros_(self.fc[-1].weight)
        nn.init.zeros_(self.fc[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = self.conv(x).amax(dim=2)
        eye = torch.eye(self.k, device=x.device, dtype=x.dtype)
        return self.fc(g).view(-1, self.k, self.k) + eye


class PointNetEncoder(nn.Module):
    """(B, N, 3) normalised clouds -> per-point features (B, N, 64) and a global feature (B, 1024)."""

    def __init__(self):
        super().__init__()
        self.input_tnet = TNet(3)
        self.conv1 = nn.Sequential(nn.Conv1d(3, 64, 1), nn.BatchNorm1d(64), nn.ReLU())
        self.feature_tnet = TNet(64)
        self.conv2 = nn.Sequential(
            nn.Conv1d(64, 128, 1), nn.BatchNorm1d(128), nn.ReLU(),
            nn.Conv1d(128, 1024, 1), nn.BatchNorm1d(1024),
        )  # fmt: skip

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns (per-point features (B, N, 64), global feature (B, 1024), feature transform (B, 64, 64))."""
        _check_cloud(points, "PointNetEncoder input")  # the finiteness check reads the device: not per env step
        return self.forward_unchecked(points)

    def forward_unchecked(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`forward` without the input checks (no host sync), for inputs checked once upstream."""
        x = points.transpose(1, 2)
        x = torch.bmm(self.input_tnet(x), x)
        x = self.conv1(x)
        t_feat = self.feature_tnet(x)
        per_point = torch.bmm(t_feat, x)  # after the feature transform: what DexRep gathers
        global_feature = self.conv2(per_point).amax(dim=2)
        return per_point.transpose(1, 2), global_feature, t_feat

    @torch.no_grad()
    def point_features(self, points: torch.Tensor, normalize: bool = True) -> torch.Tensor:
        """Per-point Local-Geo features (B, N, 64) of raw clouds (BatchNorm as the module is: .eval() for inference)."""
        return self(normalize_cloud(points) if normalize else points)[0]


class PointNetAutoencoder(nn.Module):
    """Pre-training model: the encoder, a reconstruction head (global -> N x 3) and a class head."""

    def __init__(self, num_points: int, num_classes: int):
        super().__init__()
        self.num_points = num_points
        self.encoder = PointNetEncoder()
        self.decoder = nn.Sequential(
            nn.Linear(1024, 1024), nn.ReLU(), nn.Linear(1024, 1024), nn.ReLU(), nn.Linear(1024, num_points * 3)
        )
        self.classifier = nn.Sequential(
            nn.Linear(1024, 512), nn.BatchNorm1d(512), nn.ReLU(), nn.Dropout(0.3), nn.Linear(512, num_classes)
        )

    def forward(self, points: torch.Tensor):
        _, g, t_feat = self.encoder(points)
        return self.decoder(g).view(-1, self.num_points, 3), self.classifier(g), t_feat


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean nearest-neighbour distance both ways between (B, N, 3) and (B, M, 3) clouds, per batch item."""
    d = torch.cdist(a, b)
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


def emd_sinkhorn(a: torch.Tensor, b: torch.Tensor, epsilon: float = 3e-3, iterations: int = 60) -> torch.Tensor:
    """Earth mover's distance between equal-size (B, N, 3) clouds: mean matched distance.

    Entropic optimal transport (log-domain Sinkhorn) with uniform weights approximates the exact one-to-one
    assignment; ``tests/test_localgeo.py`` measures its error against scipy's exact assignment. The first
    half of the iterations anneal the temperature geometrically from 1 (the unit-radius clouds' scale) to
    ``epsilon`` (epsilon scaling: 60 iterations match 200 at fixed epsilon to within 0.1 %). The plan is
    found without autograd and held fixed, so the gradient is the plan-weighted cost gradient (the envelope
    theorem): one N x N pass backward instead of one per iteration.
    """
    if a.shape != b.shape:
        raise ValueError(f"emd_sinkhorn: clouds must have the same shape, got {tuple(a.shape)} and {tuple(b.shape)}")
    cost = torch.cdist(a, b)
    n = a.shape[1]
    log_w = -torch.log(torch.tensor(float(n), device=a.device, dtype=a.dtype))
    anneal = iterations // 2
    schedule = [epsilon ** (k / max(anneal - 1, 1)) for k in range(anneal)] + [epsilon] * (iterations - anneal)
    with torch.no_grad():
        f = torch.zeros(a.shape[:2], device=a.device, dtype=a.dtype)  # dual potentials, in cost units
        g = torch.zeros_like(f)
        for eps in schedule:
            f = -eps * (torch.logsumexp((g[:, None, :] - cost) / eps, dim=2) + log_w)
            g = -eps * (torch.logsumexp((f[:, :, None] - cost) / eps, dim=1) + log_w)
        plan = torch.exp((f[:, :, None] + g[:, None, :] - cost) / epsilon + 2 * log_w)
    return (plan * cost).sum(dim=(1, 2))  # d/d cost = plan: the plan is held fixed


def feature_transform_regularizer(t: torch.Tensor) -> torch.Tensor:
    """PointNet's ||I - T T^T||^2 that keeps the 64 x 64 feature transform close to orthogonal."""
    eye = torch.eye(t.shape[1], device=t.device, dtype=t.dtype)
    return ((torch.bmm(t, t.transpose(1, 2)) - eye) ** 2).sum(dim=(1, 2)).mean()


def pretraining_loss(model: PointNetAutoencoder, points: torch.Tensor, labels: torch.Tensor) -> dict[str, torch.Tensor]:
    """The paper's 2 CE + 0.1 Chamfer + 100 EMD (plus PointNet's small transform regulariser)."""
    recon, logits, t_feat = model(points)
    parts = {
        "ce": nn.functional.cross_entropy(logits, labels),
        "chamfer": chamfer_distance(recon, points).mean(),
        "emd": emd_sinkhorn(recon, points).mean(),
        "reg": feature_transform_regularizer(t_feat),
    }
    parts["total"] = 2.0 * parts["ce"] + 0.1 * parts["chamfer"] + 100.0 * parts["emd"] + 1e-3 * parts["reg"]
    return parts


WEIGHTS_FORMAT = 1


def save_encoder(path, encoder: PointNetEncoder, meta: dict | None = None) -> None:
    """Write the encoder's weights with a format version and what it was trained on (``meta``)."""
    torch.save({"format": WEIGHTS_FORMAT, "state_dict": encoder.state_dict(), "meta": dict(meta or {})}, path)


# the pre-trained encoder shipped with the package (train/pretrain_localgeo.py; see docs/benchmarks.md)
SHIPPED_ENCODER = Path(__file__).resolve().parent / "weights" / "localgeo_encoder.pt"


def encoder_digest(path) -> str:
    """SHA-256 (first 16 hex digits) of a weights file: a run records it, so that resuming or evaluating
    with other Local-Geo weights (its observations would change) is caught."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def load_encoder(path, device="cpu") -> tuple[PointNetEncoder, dict]:
    """The encoder (eval mode) and its metadata; a one-line ValueError for a missing or mismatched file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(
            f"Local-Geo weights not found: {path}; run train/pretrain_localgeo.py or pass the shipped file"
        )
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:
        raise ValueError(f"cannot read Local-Geo weights {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        got = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise ValueError(f"{path}: Local-Geo weights format {got!r}, this dexrep_warp reads {WEIGHTS_FORMAT}")
    encoder = PointNetEncoder().to(device)
    expected = encoder.state_dict()
    state = blob["state_dict"]
    bad = [k for k in expected if k not in state or tuple(state[k].shape) != tuple(expected[k].shape)]
    bad += sorted(set(state) - set(expected))
    if bad:
        raise ValueError(f"{path}: weights do not fit PointNetEncoder (first mismatch: {bad[0]})")
    encoder.load_state_dict(state)
    return encoder.eval(), blob.get("meta", {})


class LocalGeoFeatures:
    """Per-point Local-Geo features for :meth:`DexRepExtractor.gather_local_geo`, in one of two modes.

    "cached": the encoder runs once per object type on its cloud in the object frame; every step reuses the
        rows (one per cloud point, in ObjectClouds order). Rotation-invariant in the object frame.
    "per_step": the authors' way -- every step, each env's cloud is rotated to the world frame, centred,
        scaled and encoded, so the features change with the object's rotation. Needs equal point counts.

    ``chunk`` envs are encoded at a time (the T-Nets hold 1024 channels per point); ``dtype=torch.bfloat16``
    runs the encoder under autocast.
    """

    def __init__(self, encoder: PointNetEncoder, clouds, mode: str = "cached", chunk: int = 256, dtype=None):
        import warp as wp

        if mode not in ("cached", "per_step"):
            raise ValueError(f"LocalGeoFeatures: mode={mode!r}; use 'cached' or 'per_step'")
        self.encoder = encoder.eval()
        self.mode, self.chunk, self.dtype = mode, chunk, dtype
        device = wp.device_to_torch(clouds.device)
        points = wp.to_torch(clouds.points).to(device)
        _check_cloud(points[None], "LocalGeoFeatures clouds")  # once: the per-step encodes skip the checks
        self._counts = [int(c) for c in clouds.counts_host]
        self._starts = [int(s) for s in clouds.starts_host]
        if mode == "cached":
            rows = [self._encode(points[s : s + c][None])[0] for s, c in zip(self._starts, self._counts)]
            self.table = torch.cat(rows).contiguous()
        else:
            if len(set(self._counts)) != 1:
                raise ValueError("LocalGeoFeatures(per_step): every object needs the same number of cloud points")
            self.clouds = points.view(len(self._counts), self._counts[0], 3)

    @torch.no_grad()
    def _encode(self, clouds: torch.Tensor) -> torch.Tensor:
        out = []
        for k in range(0, clouds.shape[0], self.chunk):
            x = normalize_cloud(clouds[k : k + self.chunk])
            with torch.autocast(x.device.type, dtype=self.dtype, enabled=self.dtype is not None):
                out.append(self.encoder.forward_unchecked(x)[0].float())
        return torch.cat(out)

    def __call__(self, object_pose: torch.Tensor | None = None, object_id: torch.Tensor | None = None) -> torch.Tensor:
        """(points, 64) in cached mode; (E, P, 64) in per-step mode from (E, 7) poses and (E,) ids."""
        if self.mode == "cached":
            return self.table
        if object_pose is None or object_id is None:
            raise ValueError("LocalGeoFeatures(per_step): pass object_pose (E, 7) and object_id (E,)")
        world = quat_rotate(object_pose[:, None, 3:7], self.clouds[object_id.long()])
        return self._encode(world)

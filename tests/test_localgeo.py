"""The Local-Geo PointNet: shapes, determinism, permutation symmetry, losses against scipy, bad input."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from dexrep_warp import localgeo as lg


@pytest.fixture(scope="module")
def encoder():
    torch.manual_seed(0)
    enc = lg.PointNetEncoder()
    # a few training-mode passes so BatchNorm holds non-trivial running statistics
    with torch.no_grad():
        for _ in range(3):
            enc(lg.normalize_cloud(torch.randn(4, 128, 3)))
    return enc.eval()


def test_shapes_and_determinism(encoder, rng):
    pts = torch.tensor(rng.normal(size=(3, 256, 3)), dtype=torch.float32)
    per_point, global_feature, t_feat = encoder(lg.normalize_cloud(pts))
    assert per_point.shape == (3, 256, lg.FEATURE_DIM) and global_feature.shape == (3, 1024)
    assert t_feat.shape == (3, 64, 64)
    # eval mode: repeatable, and a cloud's features do not depend on the other clouds of its batch
    torch.testing.assert_close(encoder(lg.normalize_cloud(pts))[0], per_point, rtol=0, atol=0)
    alone = encoder.point_features(pts[1:2])
    torch.testing.assert_close(alone, per_point[1:2], rtol=1e-5, atol=1e-5)


def test_permutation_symmetry(encoder, rng):
    pts = lg.normalize_cloud(torch.tensor(rng.normal(size=(2, 200, 3)), dtype=torch.float32))
    perm = torch.tensor(rng.permutation(200))
    per_point, g, _ = encoder(pts)
    per_point_p, g_p, _ = encoder(pts[:, perm])
    torch.testing.assert_close(g_p, g, rtol=1e-5, atol=1e-5)  # invariant
    torch.testing.assert_close(per_point_p, per_point[:, perm], rtol=1e-5, atol=1e-5)  # equivariant


def test_normalize_cloud(rng):
    pts = torch.tensor(rng.normal(size=(2, 50, 3)) * 3 + 7, dtype=torch.float32)
    out = lg.normalize_cloud(pts)
    torch.testing.assert_close(out.mean(dim=1), torch.zeros(2, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.norm(dim=-1).amax(dim=1), torch.ones(2), atol=1e-5, rtol=0)


def test_chamfer_matches_scipy(rng):
    a, b = rng.normal(size=(2, 40, 3)), rng.normal(size=(2, 55, 3))
    got = lg.chamfer_distance(torch.tensor(a), torch.tensor(b)).numpy()
    for k in range(2):
        expect = cKDTree(b[k]).query(a[k])[0].mean() + cKDTree(a[k]).query(b[k])[0].mean()
        assert got[k] == pytest.approx(expect, rel=1e-9)


def test_sinkhorn_emd_against_exact_assignment(rng):
    """The entropic EMD's error against scipy's exact one-to-one matching, on small clouds."""
    errors = []
    for _ in range(5):
        a = lg.normalize_cloud(torch.tensor(rng.normal(size=(1, 64, 3))))
        b = lg.normalize_cloud(torch.tensor(rng.normal(size=(1, 64, 3)) * [1.0, 0.5, 0.2]))
        cost = cdist(a[0].numpy(), b[0].numpy())
        rows, cols = linear_sum_assignment(cost)
        exact = cost[rows, cols].mean()
        approx = lg.emd_sinkhorn(a, b).item()
        errors.append(abs(approx - exact) / exact)
    # measured: 0.1-1.2 % with epsilon 3e-3 and 200 fixed iterations; 60 annealed iterations gave <= 0.4 % on 8 clouds
    assert max(errors) < 0.02, errors
    same = lg.normalize_cloud(torch.tensor(rng.normal(size=(1, 64, 3))))
    assert lg.emd_sinkhorn(same, same).item() < 0.02


def test_sinkhorn_emd_gradient_matches_the_exact_assignment(rng):
    """d EMD / d a of the entropic EMD vs the exact matching's gradient, (a_i - b_s(i)) / |a_i - b_s(i)| / N."""
    for _ in range(3):
        a = lg.normalize_cloud(torch.tensor(rng.normal(size=(1, 64, 3)))).requires_grad_(True)
        b = lg.normalize_cloud(torch.tensor(rng.normal(size=(1, 64, 3)) * [1.0, 0.5, 0.2]))
        lg.emd_sinkhorn(a, b).sum().backward()
        rows, cols = linear_sum_assignment(cdist(a[0].detach().numpy(), b[0].numpy()))
        d = a[0].detach().numpy()[rows] - b[0].numpy()[cols]
        exact = d / np.linalg.norm(d, axis=1, keepdims=True) / len(rows)
        got = a.grad[0].numpy()[rows]
        cosine = (got * exact).sum() / (np.linalg.norm(got) * np.linalg.norm(exact))
        # measured over 60 clouds: cosine 0.936-0.99 (the entropic plan is soft; 0.898 seen once in CI), norm ratio
        # 0.91-0.98; a gradient through exp(-C / eps) as well (a bug once) gives cosine -0.83 and norms 100x too large
        assert cosine > 0.85, cosine
        assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(exact), rel=0.15)


def test_pretraining_loss_backpropagates(rng):
    torch.manual_seed(0)
    model = lg.PointNetAutoencoder(num_points=64, num_classes=5)
    pts = lg.normalize_cloud(torch.tensor(rng.normal(size=(4, 64, 3)), dtype=torch.float32))
    parts = lg.pretraining_loss(model, pts, torch.tensor([0, 1, 2, 3]))
    assert set(parts) == {"ce", "chamfer", "emd", "reg", "total"}
    assert torch.isfinite(parts["total"])
    parts["total"].backward()
    assert model.encoder.conv1[0].weight.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "points, match",
    [
        (torch.zeros(2, 10, 2), r"need a \(B, N, 3\)"),
        (torch.zeros(10, 3), r"need a \(B, N, 3\)"),
        (torch.zeros(1, 1, 3), "at least 2 points"),
        (torch.full((1, 10, 3), float("nan")), "non-finite"),
    ],
)
def test_bad_input(encoder, points, match):
    with pytest.raises(ValueError, match=match):
        encoder(points)


def test_weights_round_trip_and_errors(encoder, tmp_path):
    path = tmp_path / "enc.pt"
    lg.save_encoder(path, encoder, {"shapes": "test"})
    loaded, meta = lg.load_encoder(path)
    pts = lg.normalize_cloud(torch.randn(2, 64, 3))
    torch.testing.assert_close(loaded(pts)[0], encoder(pts)[0], rtol=0, atol=0)
    assert meta == {"shapes": "test"}
    with pytest.raises(ValueError, match="weights not found"):
        lg.load_encoder(tmp_path / "missing.pt")
    torch.save({"format": 99, "state_dict": {}}, tmp_path / "future.pt")
    with pytest.raises(ValueError, match="format 99"):
        lg.load_encoder(tmp_path / "future.pt")
    state = encoder.state_dict()
    state["conv1.0.weight"] = torch.zeros(32, 3, 1)
    torch.save({"format": lg.WEIGHTS_FORMAT, "state_dict": state}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="first mismatch: conv1.0.weight"):
        lg.load_encoder(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="cannot read Local-Geo weights"):
        lg.load_encoder(tmp_path / "junk.pt")


def test_pretraining_script_resumes_and_writes_weights(tmp_path):
    """Two short calls of train/pretrain_localgeo.py: the second resumes; no test-split object is used."""
    import importlib.util
    from pathlib import Path

    from dexrep_warp.assets import manifest as mf

    path = Path(__file__).resolve().parents[1] / "train" / "pretrain_localgeo.py"
    spec = importlib.util.spec_from_file_location("pretrain_localgeo", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    args = ["--out", str(tmp_path), "--num_points", "32", "--per_family", "2", "--batch", "4", "--device", "cpu"]
    script.main([*args, "--steps", "2"])
    script.main([*args, "--steps", "3"])
    enc, meta = lg.load_encoder(tmp_path / "encoder.pt")
    assert meta["step"] == 3 and np.isfinite(meta["heldout_chamfer"])
    splits = mf.load_manifest()["splits"]
    evaluation = {n for task in splits.values() for k, v in task.items() if k != "train" for n in v}
    assert meta["used"]["object_train"] and not set(meta["used"]["object_train"]) & evaluation
    assert enc.point_features(torch.randn(1, 32, 3)).shape == (1, 32, lg.FEATURE_DIM)


def test_point_bank_draws_rotated_unit_clouds_without_repeats():
    """Pre-training batches: num_points distinct bank points per cloud, centred, unit radius, a fresh random
    rotation per draw; the same seed gives the same batches."""
    import importlib.util
    from pathlib import Path

    import trimesh

    path = Path(__file__).resolve().parents[1] / "train" / "pretrain_localgeo.py"
    spec = importlib.util.spec_from_file_location("pretrain_localgeo", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    shapes = [trimesh.creation.box(extents=(0.1, 0.2, 0.4)), np.random.default_rng(0).normal(size=(500, 3))]
    bank = script.PointBank(shapes, 256, seed=0, device="cpu")
    clouds = bank.batch([0, 1, 0], 64)
    assert clouds.shape == (3, 64, 3)
    torch.testing.assert_close(clouds.mean(dim=1), torch.zeros(3, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(clouds.norm(dim=-1).amax(dim=1), torch.ones(3))
    for cloud in clouds:
        assert len(torch.unique(cloud, dim=0)) == 64  # no bank point drawn twice
    # the box's long axis (largest-variance direction) points elsewhere in the two draws of shape 0
    axes = [torch.linalg.eigh(c.T @ c).eigenvectors[:, -1] for c in (clouds[0], clouds[2])]
    assert abs(float(axes[0] @ axes[1])) < 0.99
    torch.testing.assert_close(script.PointBank(shapes, 256, seed=0, device="cpu").batch([0, 1, 0], 64), clouds)


def test_cached_and_per_step_modes_feed_the_gather(encoder, rng):
    """Identity rotations: per-step features equal the cached ones (centring removes translation)."""
    import warp as wp
    from conftest import DEVICE

    import dexrep_warp as dw

    pts = [rng.normal(size=(64, 3)) * 0.03 for _ in range(3)]
    clouds = dw.ObjectClouds(pts, [rng.normal(size=(64, 3)) for _ in range(3)], 0.01, device=DEVICE)
    cached = lg.LocalGeoFeatures(encoder, clouds, "cached")
    per_step = lg.LocalGeoFeatures(encoder, clouds, "per_step", chunk=2)
    assert cached().shape == (clouds.num_points, lg.FEATURE_DIM)
    ids = torch.tensor([2, 0, 1, 2])
    pose = torch.zeros(4, 7)
    pose[:, :3] = torch.randn(4, 3)
    pose[:, 6] = 1.0
    torch.testing.assert_close(per_step(pose, ids), cached().view(3, 64, -1)[ids], rtol=1e-4, atol=1e-4)
    # both layouts feed the extractor's gather and give the same f_l here
    hand = dw.HandSpec(
        "probe", (dw.Keypoint("probe", (0.01, 0, 0)), dw.Keypoint("probe", (0, 0.5, 0))), dw.Keypoint("probe")
    )
    ex = dw.DexRepExtractor(hand, ["probe"], clouds, 4)
    body_q = pose.clone()[:, None]
    ex.compute(body_q.to(wp.device_to_torch(DEVICE)), pose.to(wp.device_to_torch(DEVICE)), ids.int())
    f_cached = wp.to_torch(ex.gather_local_geo(cached())).clone()
    f_step = wp.to_torch(ex.gather_local_geo(per_step(pose, ids).contiguous())).clone()
    torch.testing.assert_close(f_step, f_cached, rtol=1e-4, atol=1e-4)
    assert f_cached[:, :64].abs().sum() > 0 and (f_cached[:, 64:] == 0).all()  # second keypoint: nothing near
    pose[:, 3:] = torch.tensor([0.0, 0.0, 1.0, 0.0])  # a half turn: the authors' features change with rotation
    assert not torch.allclose(per_step(pose, ids), cached().view(3, 64, -1)[ids], atol=1e-3)
    with pytest.raises(ValueError, match="mode='dense'"):
        lg.LocalGeoFeatures(encoder, clouds, "dense")


REFERENCE = Path(__file__).parent / "data" / "localgeo_shipped_reference.npz"


def reference_cloud() -> torch.Tensor:
    """128 points on a squashed Fibonacci sphere: fixed input for the shipped encoder's stored output."""
    i = np.arange(128) + 0.5
    z = 1 - 2 * i / 128
    r, phi = np.sqrt(1 - z * z), np.pi * (1 + 5**0.5) * i
    return torch.tensor(np.stack([r * np.cos(phi), 0.6 * r * np.sin(phi), 0.8 * z], -1)[None], dtype=torch.float32)


def test_shipped_weights_load_and_reproduce_their_stored_output():
    """The shipped encoder loads and gives the per-point features stored beside it when it was trained.

    After re-training: DEXREP_WRITE_REFERENCE=1 python -m pytest tests/test_localgeo.py -k stored
    """
    encoder, meta = lg.load_encoder(lg.SHIPPED_ENCODER)
    assert meta.get("heldout_chamfer") is not None and meta.get("used")
    with torch.no_grad():
        features = encoder.point_features(reference_cloud())[0].numpy()
    assert features.shape == (128, 64) and np.isfinite(features).all()
    if os.environ.get("DEXREP_WRITE_REFERENCE"):
        REFERENCE.parent.mkdir(exist_ok=True)
        np.savez_compressed(REFERENCE, features=features)
    np.testing.assert_allclose(features, np.load(REFERENCE)["features"], rtol=1e-4, atol=1e-5)

"""Shared fixtures: random object sets and hand poses on Warp's CPU device (the real kernels, no GPU)."""

from __future__ import annotations

import os
import zlib

import numpy as np
import pytest
import trimesh
import warp as wp
from scipy.spatial.transform import Rotation

import dexrep_warp as dw

wp.config.quiet = True
# CI runs on Warp's CPU device; DEXREP_TEST_DEVICE=cuda:0 runs the same checks on a GPU.
DEVICE = os.environ.get("DEXREP_TEST_DEVICE", "cpu")

# The Shadow spec's links plus two bodies without keypoints, in a fixed "model" order.
BODY_NAMES = [
    "robot0:hand mount",
    "robot0:palm",
    *[f"robot0:{f}{part}" for f in ("ff", "mf", "rf", "lf", "th") for part in ("distal", "middle")],
    "robot0:ffproximal",
    "robot0:mfproximal",
    "robot0:rfproximal",
    "robot0:lfmetacarpal",
    "robot0:thproximal",
    "robot0:thbase",
]


def pytest_report_header(config):
    return f"dexrep random seed: {SEED} (set DEXREP_TEST_SEED to repeat a run)"


# Fresh seed every run unless pinned, so the random tests explore new inputs; it is printed in the header
# and in every assertion message.
SEED = int(os.environ.get("DEXREP_TEST_SEED", np.random.SeedSequence().entropy % (2**32)))


@pytest.fixture
def rng(request):
    # one stream per test, derived from the run's seed and the test's name
    return np.random.default_rng([SEED, zlib.crc32(request.node.name.encode())])


def random_meshes(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """Objects of hand size (3-12 cm): a sphere, a box, a cylinder and two random convex hulls."""
    meshes = [
        trimesh.creation.icosphere(subdivisions=3, radius=rng.uniform(0.02, 0.05)),
        trimesh.creation.box(extents=rng.uniform(0.03, 0.12, size=3)),
        trimesh.creation.cylinder(radius=rng.uniform(0.015, 0.04), height=rng.uniform(0.04, 0.12)),
    ]
    for _ in range(2):
        meshes.append(trimesh.convex.convex_hull(rng.normal(size=(40, 3)) * rng.uniform(0.01, 0.04, size=3)))
    return meshes


def object_clouds(rng, cfg: dw.DexRepConfig, num_points=2048, with_single_point=True, grids="per_object"):
    """Random object set; the last object is a one-point cloud when ``with_single_point``."""
    meshes = random_meshes(rng)
    pts, nrm = [], []
    for m in meshes:
        p, n = dw.sample_surface(m, num_points, seed=int(rng.integers(1 << 30)))
        pts.append(p)
        nrm.append(n)
    if with_single_point:
        pts.append(rng.normal(size=(1, 3)) * 0.01)
        nrm.append(rng.normal(size=(1, 3)))
    return dw.ObjectClouds(pts, nrm, cfg.hash_cell_size, device=DEVICE, grids=grids)


def random_poses(rng, n: int, scale: float) -> np.ndarray:
    p = rng.normal(size=(n, 3)) * scale
    q = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_quat()
    return np.concatenate([p, q], axis=1)


def random_scene(rng, num_envs: int, num_objects: int, reach: float = 0.15):
    """Object poses and ids, and body poses spread from inside the object to beyond ``reach``.

    Returns float64 (E, 7) object poses, (E,) int32 ids and (E, B, 7) body poses.
    """
    obj = random_poses(rng, num_envs, 0.05)
    ids = rng.integers(0, num_objects, num_envs).astype(np.int32)
    bodies = random_poses(rng, num_envs * len(BODY_NAMES), 1.0).reshape(num_envs, len(BODY_NAMES), 7)
    direction = rng.normal(size=(num_envs, len(BODY_NAMES), 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = rng.uniform(0.0, reach, size=(num_envs, len(BODY_NAMES), 1))
    bodies[..., :3] = obj[:, None, :3] + direction * radius
    return obj, ids, bodies


def to_wp(x: np.ndarray, dtype) -> wp.array:
    return wp.array(
        np.ascontiguousarray(x, dtype=np.float32 if dtype != wp.int32 else np.int32), dtype=dtype, device=DEVICE
    )

"""Plain numpy/scipy DexRep, in float64: the definition the Warp kernels are tested against.

Slow (a KD-tree per env) and simple on purpose. Poses are (..., 7) arrays [px, py, pz, qx, qy, qz, qw],
Warp's transform layout.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dexrep_warp.config import DexRepConfig

# Points closer than this to a voxel face (or a distance closer than this to a threshold) may fall on either
# side in float32; the reference reports such cases as "either" instead of guessing.
AMBIGUITY = 1e-5


def apply_pose(pose: np.ndarray, x: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(pose[3:7]).apply(x) + pose[:3]


def invert_pose(pose: np.ndarray, x: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(pose[3:7]).inv().apply(x - pose[:3])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a * b as poses."""
    ra, rb = Rotation.from_quat(a[3:7]), Rotation.from_quat(b[3:7])
    return np.concatenate([ra.apply(b[:3]) + a[:3], (ra * rb).as_quat()])


def keypoints_world(link_pose: np.ndarray, kp_body: np.ndarray, kp_offset: np.ndarray) -> np.ndarray:
    """(n, 3) keypoints of one env from its (B, 7) body poses."""
    return np.stack([apply_pose(link_pose[b], o) for b, o in zip(kp_body, kp_offset)])


def surface(kp: np.ndarray, cloud: np.ndarray, normals: np.ndarray, cfg: DexRepConfig):
    """Nearest cloud point of each keypoint (all in one frame). Returns (distance clipped at sigma_max,
    normal or 0, index or -1, unclipped nearest distance)."""
    tree = cKDTree(cloud)
    d, idx = tree.query(kp, k=1)
    inside = d <= cfg.sigma_max
    dist = np.where(inside, d, cfg.sigma_max)
    nrm = np.where(inside[:, None], normals[np.minimum(idx, len(cloud) - 1)], 0.0)
    return dist, nrm, np.where(inside, idx, -1), d


def surface_vector(dist: np.ndarray, normals: np.ndarray, cfg: DexRepConfig) -> np.ndarray:
    """Pack per-keypoint distances and normals into the 4n layout of ``cfg``."""
    d = dist / cfg.sigma_max if cfg.normalize_distance else dist
    if cfg.surface_layout == "normals_first":
        return np.concatenate([normals.reshape(-1), d])
    return np.concatenate([d[:, None], normals], axis=1).reshape(-1)


def occupancy_bounds(cloud_anchor: np.ndarray, cfg: DexRepConfig) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy of a cloud given in the anchor frame, as (surely occupied, possibly occupied) 0/1 arrays.

    The two differ only where a point lies within AMBIGUITY of a voxel face (or, in near_center mode, a
    point's distance to a centre lies within AMBIGUITY of voxel_size / 2).
    """
    R, lv = cfg.resolution, cfg.voxel_size
    lower = np.zeros((R, R, R))
    upper = np.zeros((R, R, R))
    if cfg.occupancy_mode == "any_point":
        g = cloud_anchor / lv + 0.5 * R

        def mark(out, coords):
            idx = np.floor(coords).astype(np.int64)
            sel = idx[((idx >= 0) & (idx < R)).all(1)]
            out[sel[:, 0], sel[:, 1], sel[:, 2]] = 1

        near_face = (np.abs(g - np.round(g)) * lv < AMBIGUITY).any(1)
        mark(lower, g[~near_face])
        for shift in np.stack(np.meshgrid(*[[-1.0, 0.0, 1.0]] * 3), -1).reshape(-1, 3):
            mark(upper, g + shift * (AMBIGUITY / lv))
    else:
        axis = (np.arange(R) + 0.5 - 0.5 * R) * lv
        centers = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
        d, _ = cKDTree(cloud_anchor).query(centers, k=1)
        lower = (d <= 0.5 * lv - AMBIGUITY).astype(float).reshape(R, R, R)
        upper = (d <= 0.5 * lv + AMBIGUITY).astype(float).reshape(R, R, R)
    return lower.reshape(-1), upper.reshape(-1)


def dexrep_env(
    cloud: np.ndarray,
    normals: np.ndarray,
    cloud_to_world: np.ndarray,
    link_pose: np.ndarray,
    kp_body: np.ndarray,
    kp_offset: np.ndarray,
    anchor_body: int,
    anchor_offset: np.ndarray,
    cfg: DexRepConfig,
) -> dict[str, np.ndarray]:
    """DexRep of one env: cloud and normals in the cloud frame, cloud_to_world its pose."""
    kp = keypoints_world(link_pose, kp_body, kp_offset)
    world_cloud = apply_pose(cloud_to_world, cloud)
    world_normals = Rotation.from_quat(cloud_to_world[3:7]).apply(normals)
    dist, nrm, idx, raw = surface(kp, world_cloud, world_normals, cfg)
    anchor = compose(link_pose[anchor_body], np.concatenate([anchor_offset, [0, 0, 0, 1]]))
    occ_lo, occ_hi = occupancy_bounds(invert_pose(anchor, world_cloud), cfg)
    return {
        "keypoints": kp,
        "distance": dist,
        "normal": nrm,
        "index": idx,
        "raw_distance": raw,
        "surface": surface_vector(dist, nrm, cfg),
        "occupancy_lower": occ_lo,
        "occupancy_upper": occ_hi,
    }

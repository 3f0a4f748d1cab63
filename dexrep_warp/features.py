"""Batched DexRep features for one hand in every env: Surface, Occupancy and the Local-Geo gather."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import warp as wp

from dexrep_warp.arrays import as_warp
from dexrep_warp.clouds import ObjectClouds, WorldClouds
from dexrep_warp.config import HandSpec
from dexrep_warp.kernels import dexrep as K

# threads per keypoint when scan_splits is None: the fastest of each search at 8192 envs on an H100 (docs/benchmarks.md)
DEFAULT_SPLITS = {"scan": 8, "chunks": 2}
OCCUPANCY_KERNELS = ("auto", "scatter", "block")


def resolve_links(links: Sequence[str], body_names: Sequence[str], what: str) -> list[int]:
    """Index of each link in ``body_names``: an exact name, else the unique name whose last component
    after '/' or ':' equals the link, else the unique one whose last component ends in '_' + link (USD prim
    names such as ``/reach/robot0_ffdistal`` for the MJCF body ``robot0:ffdistal``)."""
    leaves = [re.split(r"[/:]", name)[-1] for name in body_names]
    exact = {name: i for i, name in enumerate(body_names)}
    out = []
    for link in links:
        if link in exact:
            out.append(exact[link])
            continue
        hits = [i for i, leaf in enumerate(leaves) if leaf == link]
        if not hits:
            hits = [i for i, leaf in enumerate(leaves) if leaf.endswith("_" + link)]
        if len(hits) != 1:
            shown = ", ".join(list(body_names)[:8]) + (", ..." if len(body_names) > 8 else "")
            problem = "matches several bodies" if hits else "is not a body of the model"
            raise ValueError(f"{what}: link {link!r} {problem} (bodies: {shown}); fix the HandSpec link names")
        out.append(hits[0])
    return out


class DexRepExtractor:
    """DexRep of one hand in ``num_envs`` envs, written into preallocated device arrays.

    Args:
        hand: keypoints, anchor and feature parameters (``hand.config``).
        body_names: names of one env's bodies, in the order of ``body_q``'s second axis.
        clouds: :class:`ObjectClouds` (rigid objects, env -> object id) or :class:`WorldClouds`
            (per-env world-frame clouds, rebuilt every step). Its ``cell_size`` should be
            ``hand.config.hash_cell_size``.
        num_envs: number of envs E.

    Outputs (updated in place by :meth:`compute`; ``wp.to_torch`` gives zero-copy tensors):
        surface (E, 4n): distances (clipped at sigma_max, scaled by 1/sigma_max unless
            normalize_distance is off) and world-frame unit normals of each keypoint's nearest cloud point.
            Nothing within sigma_max: distance sigma_max (1.0 scaled), normal (0, 0, 0).
        occupancy (E, R^3): 0/1 voxels in the anchor frame, x-major: (i, j, k) -> (i * R + j) * R + k.
        nearest_index (E, n) int32: the nearest point's index within the env's cloud, -1 if none.
        keypoints (E, n) vec3: world keypoint positions.
        local_geo (E, D n): filled by :meth:`gather_local_geo`.

    For handover, make one extractor per hand over the same clouds.

    nearest_search: the search in use (``config.nearest_search`` with "auto" resolved for these clouds).
    scan_splits: threads per keypoint of the "scan" search (each scans every scan_splits-th point) and of the
        "chunks" search (each takes every scan_splits-th chunk); None picks the fastest measured at 8192 envs on an
        H100 (scan 8, chunks 2; docs/benchmarks.md). "chunks_block" always runs one 32-thread block per keypoint
        (one thread per block on Warp's CPU device unless ``wp.config.enable_cpu_blocks`` is set).
    occupancy_kernel: "scatter" (zero the grids, then one thread per cloud point writes its voxel), "block"
        (one block per env builds its grid in shared memory and stores it whole; the same voxels) or "auto"
        (default): the faster on an H100, "block" for the paper's occupancy and "scatter" for the authors' (whose
        up to 8 voxels per point cost the block kernel 8 barriers per round). The attribute holds the one in use.
    """

    def __init__(
        self,
        hand: HandSpec,
        body_names: Sequence[str],
        clouds: ObjectClouds | WorldClouds,
        num_envs: int,
        scan_splits: int | None = None,
        occupancy_kernel: str = "auto",
    ):
        if not isinstance(clouds, (ObjectClouds, WorldClouds)):
            raise ValueError(
                f"DexRepExtractor: clouds must be ObjectClouds or WorldClouds, got {type(clouds).__name__}"
            )
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"DexRepExtractor: num_envs must be a positive int, got {num_envs!r}")
        if hand.num_keypoints == 0:
            raise ValueError(f"DexRepExtractor: hand {hand.name!r} has no keypoints")
        search = hand.config.nearest_search
        if search == "auto":
            search = "chunks_block" if isinstance(clouds, ObjectClouds) else "scan"
        if scan_splits is None:
            scan_splits = DEFAULT_SPLITS.get(search, 1)
        if occupancy_kernel not in OCCUPANCY_KERNELS:
            raise ValueError(f"DexRepExtractor: occupancy_kernel={occupancy_kernel!r}; use one of {OCCUPANCY_KERNELS}")
        if not (isinstance(scan_splits, int) and scan_splits >= 1):
            raise ValueError(f"DexRepExtractor: scan_splits must be a positive int, got {scan_splits!r}")
        if search == "hashgrid" and clouds.grid_ids is None:
            raise ValueError(
                "DexRepExtractor: nearest_search='hashgrid' needs clouds built with a cell_size (got cell_size=None)"
            )
        if search in ("chunks", "chunks_block") and not isinstance(clouds, ObjectClouds):
            raise ValueError(
                f"DexRepExtractor: nearest_search={search!r} needs ObjectClouds (WorldClouds change every step and "
                "have no chunks); use nearest_search='scan'"
            )
        if isinstance(clouds, WorldClouds) and clouds.num_clouds != num_envs:
            raise ValueError(f"DexRepExtractor: WorldClouds holds {clouds.num_clouds} envs, num_envs is {num_envs}")
        self.hand = hand
        self.config = hand.config
        self.nearest_search = search
        if occupancy_kernel == "auto":  # the faster of the two for each definition on an H100 (docs/benchmarks.md)
            occupancy_kernel = "block" if hand.config.occupancy_mode == "any_point" else "scatter"
        self.occupancy_kernel = occupancy_kernel
        self.clouds = clouds
        self.device = clouds.device
        self.num_envs = num_envs
        self.num_bodies = len(body_names)
        what = f"DexRepExtractor(hand={hand.name!r})"
        kp_body = resolve_links([k.link for k in hand.keypoints], body_names, what)
        (self.anchor_body,) = resolve_links([hand.anchor.link], body_names, what)
        offsets = np.array([k.offset for k in hand.keypoints], dtype=np.float32).reshape(-1, 3)
        if not np.isfinite(offsets).all() or not np.isfinite(hand.anchor.offset).all():
            raise ValueError(f"{what}: keypoint or anchor offsets are not finite")
        self.keypoint_body = wp.array(np.array(kp_body, dtype=np.int32), dtype=wp.int32, device=self.device)
        self.keypoint_offset = wp.array(offsets, dtype=wp.vec3, device=self.device)
        self.anchor_offset = wp.transform(wp.vec3(*hand.anchor.offset), wp.quat_identity())

        n, cfg = hand.num_keypoints, self.config
        self.num_keypoints = n
        self.surface = wp.zeros((num_envs, 4 * n), dtype=wp.float32, device=self.device)
        self.occupancy = wp.zeros((num_envs, cfg.num_voxels), dtype=wp.float32, device=self.device)
        self.nearest_index = wp.full((num_envs, n), -1, dtype=wp.int32, device=self.device)
        self.keypoints = wp.zeros((num_envs, n), dtype=wp.vec3, device=self.device)
        self._cloud_to_anchor = wp.zeros(num_envs, dtype=wp.transform, device=self.device)
        if search in ("scan", "chunks"):  # per-split candidates, reduced by a second kernel
            self._candidate_d2 = wp.zeros((num_envs, n, scan_splits), dtype=wp.float32, device=self.device)
            self._candidate_local = wp.zeros((num_envs, n, scan_splits), dtype=wp.int32, device=self.device)
        self.local_geo: wp.array | None = None
        self._local_geo_vec4: wp.array | None = None  # local_geo seen as vec4, for the four-channel gather
        self._env_slot: wp.array | None = None  # env -> cloud of the last compute(), for the gather
        self._checked_inputs = False

    # ------------------------------------------------------------------ inputs
    def _bind_inputs(self, body_q, object_pose, object_id):
        E, B = self.num_envs, self.num_bodies
        what = f"DexRepExtractor(hand={self.hand.name!r}).compute"
        if isinstance(body_q, wp.array) and body_q.ndim == 1 and body_q.shape[0] == E * B:
            body_q = body_q.reshape((E, B))  # Newton's flat body_q of identical worlds
        body_q = as_warp(body_q, wp.transform, (E, B), f"{what} body_q", self.device)
        if isinstance(self.clouds, WorldClouds):
            if object_pose is not None or object_id is not None:
                raise ValueError(f"{what}: WorldClouds are in the world frame; pass no object_pose/object_id")
            return body_q, self.clouds.env_slot, self.clouds.identity
        if object_pose is None or object_id is None:
            raise ValueError(f"{what}: ObjectClouds need object_pose (E,) transforms and object_id (E,) int32")
        object_pose = as_warp(object_pose, wp.transform, (E,), f"{what} object_pose", self.device)
        object_id = as_warp(object_id, wp.int32, (E,), f"{what} object_id", self.device)
        return body_q, object_id, object_pose

    def _check_values_once(self, body_q, env_slot, cloud_to_world):
        # One host copy on the first call only: the step itself never syncs.
        what = f"DexRepExtractor(hand={self.hand.name!r}).compute"
        bodies, objects = body_q.numpy(), cloud_to_world.numpy()
        if not np.isfinite(bodies).all():
            raise ValueError(f"{what}: body_q has non-finite poses; check the simulation state before the first call")
        if not np.isfinite(objects).all():
            raise ValueError(f"{what}: object_pose has non-finite entries")
        # the kernels normalise quaternions; a zero one is no rotation (later calls read it as nothing near)
        for name, poses in (("body_q", bodies), ("object_pose", objects)):
            if (np.linalg.norm(poses[..., 3:7], axis=-1) < 1e-12).any():
                raise ValueError(f"{what}: {name} has zero-length quaternions; pass (x, y, z, w) rotations")
        ids = env_slot.numpy()
        if ids.min() < 0 or ids.max() >= self.clouds.num_clouds:
            raise ValueError(
                f"{what}: object_id must lie in [0, {self.clouds.num_clouds}), got [{ids.min()}, {ids.max()}]"
            )
        self._checked_inputs = True

    # ------------------------------------------------------------------ features
    def compute(self, body_q, object_pose=None, object_id=None):
        """Fill surface, occupancy, nearest_index and keypoints.

        body_q: (E, B) transforms of every body of each env (or Newton's flat (E * B,) body_q).
        object_pose: (E,) object transforms, object_id: (E,) int32 -- for ObjectClouds only.
        Quaternions need not be of unit length (the kernels normalise them); a zero one is rejected like a
        non-finite pose on the first call and reads as nothing near after.
        Launches only (no host sync after the first call), so it can be captured in a CUDA graph.
        """
        body_q, env_slot, cloud_to_world = self._bind_inputs(body_q, object_pose, object_id)
        if not self._checked_inputs:
            self._check_values_once(body_q, env_slot, cloud_to_world)
        self._env_slot = env_slot
        cfg, c = self.config, self.clouds
        E, n = self.num_envs, self.num_keypoints
        distance_scale = 1.0 / cfg.sigma_max if cfg.normalize_distance else 1.0
        normals_first = int(cfg.surface_layout == "normals_first")
        keypoints = [env_slot, cloud_to_world, body_q, self.keypoint_body, self.keypoint_offset]
        if self.nearest_search in ("chunks", "chunks_block"):
            chunks = [c.chunk_points, c.chunk_point_local, c.chunk_begin, c.chunk_end, c.chunk_lower, c.chunk_upper,
                      c.slot_chunk_start, c.slot_chunk_count, c.slot_lower, c.slot_upper]  # fmt: skip
        if self.nearest_search == "chunks_block":
            wp.launch_tiled(
                K.nearest_chunks_block_kernel,
                dim=(E, n),
                inputs=chunks + [c.normals, c.slot_start] + keypoints + [cfg.sigma_max, distance_scale, normals_first],
                outputs=[self.surface, self.nearest_index, self.keypoints],
                block_dim=K.CHUNK_BLOCK_DIM,
                device=self.device,
            )
        elif self.nearest_search == "hashgrid":
            wp.launch(
                K.surface_kernel,
                dim=(E, n),
                inputs=[c.grid_ids, c.points, c.normals, c.slot_start, c.slot_lower, c.slot_upper] + keypoints
                + [cfg.sigma_max, cfg.search_radius, distance_scale, normals_first],
                outputs=[self.surface, self.nearest_index, self.keypoints],
                device=self.device,
            )  # fmt: skip
        else:  # "scan" or "chunks": each split's best candidate, then the best of them
            if self.nearest_search == "chunks":
                kernel, cloud = K.nearest_chunks_kernel, chunks
            else:
                kernel = K.nearest_scan_kernel
                cloud = [c.points, c.slot_start, c.slot_count, c.slot_lower, c.slot_upper]
            wp.launch(kernel, dim=self._candidate_d2.shape, inputs=cloud + keypoints + [cfg.sigma_max],
                      outputs=[self._candidate_d2, self._candidate_local], device=self.device)  # fmt: skip
            wp.launch(
                K.surface_from_candidates_kernel,
                dim=(E, n),
                inputs=[
                    self._candidate_d2, self._candidate_local, c.normals, c.slot_start, env_slot, cloud_to_world,
                    body_q, self.keypoint_body, self.keypoint_offset, cfg.sigma_max, distance_scale, normals_first,
                ],
                outputs=[self.surface, self.nearest_index, self.keypoints],
                device=self.device,
            )  # fmt: skip
        # both occupancy definitions scatter the cloud's points into the voxels (O(points) per env); rigid clouds
        # in chunk order, so that neighbouring threads write the same few voxels
        scatter_points = c.chunk_points if isinstance(c, ObjectClouds) else c.points
        anchor = [body_q, self.anchor_body, self.anchor_offset]
        voxels = [cfg.voxel_size, 1.0 / cfg.voxel_size, cfg.resolution, int(cfg.occupancy_mode == "near_center")]
        cloud = [scatter_points, c.slot_start, c.slot_count, env_slot]
        if self.occupancy_kernel == "block":
            kernel = K.occupancy_block_kernel(cfg.num_voxels)
            wp.launch_tiled(kernel, dim=E, inputs=cloud + [cloud_to_world, *anchor] + voxels, outputs=[self.occupancy],
                            block_dim=K.OCCUPANCY_BLOCK_DIM, device=self.device)  # fmt: skip
        else:
            self.occupancy.zero_()
            wp.launch(K.cloud_to_anchor_kernel, dim=E, inputs=[cloud_to_world, *anchor],
                      outputs=[self._cloud_to_anchor], device=self.device)  # fmt: skip
            wp.launch(K.occupancy_kernel, dim=(E, c.max_count), inputs=cloud + [self._cloud_to_anchor] + voxels,
                      outputs=[self.occupancy], device=self.device)  # fmt: skip

    def gather_local_geo(self, point_features) -> wp.array:
        """Fill and return local_geo (E, D n): each keypoint's nearest point's feature row, zeros if none.

        point_features: (total cloud points, D) float32 -- one row per point of ObjectClouds, in its order
        (features cached per object type) -- or (E, P, D) -- per env, P >= the clouds' max point count
        (features recomputed every step). Uses the indices of the last :meth:`compute`: no second search.
        """
        what = f"DexRepExtractor(hand={self.hand.name!r}).gather_local_geo point_features"
        shape = tuple(point_features.shape)
        if len(shape) == 3:
            E, P, D = shape
            if E != self.num_envs or P < self.clouds.max_count:
                raise ValueError(
                    f"{what}: per-env features need shape ({self.num_envs}, >= {self.clouds.max_count}, D), got {shape}"
                )
            rows_per_env = P
            flat_shape = (E * P, D)
            point_features = point_features.reshape(flat_shape)  # a view for wp.array and contiguous tensors
        elif len(shape) == 2:
            if isinstance(self.clouds, WorldClouds):
                raise ValueError(f"{what}: WorldClouds change every step; pass per-env features (E, P, D)")
            if shape[0] != self.clouds.num_points:
                raise ValueError(f"{what}: need one row per cloud point ({self.clouds.num_points}, D), got {shape}")
            rows_per_env = 0
            flat_shape = shape
        else:
            raise ValueError(f"{what}: need (points, D) or (E, P, D), got shape {shape}")
        features = as_warp(point_features, wp.float32, flat_shape, what, self.device)
        dim = flat_shape[1]
        if self.local_geo is None or self.local_geo.shape[1] != dim * self.num_keypoints:
            self.local_geo = wp.zeros((self.num_envs, dim * self.num_keypoints), dtype=wp.float32, device=self.device)
            self._local_geo_vec4 = _vec4_view(self.local_geo) if dim % 4 == 0 else None  # made once, not per call
        if self._env_slot is None:
            raise ValueError(f"{what}: call compute() first; the gather reuses its nearest-point indices")
        src, dst = features, self.local_geo
        if self._local_geo_vec4 is not None and features.is_contiguous and features.ptr % 16 == 0:
            src, dst = _vec4_view(features), self._local_geo_vec4  # four channels per thread
        wp.launch(
            K.gather_local_geo_kernel,
            dim=(self.num_envs, self.num_keypoints, src.shape[1]),
            inputs=[src, rows_per_env, self.clouds.slot_start, self._env_slot, self.nearest_index],
            outputs=[dst],
            device=self.device,
        )
        return self.local_geo


def _vec4_view(a: wp.array) -> wp.array:
    """A contiguous, 16-byte-aligned (rows, 4k) float32 array as (rows, k) vec4: the same memory (``a`` owns it)."""
    return wp.array(ptr=a.ptr, dtype=wp.vec4, shape=(a.shape[0], a.shape[1] // 4), device=a.device)

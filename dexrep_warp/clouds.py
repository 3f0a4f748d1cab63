"""Object point clouds held once on the device, and per-step clouds rebuilt every step.

Object clouds get a ``wp.HashGrid`` each by default; per-step clouds share one grid built with group ids
(cloud ``s`` is group ``s``), so a query visits only its own cloud's points even where clouds overlap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from dexrep_warp.arrays import as_warp
from dexrep_warp.kernels import dexrep as K

# Points per chunk of the "chunks" search; a warp's width, so that a thread scans one chunk per pass.
CHUNK_POINTS = 32


def spatial_chunks(points: np.ndarray, chunk_points: int = CHUNK_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Order the points so that consecutive runs of ``chunk_points`` are spatially compact: halve the set
    along its widest axis (at a multiple of chunk_points, so every chunk but the last of a branch is full)
    until a piece fits in one chunk. Returns the new order (indices into ``points``) and each chunk's size."""
    order, sizes = [], []
    stack = [np.arange(len(points))]
    while stack:  # depth first, left before right: neighbouring chunks lie near each other
        idx = stack.pop()
        if len(idx) <= chunk_points:
            order.append(idx)
            sizes.append(len(idx))
            continue
        p = points[idx]
        axis = int(np.argmax(p.max(0) - p.min(0)))
        idx = idx[np.argsort(p[:, axis], kind="stable")]
        half = chunk_points * -(-len(idx) // (2 * chunk_points))  # ceil(chunks / 2) full chunks go left
        stack += [idx[half:], idx[:half]]
    return np.concatenate(order), np.array(sizes, dtype=np.int32)


def _grid_dims(num_points: int) -> int:
    # About one bucket per point, at most 128^3: enough that distinct cells rarely share a bucket.
    side = 16
    while side < 128 and side**3 < num_points:
        side *= 2
    return side


class ObjectClouds:
    """Rigid clouds, one per object type, in the object's own frame; the grid is built once.

    points, normals: one (P_k, 3) array per object type (P_k >= 1 may differ between types). Normals are
    normalised here; a zero normal is rejected.
    cell_size: hash-grid cell width, or None for no hash grids (enough for the "scan" and "chunks" searches).
    grids: "per_object" (a hash grid per object type) or "grouped" (one grid, a group per type; each
        query then binary-searches its group inside every cell it visits).
    """

    def __init__(
        self,
        points: Sequence[np.ndarray],
        normals: Sequence[np.ndarray],
        cell_size: float | None,
        device=None,
        names: Sequence[str] | None = None,
        grids: str = "per_object",
    ):
        if len(points) == 0:
            raise ValueError("ObjectClouds: points is empty; pass one (P, 3) array per object type")
        if len(normals) != len(points):
            raise ValueError(f"ObjectClouds: {len(points)} point arrays but {len(normals)} normal arrays")
        if names is not None and len(names) != len(points):
            raise ValueError(f"ObjectClouds: {len(points)} clouds but {len(names)} names")
        if cell_size is not None and not (np.isfinite(cell_size) and cell_size > 0):
            raise ValueError(f"ObjectClouds: cell_size must be positive or None, got {cell_size!r}")
        pts, nrm = [], []
        for k, (p, n) in enumerate(zip(points, normals)):
            p = np.asarray(p, dtype=np.float64)
            n = np.asarray(n, dtype=np.float64)
            label = names[k] if names is not None else f"#{k}"
            if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
                raise ValueError(f"ObjectClouds: cloud {label} has shape {p.shape}; need (P, 3) with P >= 1")
            if n.shape != p.shape:
                raise ValueError(f"ObjectClouds: cloud {label} normals have shape {n.shape}, points {p.shape}")
            if not (np.isfinite(p).all() and np.isfinite(n).all()):
                raise ValueError(f"ObjectClouds: cloud {label} has non-finite points or normals")
            length = np.linalg.norm(n, axis=1)
            if (length < 1e-8).any():
                raise ValueError(f"ObjectClouds: cloud {label} has zero-length normals")
            pts.append(p)
            nrm.append(n / length[:, None])

        self.device = wp.get_device(device)
        self.names = list(names) if names is not None else [f"object_{k}" for k in range(len(pts))]
        self.cell_size = None if cell_size is None else float(cell_size)
        counts = np.array([len(p) for p in pts], dtype=np.int32)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
        flat = np.concatenate(pts)
        flat32 = flat.astype(np.float32)
        groups = np.repeat(np.arange(len(pts), dtype=np.int32), counts)

        self.num_clouds = len(pts)
        self.max_count = int(counts.max())
        self.counts_host = counts
        self.starts_host = starts
        self.points = wp.array(flat32, dtype=wp.vec3, device=self.device)
        self.normals = wp.array(np.concatenate(nrm).astype(np.float32), dtype=wp.vec3, device=self.device)
        self.slot_start = wp.array(starts, dtype=wp.int32, device=self.device)
        self.slot_count = wp.array(counts, dtype=wp.int32, device=self.device)
        # bounding boxes that clip the queries, from the float32 points the kernels read
        bounds = [(flat32[s : s + c].min(0), flat32[s : s + c].max(0)) for s, c in zip(starts, counts)]
        self.slot_lower = wp.array(np.stack([b[0] for b in bounds]), dtype=wp.vec3, device=self.device)
        self.slot_upper = wp.array(np.stack([b[1] for b in bounds]), dtype=wp.vec3, device=self.device)
        self._build_chunks(flat32, starts, counts)
        if grids not in ("per_object", "grouped"):
            raise ValueError(f"ObjectClouds: grids={grids!r}; use 'per_object' or 'grouped'")
        self.grids = []
        self.grid_ids = None
        if self.cell_size is None:
            return
        if grids == "grouped":
            self._groups = wp.array(groups, dtype=wp.int32, device=self.device)
            dim = _grid_dims(len(flat))
            self.grids.append(wp.HashGrid(dim, dim, dim, device=self.device))
            self.grids[0].build(self.points, self.cell_size, groups=self._groups)
        else:
            for s, c in zip(starts, counts):
                dim = _grid_dims(int(c))
                grid = wp.HashGrid(dim, dim, dim, device=self.device)
                grid.build(self.points[int(s) : int(s + c)], self.cell_size)
                self.grids.append(grid)
        # The kernels treat a single grid as shared and grouped; for one object type its own grid reads the
        # same way (no groups were built, so the group filter is a no-op and indices start at 0).
        self.grid_ids = wp.array([g.id for g in self.grids], dtype=wp.uint64, device=self.device)

    def _build_chunks(self, flat32: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> None:
        """The clouds again, each reordered into spatially compact chunks (:func:`spatial_chunks`) with a
        bounding box per chunk: the "chunks" search skips every chunk whose box is farther than the best point
        found so far, and the occupancy scatter reads these points, so that a warp's stores hit few voxels."""
        order, local, begin, lower, upper, chunk_start, chunk_count = [], [], [], [], [], [], []
        first = 0
        for s, c in zip(starts, counts):
            perm, sizes = spatial_chunks(flat32[s : s + c])
            order.append(s + perm)
            local.append(perm)
            offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            chunk_start.append(first)
            chunk_count.append(len(sizes))
            first += len(sizes)
            for o, n in zip(offsets, sizes):
                pts = flat32[s + perm[o : o + n]]
                begin.append(s + o)
                lower.append(pts.min(0))
                upper.append(pts.max(0))
        dev = self.device
        self.chunk_points = wp.array(flat32[np.concatenate(order)], dtype=wp.vec3, device=dev)
        self.chunk_point_local = wp.array(np.concatenate(local).astype(np.int32), dtype=wp.int32, device=dev)
        end = np.append(np.array(begin[1:], dtype=np.int64), len(flat32))  # chunks tile the flat buffer in order
        self.chunk_begin = wp.array(np.array(begin, dtype=np.int32), dtype=wp.int32, device=dev)
        self.chunk_end = wp.array(end.astype(np.int32), dtype=wp.int32, device=dev)
        self.chunk_lower = wp.array(np.stack(lower), dtype=wp.vec3, device=dev)
        self.chunk_upper = wp.array(np.stack(upper), dtype=wp.vec3, device=dev)
        self.slot_chunk_start = wp.array(np.array(chunk_start, dtype=np.int32), dtype=wp.int32, device=dev)
        self.slot_chunk_count = wp.array(np.array(chunk_count, dtype=np.int32), dtype=wp.int32, device=dev)

    @property
    def num_points(self) -> int:
        return self.points.shape[0]

    @classmethod
    def from_meshes(cls, meshes, cell_size: float, num_points: int = 2048, seed: int = 0, device=None, names=None):
        """Sample ``num_points`` surface points per trimesh mesh (see :func:`sample_surface`)."""
        clouds = [sample_surface(m, num_points, seed=seed + k) for k, m in enumerate(meshes)]
        return cls([c[0] for c in clouds], [c[1] for c in clouds], cell_size, device=device, names=names)


def sample_surface(mesh, num_points: int = 2048, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Uniform area-weighted samples on a trimesh mesh, with normals interpolated from vertex normals.

    This is how the authors built their clouds (docs/paper_fidelity.md); a fixed seed makes it repeatable.
    """
    if len(mesh.faces) == 0:
        raise ValueError("sample_surface: the mesh has no faces")
    rng = np.random.default_rng(seed)
    tri = mesh.triangles
    area = mesh.area_faces
    face = rng.choice(len(area), size=num_points, p=area / area.sum())
    u, v = rng.random(num_points), rng.random(num_points)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    w = 1.0 - u - v
    bary = np.stack([w, u, v], axis=1)
    points = np.einsum("nk,nkd->nd", bary, tri[face])
    vn = mesh.vertex_normals[mesh.faces[face]]
    normals = np.einsum("nk,nkd->nd", bary, vn)
    length = np.linalg.norm(normals, axis=1)
    # where vertex normals cancel (sharp edges can do it) fall back to the face normal
    bad = length < 1e-6
    normals[bad] = mesh.face_normals[face[bad]]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return points, normals


class WorldClouds:
    """Per-env clouds in the world frame that change every step (e.g. from cameras); rebuilt by update().

    Env ``e`` sees cloud ``e``. Each env holds at most ``max_points`` points; ``counts`` says how many of
    them are valid. cell_size None: no hash grid (``nearest_search="scan"``), so update() only copies.
    """

    def __init__(self, num_envs: int, max_points: int, cell_size: float | None, device=None):
        if num_envs < 1 or max_points < 1:
            raise ValueError(f"WorldClouds: need num_envs >= 1 and max_points >= 1, got {num_envs}, {max_points}")
        if cell_size is not None and not (np.isfinite(cell_size) and cell_size > 0):
            raise ValueError(f"WorldClouds: cell_size must be positive or None, got {cell_size!r}")
        self.device = wp.get_device(device)
        self.num_clouds = num_envs
        self.max_count = max_points
        self.cell_size = None if cell_size is None else float(cell_size)
        total = num_envs * max_points
        self.points = wp.zeros(total, dtype=wp.vec3, device=self.device)
        self.normals = wp.zeros(total, dtype=wp.vec3, device=self.device)
        self._groups = wp.full(total, -1, dtype=wp.int32, device=self.device)
        self.slot_start = wp.array(np.arange(num_envs, dtype=np.int32) * max_points, dtype=wp.int32, device=self.device)
        self.slot_count = wp.zeros(num_envs, dtype=wp.int32, device=self.device)
        # no bounds are kept for clouds that move every step: queries are never clipped
        self.slot_lower = wp.full(num_envs, wp.vec3(-1.0e30), dtype=wp.vec3, device=self.device)
        self.slot_upper = wp.full(num_envs, wp.vec3(1.0e30), dtype=wp.vec3, device=self.device)
        self.grid, self.grid_ids = None, None
        if self.cell_size is not None:
            dim = _grid_dims(total)
            self.grid = wp.HashGrid(dim, dim, dim, device=self.device)
            self.grid.reserve(total, with_groups=True)
            self.grid_ids = wp.array([self.grid.id], dtype=wp.uint64, device=self.device)
        self.env_slot = wp.array(np.arange(num_envs, dtype=np.int32), dtype=wp.int32, device=self.device)
        self._checked_counts = False
        self.identity = wp.array(
            np.tile(np.array([0, 0, 0, 0, 0, 0, 1], dtype=np.float32), (num_envs, 1)),
            dtype=wp.transform,
            device=self.device,
        )

    def update(self, points, normals, counts=None):
        """Copy this step's clouds in and rebuild the grid (if any): points, normals (E, max_points) vec3 (or
        (E, max_points, 3) float32 torch tensors); counts (E,) int32 in [0, max_points], default all valid.
        Graph-capturable after the first call, which checks the counts (later ones are clamped on the device)."""
        shape = (self.num_clouds, self.max_count)
        points = as_warp(points, wp.vec3, shape, "WorldClouds.update points", self.device)
        normals = as_warp(normals, wp.vec3, shape, "WorldClouds.update normals", self.device)
        if counts is None:
            self.slot_count.fill_(self.max_count)
        else:
            counts = as_warp(counts, wp.int32, (self.num_clouds,), "WorldClouds.update counts", self.device)
            if not self._checked_counts:  # one host copy, on the first update only: later ones never sync
                host = counts.numpy()
                if host.min() < 0 or host.max() > self.max_count:
                    raise ValueError(
                        f"WorldClouds.update counts must lie in [0, {self.max_count}] (0 to max_points), "
                        f"got [{host.min()}, {host.max()}]; pass the number of valid points of each env"
                    )
            # clamped on the device every call: a bad count later can never read another env's points or past
            # the buffer
            wp.launch(
                K.clamp_counts_kernel,
                dim=self.num_clouds,
                inputs=[counts, self.max_count],
                outputs=[self.slot_count],
                device=self.device,
            )
        self._checked_counts = True
        wp.launch(
            K.stage_world_clouds_kernel,
            dim=shape,
            inputs=[points, normals, self.slot_count],
            outputs=[self.points, self.normals, self._groups],
            device=self.device,
        )
        if self.grid is not None:
            self.grid.build(self.points, self.cell_size, groups=self._groups)

"""What DexRep is computed from: the per-hand keypoint spec and the feature parameters."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

SURFACE_LAYOUTS = ("normals_first", "interleaved")
OCCUPANCY_MODES = ("any_point", "near_center")
NEAREST_SEARCHES = ("auto", "scan", "chunks", "chunks_block", "hashgrid")


@dataclass(frozen=True)
class DexRepConfig:
    """Feature parameters (docs/paper_fidelity.md).

    sigma_max: Surface range in metres: distances are clipped here. A keypoint with no cloud point within
        sigma_max gets distance sigma_max, a zero normal and no Local-Geo row (zeros).
    voxel_size: Occupancy voxel edge l_v in metres.
    resolution: Voxels per axis of the occupancy grid (centred on the anchor).
    normalize_distance: Divide distances by sigma_max so they lie in [0, 1] (the authors' min(d, 0.1) * 10).
    surface_layout: "normals_first" (authors: the n normals, then the n distances) or "interleaved"
        (per keypoint [d, nx, ny, nz], the order of the paper's equation).
    occupancy_mode: "any_point" (paper: a voxel is 1 when any cloud point lies in it) or "near_center"
        (authors' code: 1 when a cloud point lies within voxel_size / 2 of the voxel centre); "paper" and
        "authors" are accepted as aliases and stored as these names.
    nearest_search: How Surface finds each keypoint's nearest point, all exact: "scan" (every point of
        the env's cloud, split over several threads per keypoint), "chunks" (the cloud in spatially compact
        chunks of 32 points; chunks whose bounding box is farther than the best point so far are skipped;
        ObjectClouds only), "chunks_block" (the same chunks searched nearest box first by one 32-thread block
        per keypoint, each thread one point of a chunk; ObjectClouds only), "hashgrid" (``wp.HashGrid``
        queries with a radius growing up to sigma_max) or
        "auto" (default): the fastest measured on an H100 for the clouds given, "chunks_block" for ObjectClouds
        and "scan" for WorldClouds (docs/benchmarks.md).
    cell_size: Hash-grid cell width for "hashgrid"; None picks voxel_size.
    first_search_radius: First radius of the hash-grid search (it doubles up to sigma_max); None picks
        the cell size.
    """

    sigma_max: float = 0.1
    voxel_size: float = 0.01
    resolution: int = 10
    normalize_distance: bool = True
    surface_layout: str = "normals_first"
    occupancy_mode: str = "any_point"
    nearest_search: str = "auto"
    cell_size: float | None = None
    first_search_radius: float | None = None

    def __post_init__(self):
        for name in ("sigma_max", "voxel_size"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"DexRepConfig.{name} must be a positive finite number of metres, got {value!r}")
        if not (isinstance(self.resolution, int) and self.resolution > 0):
            raise ValueError(f"DexRepConfig.resolution must be a positive int, got {self.resolution!r}")
        if self.surface_layout not in SURFACE_LAYOUTS:
            raise ValueError(f"DexRepConfig.surface_layout={self.surface_layout!r}; use one of {SURFACE_LAYOUTS}")
        # the README's names for the two definitions; stored as the canonical name, so that equality, hashing and
        # the code downstream see one name (the dataclass is frozen, hence object.__setattr__)
        aliases = {"paper": "any_point", "authors": "near_center"}
        if self.occupancy_mode in aliases:
            object.__setattr__(self, "occupancy_mode", aliases[self.occupancy_mode])
        if self.occupancy_mode not in OCCUPANCY_MODES:
            raise ValueError(
                f"DexRepConfig.occupancy_mode={self.occupancy_mode!r}; use one of {OCCUPANCY_MODES} "
                f"(or their aliases {tuple(aliases)})"
            )
        if self.nearest_search not in NEAREST_SEARCHES:
            raise ValueError(f"DexRepConfig.nearest_search={self.nearest_search!r}; use one of {NEAREST_SEARCHES}")
        for name in ("cell_size", "first_search_radius"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"DexRepConfig.{name} must be positive or None, got {value!r}")

    @property
    def hash_cell_size(self) -> float:
        return self.cell_size if self.cell_size is not None else self.voxel_size

    @property
    def search_radius(self) -> float:
        return self.first_search_radius if self.first_search_radius is not None else self.hash_cell_size

    @property
    def num_voxels(self) -> int:
        return self.resolution**3

    @classmethod
    def paper(cls, task: str, **overrides) -> DexRepConfig:
        """The paper's (sigma_max, l_v) for a task: 0.1/0.01 in-hand reorientation, 0.2/0.02 grasp and handover."""
        table = {"reorient": (0.1, 0.01), "grasp": (0.2, 0.02), "handover": (0.2, 0.02)}
        if task not in table:
            raise ValueError(f"unknown task {task!r} for DexRepConfig.paper; use one of {sorted(table)}")
        sigma_max, voxel_size = table[task]
        return cls(sigma_max=sigma_max, voxel_size=voxel_size, **overrides)

    @classmethod
    def authors(cls, **overrides) -> DexRepConfig:
        """The authors' Isaac Gym code: 0.1 / 0.01 for every task and the voxel-centre occupancy test."""
        return cls(sigma_max=0.1, voxel_size=0.01, occupancy_mode="near_center", **overrides)


@dataclass(frozen=True)
class Keypoint:
    """A hand point: a link's origin plus an offset in that link's frame (metres)."""

    link: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class HandSpec:
    """Where a hand's DexRep comes from: its keypoints, the occupancy anchor and the feature parameters.

    Link names are matched against a model's body names exactly, by their last component after '/' or ':'
    (so "ffdistal" finds "robot0:ffdistal" and "/World/hand/ffdistal"), or by a last component ending in
    '_' + link (so "ffdistal" finds the USD prim "robot0_ffdistal"); see ``features.resolve_links``.
    """

    name: str
    keypoints: tuple[Keypoint, ...]
    anchor: Keypoint
    config: DexRepConfig = DexRepConfig()

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints)

    def with_config(self, config: DexRepConfig | None = None, **changes) -> HandSpec:
        """This spec with another feature config (``config``) and/or some of its fields changed."""
        return dataclasses.replace(self, config=dataclasses.replace(config or self.config, **changes))

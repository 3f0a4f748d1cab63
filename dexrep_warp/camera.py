"""Batched depth cameras on MuJoCo Warp's ray casting, and DexRep from the partial clouds they see.

:class:`DepthCameras` renders C pinhole depth cameras in each of E envs: one ray per pixel cast by
``mujoco_warp.rays`` against every geom of the env's world (the hand's colliders, the object's convex parts, table and
floor), so the hand occludes the object and each world sees its own object (per-world ``geom_dataid``, as
``HandObjectScene`` re-draws objects). The geoms' poses come from the simulator's body poses. Outputs, all device
arrays written in place without host syncs (after the first call, which checks its inputs):

* ``depth`` (E, C, H, W) float32: z along the optical axis, in metres; 0 where nothing is hit between near and far.
* ``segmentation`` (E, C, H, W) int32: 1 the object, 0 anything else (hand, table, floor), -1 nothing.
* ``clouds``: a :class:`WorldClouds` with the object pixels of all of an env's cameras -- world-frame points and unit
  surface normals facing the camera, at most ``max_points`` per env (``clouds.slot_count``; more object pixels than
  that are subsampled by an even stride over the pixel order: deterministic).
* ``point_pixel`` (E, max_points) int32: the ray (``(c * H + v) * W + u``) each cloud point came from, -1 in padding.

Optional Gaussian depth noise (``noise_sigma``, default 2 mm as in the paper) moves each point along its ray; it is
drawn from a seeded generator, fresh at every capture.

:class:`CameraDexRep` runs capture -> WorldClouds -> :meth:`DexRepExtractor.compute` (the per-step path: the search
reads this step's cloud) and gathers Local-Geo either from the full-cloud cache, by the full-cloud point nearest to
each keypoint's nearest partial point, or from the encoder run on each env's partial cloud every step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import warp as wp

from dexrep_warp.arrays import as_warp
from dexrep_warp.clouds import ObjectClouds, WorldClouds
from dexrep_warp.config import HandSpec
from dexrep_warp.features import DexRepExtractor
from dexrep_warp.kernels import camera as CK
from dexrep_warp.kernels import dexrep as K

SEG_NONE, SEG_OTHER, SEG_OBJECT = -1, 0, 1
LOCALGEO_MODES = ("cached", "partial", "none")  # CameraDexRep.from_env
# MuJoCo Warp's geom-group mask (its vec6); all -1: every group
_ALL_GROUPS = wp.types.vector(length=6, dtype=wp.float32)(-1.0, -1.0, -1.0, -1.0, -1.0, -1.0)


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """Pinhole intrinsics of one camera: focal lengths and principal point in pixels, image size, clip distances.

    OpenCV's conventions: the camera looks along its +z, +x is the image's right and +y its down; pixel (u, v) is
    column u, row v, its centre at (u, v), so a centred principal point is ((width - 1) / 2, (height - 1) / 2).
    ``near`` and ``far`` bound the depth (z) that is seen, in metres: nearer geometry is clipped, farther is nothing.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float = 0.01
    far: float = 2.0

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"CameraSpec: {name} must be a positive int (pixels), got {value!r}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and value > 0):
                raise ValueError(f"CameraSpec: {name} must be a positive, finite focal length in pixels, got {value!r}")
        for name in ("cx", "cy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)):
                raise ValueError(f"CameraSpec: {name} must be a finite principal point coordinate, got {value!r}")
        near, far = self.near, self.far
        finite = all(isinstance(x, (int, float, np.floating)) and math.isfinite(x) for x in (near, far))
        if not (finite and 0 < near < far):
            raise ValueError(f"CameraSpec: need finite 0 < near < far (metres), got near={near!r}, far={far!r}")

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float, near: float = 0.01, far: float = 2.0) -> CameraSpec:
        """Square pixels, a centred principal point and a vertical field of view of ``fovy_deg`` degrees."""
        if not (math.isfinite(fovy_deg) and 0 < fovy_deg < 180):
            raise ValueError(f"CameraSpec.from_fov: fovy_deg must lie in (0, 180), got {fovy_deg!r}")
        f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2, near, far)

    def directions(self) -> np.ndarray:
        """(height * width, 3) unit rays of the pixels in the camera frame, row-major (pixel v * width + u)."""
        v, u = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, dtype=np.float64)], -1)
        return (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A camera pose (x, y, z, qx, qy, qz, qw) at ``eye`` whose optical axis (+z) points at ``target``, with the
    image's up (-y) as close to ``up`` as it can be (another axis when the view is along ``up``)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    forward = target - eye
    if not (np.isfinite(forward).all() and np.linalg.norm(forward) > 0):
        raise ValueError(f"look_at: eye {eye.tolist()} and target {target.tolist()} must be finite and distinct")
    z = forward / np.linalg.norm(forward)
    x = np.zeros(3)
    for candidate in (up, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)):
        x = np.cross(z, np.asarray(candidate, dtype=np.float64))
        if np.linalg.norm(x) > 1e-6:
            break
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    from scipy.spatial.transform import Rotation

    return np.concatenate([eye, Rotation.from_matrix(np.stack([x, y, z], axis=1)).as_quat()])


def _check_poses(poses: np.ndarray, what: str) -> None:
    if not np.isfinite(poses).all():
        raise ValueError(f"{what}: camera poses have non-finite entries")
    if (np.linalg.norm(poses[..., 3:7], axis=-1) < 1e-12).any():
        raise ValueError(f"{what}: camera poses have zero-length quaternions; pass (x, y, z, qx, qy, qz, qw)")


def _check_seed(seed, what: str) -> None:
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= seed < 2**31):
        raise ValueError(f"{what}: seed must be an int in [0, 2^31), got {seed!r}")


@dataclasses.dataclass
class _RayData:
    """The part of a MuJoCo Warp ``Data`` that ``mujoco_warp.rays`` reads: the worlds and the geoms' poses (here
    computed from the simulator's body poses, not MuJoCo Warp's own, which lag a substep and miss resets)."""

    nworld: int
    geom_xpos: wp.array
    geom_xmat: wp.array


class DepthCameras:
    """C pinhole depth cameras in each of E envs, cast against a MuJoCo Warp model's geoms (see the module doc).

    Args:
        model: the ``mujoco_warp.Model`` of the envs' worlds (per-world rows, e.g. ``solver.mjw_model``, whose
            per-world ``geom_dataid``/``geom_size``/``geom_pos``/``geom_quat`` say which object each world holds).
        num_envs: E, the model's worlds.
        num_bodies: B, the second axis of the ``body_q`` that :meth:`capture` takes.
        body_column: (nbody,) for each MuJoCo body the column of ``body_q`` holding its pose; -1 for static bodies
            (the world body), whose geoms stay at their model poses.
        object_bodies: the MuJoCo bodies whose pixels are the object (segmentation 1, the cloud).
        cameras: one :class:`CameraSpec` or one per camera (all of the same width and height).
        poses: camera poses in the world (OpenCV camera frame, see CameraSpec): (C, 7) for every env or (E, C, 7),
            (x, y, z, qx, qy, qz, qw); :meth:`set_poses` changes them.
        max_points: the cloud's capacity per env.
        noise_sigma: standard deviation of the Gaussian depth noise, metres (0: none).
        seed: the noise generator's seed.
        cell_size: hash-grid cell of the WorldClouds (None: no grid, for DexRep's "scan" search, the default).
        include_static: whether rays hit geoms of static bodies (table, floor).
        bvh_model: the host ``mujoco.MjModel`` the model was made from, to cast through MuJoCo Warp's bounding-volume
            hierarchies (``create_render_context``: a BVH per mesh and one over every world's geoms, refit at every
            capture) instead of testing every geom and, for a mesh whose box the ray crosses, every face. None (the
            default): the brute-force cast. Both give the same images (the BVH cast skips back faces of meshes).
    """

    def __init__(
        self,
        model,
        num_envs: int,
        num_bodies: int,
        body_column: Sequence[int],
        object_bodies: Sequence[int],
        cameras: CameraSpec | Sequence[CameraSpec],
        poses,
        max_points: int,
        noise_sigma: float = 0.002,
        seed: int = 0,
        cell_size: float | None = None,
        include_static: bool = True,
        bvh_model=None,
    ):
        what = "DepthCameras"
        specs = [cameras] if isinstance(cameras, CameraSpec) else list(cameras)
        if not specs or not all(isinstance(s, CameraSpec) for s in specs):
            raise ValueError(f"{what}: cameras must be a CameraSpec or a non-empty sequence of them")
        if len({(s.width, s.height) for s in specs}) != 1:
            sizes = [(s.width, s.height) for s in specs]
            raise ValueError(f"{what}: every camera needs the same width and height, got {sizes}")
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"{what}: num_envs must be a positive int, got {num_envs!r}")
        if not (isinstance(max_points, int) and max_points >= 1):
            raise ValueError(f"{what}: max_points must be a positive int, got {max_points!r}")
        if not (math.isfinite(noise_sigma) and noise_sigma >= 0):
            raise ValueError(f"{what}: noise_sigma must be a finite standard deviation >= 0 (m), got {noise_sigma!r}")
        _check_seed(seed, what)
        if not (isinstance(num_bodies, int) and num_bodies >= 1):
            raise ValueError(f"{what}: num_bodies must be a positive int (body_q's second axis), got {num_bodies!r}")
        body_column = np.asarray(body_column, dtype=np.int64).reshape(-1)
        if body_column.shape[0] != model.nbody:
            raise ValueError(f"{what}: body_column has {body_column.shape[0]} entries, the model {model.nbody} bodies")
        if body_column.min() < -1 or body_column.max() >= num_bodies:
            raise ValueError(f"{what}: body_column entries must lie in [-1, {num_bodies}), got "
                             f"[{body_column.min()}, {body_column.max()}]")  # fmt: skip
        object_bodies = np.asarray(list(object_bodies), dtype=np.int64)
        if object_bodies.size == 0 or object_bodies.min() < 0 or object_bodies.max() >= model.nbody:
            raise ValueError(f"{what}: object_bodies must be MuJoCo body ids in [0, {model.nbody}), got "
                             f"{object_bodies.tolist()}")  # fmt: skip
        for name in ("geom_dataid", "geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_matid"):
            rows = getattr(model, name).shape[0]
            if rows not in (1, num_envs):
                raise ValueError(f"{what}: model.{name} has rows for {rows} worlds; num_envs is {num_envs}")
        C, H, W = len(specs), specs[0].height, specs[0].width
        rays = C * H * W
        if num_envs * rays >= 2**31:
            raise ValueError(f"{what}: {num_envs} envs x {rays} pixels exceed 2^31 rays; use fewer envs or pixels")

        self.model = model
        self.device = model.geom_type.device
        self.num_envs, self.num_cameras, self.height, self.width = num_envs, C, H, W
        self.num_bodies = num_bodies
        self.cameras = specs
        self.max_points = max_points
        self.noise_sigma = float(noise_sigma)
        self.seed = int(seed)
        self.include_static = bool(include_static)
        self.rays_per_env = rays
        E, G, dev = num_envs, model.ngeom, self.device
        self.body_column = wp.array(body_column.astype(np.int32), dtype=wp.int32, device=dev)
        is_object = np.zeros(model.nbody, dtype=np.int32)
        is_object[object_bodies] = 1
        self.body_is_object = wp.array(is_object, dtype=wp.int32, device=dev)
        directions = np.stack([s.directions() for s in specs]).astype(np.float32)
        self._direction = wp.array(directions, dtype=wp.vec3, device=dev)  # (C, H * W)
        self._near = wp.array(np.array([s.near for s in specs], dtype=np.float32), dtype=wp.float32, device=dev)
        self._far = wp.array(np.array([s.far for s in specs], dtype=np.float32), dtype=wp.float32, device=dev)
        self.poses = wp.zeros((E, C), dtype=wp.transform, device=dev)
        self.set_poses(poses)

        self._geom_xpos = wp.zeros((E, G), dtype=wp.vec3, device=dev)
        self._geom_xmat = wp.zeros((E, G), dtype=wp.mat33, device=dev)
        self._ray_data = _RayData(E, self._geom_xpos, self._geom_xmat)
        self._ray_origin = wp.zeros((E, rays), dtype=wp.vec3, device=dev)
        self._ray_direction = wp.zeros((E, rays), dtype=wp.vec3, device=dev)
        self._body_exclude = wp.full(rays, -1, dtype=wp.int32, device=dev)
        self.hit_distance = wp.zeros((E, rays), dtype=wp.float32, device=dev)  # from the near plane, -1: none
        self.hit_geom = wp.zeros((E, rays), dtype=wp.int32, device=dev)  # MuJoCo geom id, -1: none (before far)
        self._hit_normal = wp.zeros((E, rays), dtype=wp.vec3, device=dev)
        self.depth = wp.zeros((E, C, H, W), dtype=wp.float32, device=dev)
        self.segmentation = wp.zeros((E, C, H, W), dtype=wp.int32, device=dev)
        self._object_flag = wp.zeros(E * rays, dtype=wp.int32, device=dev)
        self._object_rank = wp.zeros(E * rays, dtype=wp.int32, device=dev)
        temp = wp.utils.array_scan_temp_storage_size(E * rays, wp.int32, device=dev)
        self._scan_temp = wp.empty(temp, dtype=wp.uint8, device=dev) if temp else None  # GPU only: capturable
        self.object_pixels = wp.zeros(E, dtype=wp.int32, device=dev)  # before the capacity
        self._counts = wp.zeros(E, dtype=wp.int32, device=dev)
        self.points = wp.zeros((E, max_points), dtype=wp.vec3, device=dev)
        self.normals = wp.zeros((E, max_points), dtype=wp.vec3, device=dev)
        self.point_pixel = wp.full((E, max_points), -1, dtype=wp.int32, device=dev)
        self.clouds = WorldClouds(E, max_points, cell_size, device=dev)
        self._step = wp.zeros(1, dtype=wp.int32, device=dev)
        self._checked_body_q = False
        self._render_context = None
        if bvh_model is not None:
            import mujoco_warp as mjw

            nmesh = model.mesh_vertadr.shape[0]
            if bvh_model.ngeom != G or bvh_model.nmesh != nmesh:
                raise ValueError(f"{what}: bvh_model has {bvh_model.ngeom} geoms and {bvh_model.nmesh} meshes, the "
                                 f"model {G} and {nmesh}; pass the MjModel the model was made from")  # fmt: skip
            with wp.ScopedDevice(dev):  # every geom group: the hand's colliders are in group 4 or 1
                self._render_context = mjw.create_render_context(
                    bvh_model, nworld=E, cam_active=[], use_textures=False, enabled_geom_groups=list(range(6))
                )

    # ------------------------------------------------------------------ construction from a scene
    @classmethod
    def from_scene(cls, scene, cameras, poses, max_points: int, **kwargs) -> DepthCameras:
        """Cameras in a :class:`~dexrep_warp.tasks.scene.HandObjectScene`: its MuJoCo Warp model, its ``body_q``
        columns (:meth:`capture` takes ``scene.body_q``) and its object body. ``kwargs`` go to the constructor, but
        ``bvh=True`` for ``bvh_model=scene.solver.mj_model``."""
        solver, E, B = scene.solver, scene.num_envs, scene.bodies_per_world
        newton = solver.mjc_body_to_newton.numpy().astype(np.int64)  # (worlds, MuJoCo bodies) -> Newton body
        local = np.where(newton >= 0, newton - np.arange(newton.shape[0])[:, None] * B, -1)
        if not (local == local[:1]).all():
            raise ValueError("DepthCameras.from_scene: the worlds' MuJoCo bodies map to different body columns")
        column = local[0]
        (obj,) = np.flatnonzero(column == scene.object_body)
        if kwargs.pop("bvh", False):
            kwargs["bvh_model"] = solver.mj_model
        return cls(solver.mjw_model, E, B, column, [int(obj)], cameras, poses, max_points, **kwargs)

    # ------------------------------------------------------------------ inputs
    def set_poses(self, poses) -> None:
        """Camera poses in the world: (C, 7) for every env (or (7,) for one camera) or (E, C, 7) numpy (checked), or
        an (E, C) wp.array of transforms / (E, C, 7) float32 tensor on the device (copied without a check: a
        non-finite pose sees nothing)."""
        E, C = self.num_envs, self.num_cameras
        if isinstance(poses, wp.array) or type(poses).__module__.startswith("torch"):
            self.poses.assign(as_warp(poses, wp.transform, (E, C), "DepthCameras poses", self.device))
            return
        p = np.asarray(poses, dtype=np.float64)
        if p.shape == (7,) and C == 1:
            p = p[None]
        if p.shape == (C, 7):
            p = np.broadcast_to(p, (E, C, 7))
        if p.shape != (E, C, 7):
            raise ValueError(f"DepthCameras: poses must be ({C}, 7) or ({E}, {C}, 7), got {p.shape}")
        _check_poses(p, "DepthCameras")
        self.poses.assign(wp.array(np.ascontiguousarray(p, dtype=np.float32), dtype=wp.transform, device=self.device))

    def reseed(self, seed: int) -> None:
        """Restart the noise generator: the next captures draw what captures from a fresh object with ``seed`` do."""
        _check_seed(seed, "DepthCameras.reseed")
        self.seed = int(seed)
        self._step.zero_()

    # ------------------------------------------------------------------ the step
    def capture(self, body_q) -> WorldClouds:
        """Render every camera of every env at the bodies' poses ``body_q`` ((E, B) transforms, Newton's flat
        (E * B,) body_q, or an (E, B, 7) float32 tensor such as ``scene.body_q``) and fill depth, segmentation, the
        packed object cloud and ``clouds`` (rebuilt by WorldClouds.update). Launches only after the first call."""
        import mujoco_warp as mjw

        E, dev = self.num_envs, self.device
        if isinstance(body_q, wp.array) and body_q.ndim == 1 and body_q.shape[0] == E * self.num_bodies:
            body_q = body_q.reshape((E, self.num_bodies))
        body_q = as_warp(body_q, wp.transform, (E, self.num_bodies), "DepthCameras.capture body_q", dev)
        if not self._checked_body_q:  # one host copy, on the first call only
            host = body_q.numpy()
            if not np.isfinite(host).all():
                raise ValueError("DepthCameras.capture: body_q has non-finite poses; check the state before the call")
            if (np.linalg.norm(host[..., 3:7], axis=-1) < 1e-12).any():
                raise ValueError("DepthCameras.capture: body_q has zero-length quaternions")
            self._checked_body_q = True
        m = self.model
        wp.launch(CK.geom_poses_kernel, dim=(E, m.ngeom),
                  inputs=[body_q, self.body_column, m.geom_bodyid, m.geom_pos, m.geom_quat],
                  outputs=[self._geom_xpos, self._geom_xmat], device=dev)  # fmt: skip
        wp.launch(CK.camera_rays_kernel, dim=(E, self.rays_per_env), inputs=[self.poses, self._direction, self._near],
                  outputs=[self._ray_origin, self._ray_direction], device=dev)  # fmt: skip
        rc = self._render_context
        if rc is not None:
            mjw.refit_bvh(m, self._ray_data, rc)  # the scene BVH's boxes at this step's geom poses and meshes
        mjw.rays(m, self._ray_data, self._ray_origin, self._ray_direction, _ALL_GROUPS, self.include_static,
                 self._body_exclude, self.hit_distance, self.hit_geom, self._hit_normal, rc)  # fmt: skip
        wp.launch(
            CK.depth_image_kernel,
            dim=self.depth.shape,
            inputs=[self.hit_distance, self.hit_geom, self._direction, self._near, self._far, m.geom_bodyid,
                    self.body_is_object, self.noise_sigma, self.seed, self._step],
            outputs=[self.depth, self.segmentation, self._object_flag],
            device=dev,
        )  # fmt: skip
        wp.utils.array_scan(self._object_flag, self._object_rank, inclusive=False, temp_storage=self._scan_temp)
        wp.launch(CK.object_counts_kernel, dim=E,
                  inputs=[self._object_flag, self._object_rank, self.rays_per_env, self.max_points],
                  outputs=[self.object_pixels, self._counts], device=dev)  # fmt: skip
        wp.launch(
            CK.compact_object_points_kernel,
            dim=(E, self.rays_per_env),
            inputs=[self._object_flag, self._object_rank, self.object_pixels, self.depth, self._hit_normal, self.poses,
                    self._direction],
            outputs=[self.points, self.normals, self.point_pixel],
            device=dev,
        )  # fmt: skip
        wp.launch(CK.pad_cloud_kernel, dim=(E, self.max_points), inputs=[self._counts],
                  outputs=[self.points, self.normals, self.point_pixel], device=dev)  # fmt: skip
        self.clouds.update(self.points, self.normals, self._counts)
        wp.launch(CK.advance_step_kernel, dim=1, inputs=[self._step], device=dev)
        return self.clouds

    @property
    def counts(self) -> wp.array:
        """(E,) int32: the cloud points of each env (min(object pixels, max_points))."""
        return self._counts


class CameraDexRep:
    """DexRep of one hand from what the cameras see: :meth:`DepthCameras.capture` -> WorldClouds ->
    :meth:`DexRepExtractor.compute` every step, Local-Geo from the object's full-cloud cache.

    Args:
        cameras: the :class:`DepthCameras` (their ``clouds`` are the extractor's).
        hand: the hand's keypoints, anchor and feature parameters.
        body_names: one env's body names in ``body_q``'s order (for a scene with several hands, the hand's
            ``SceneHand.world_body_names``).
        object_clouds: the full object clouds (object frames, as the env's ``ObjectClouds``), needed by
            :meth:`gather_local_geo`.

    Local-Geo, two ways:

    * :meth:`gather_local_geo` (cached): each keypoint's nearest partial-cloud point is mapped to the nearest point of
      the object's full cloud (in the object frame, by a linear scan) and that point's cached feature row is
      gathered -- the features of a clean, complete cloud at the place the camera saw.
    * :meth:`recompute_local_geo` (partial): the encoder runs on each env's partial cloud (noise, occlusion and all)
      every step and each keypoint takes its nearest partial point's row -- what a real robot's pipeline computes.
      With ``localgeo_every`` N > 1 (:meth:`from_env`) the encoder runs every N-th step only
      (:meth:`refresh_partial_cache`: the rows kept with their points in the object frame) and the steps between
      gather from that pass as the cached way does from the full cloud (:meth:`gather_partial_cache`); an env whose
      episode restarted (:meth:`forget`) has zeros until the next pass.
    """

    def __init__(
        self,
        cameras: DepthCameras,
        hand: HandSpec,
        body_names: Sequence[str],
        object_clouds: ObjectClouds | None = None,
        scan_splits: int | None = None,
        occupancy_kernel: str = "auto",
    ):
        if not isinstance(cameras, DepthCameras):
            raise ValueError(f"CameraDexRep: cameras must be DepthCameras, got {type(cameras).__name__}")
        if object_clouds is not None and not isinstance(object_clouds, ObjectClouds):
            raise ValueError(f"CameraDexRep: object_clouds must be ObjectClouds, got {type(object_clouds).__name__}")
        self.cameras = cameras
        self.object_clouds = object_clouds
        self.extractor = DexRepExtractor(hand, body_names, cameras.clouds, cameras.num_envs, scan_splits=scan_splits,
                                         occupancy_kernel=occupancy_kernel)  # fmt: skip
        self.num_envs, self.device = cameras.num_envs, cameras.device
        n = self.extractor.num_keypoints
        self.nearest_full = wp.full((self.num_envs, n), -1, dtype=wp.int32, device=self.device)
        self.local_geo: wp.array | None = None
        self._checked_ids = False
        self._env, self._localgeo, self.localgeo_every, self._steps = None, "none", 1, 0
        self._cache_points = wp.zeros(cameras.clouds.points.shape[0], dtype=wp.vec3, device=self.device)
        self._cache_count = wp.zeros(self.num_envs, dtype=wp.int32, device=self.device)  # 0: no pass since a reset
        self._cache_features = None  # (E * max_points, 64) rows of the last encoder pass
        self._env_ids = wp.array(np.arange(self.num_envs, dtype=np.int32), dtype=wp.int32, device=self.device)

    # outputs of the extractor, for convenience
    surface = property(lambda self: self.extractor.surface)
    occupancy = property(lambda self: self.extractor.occupancy)
    nearest_index = property(lambda self: self.extractor.nearest_index)
    keypoints = property(lambda self: self.extractor.keypoints)

    def compute(self, body_q, object_pose=None, object_id=None, point_features=None) -> None:
        """Capture, then Surface and Occupancy from this step's partial clouds; with ``point_features`` also
        Local-Geo (:meth:`gather_local_geo`, which needs ``object_pose`` and ``object_id``)."""
        self.cameras.capture(body_q)
        self.extractor.compute(body_q)
        if point_features is not None:
            self.gather_local_geo(point_features, object_pose, object_id)

    def encode_partial(self, encoder, chunk: int = 256, dtype=None):
        """(E, max_points, 64) torch features of each env's partial cloud (the last capture's) from a
        :class:`~dexrep_warp.localgeo.PointNetEncoder`: every cloud centred at the centroid of its valid points and
        scaled to their max radius (``localgeo.normalize_cloud``), padding slots filled with copies of valid points --
        per-point layers and max-pools do not see duplicates, so a valid point's row is the one of its env's valid
        points encoded alone; padding rows (and empty clouds) are zeros. ``chunk`` envs at a time; ``dtype`` for
        autocast. No host sync."""
        import torch

        points = wp.to_torch(self.cameras.points)  # (E, P, 3), zero-copy
        counts = wp.to_torch(self.cameras.counts).long()
        E, P = points.shape[:2]
        slots = torch.arange(P, device=points.device)
        valid = slots[None] < counts[:, None]
        padded = torch.gather(points, 1, (slots[None] % counts.clamp(min=1)[:, None])[..., None].expand(E, P, 3))
        centroid = (points * valid[..., None]).sum(1) / counts.clamp(min=1)[:, None]
        centred = padded - centroid[:, None]
        cloud = centred / centred.norm(dim=-1).amax(dim=1).clamp_min(1e-9)[:, None, None]
        out = []
        with torch.no_grad():
            for k in range(0, E, chunk):
                x = cloud[k : k + chunk]
                with torch.autocast(x.device.type, dtype=dtype, enabled=dtype is not None):
                    out.append(encoder.forward_unchecked(x)[0].float())
        return torch.cat(out) * valid[..., None]

    def recompute_local_geo(self, encoder, chunk: int = 256, dtype=None) -> wp.array:
        """Fill and return local_geo (E, 64 n) from the partial clouds themselves (:meth:`encode_partial`): each
        keypoint's nearest partial point's row, zeros where none is within sigma_max. Uses the last :meth:`compute`."""
        self.local_geo = self.extractor.gather_local_geo(self.encode_partial(encoder, chunk, dtype))
        return self.local_geo

    def refresh_partial_cache(self, encoder, object_pose, chunk: int = 256, dtype=None) -> None:
        """Encode the last capture's partial clouds (:meth:`encode_partial`) and keep each env's rows with its points
        in its object's frame (``object_pose`` (E,) transforms, this step's), for :meth:`gather_partial_cache`."""
        E, w = self.num_envs, self.cameras.clouds
        object_pose = as_warp(object_pose, wp.transform, (E,), "CameraDexRep.refresh_partial_cache object_pose",
                              self.device)  # fmt: skip
        rows = self.encode_partial(encoder, chunk, dtype)
        self._cache_features = wp.from_torch(rows.reshape(-1, rows.shape[-1]).contiguous())
        wp.launch(CK.points_in_object_frame_kernel, dim=(E, self.cameras.max_points),
                  inputs=[w.points, w.slot_start, self.cameras.counts, object_pose], outputs=[self._cache_points],
                  device=self.device)  # fmt: skip
        wp.copy(self._cache_count, self.cameras.counts)

    def gather_partial_cache(self, object_pose) -> wp.array:
        """Fill and return local_geo (E, 64 n) from the last :meth:`refresh_partial_cache`: each keypoint's nearest
        partial point of this step -> the nearest point of that pass's cloud (both in the object frame) -> its row;
        zeros where the keypoint has no partial point within sigma_max or the env has no pass since :meth:`forget`.
        On the step of the pass itself this is :meth:`recompute_local_geo`'s result."""
        if self._cache_features is None:
            raise ValueError("CameraDexRep.gather_partial_cache: no encoder pass yet: call refresh_partial_cache first")
        object_pose = as_warp(object_pose, wp.transform, (self.num_envs,), "CameraDexRep.gather_partial_cache "
                              "object_pose", self.device)  # fmt: skip
        w = self.cameras.clouds
        return self._gather(self._cache_features, self._cache_points, w.slot_start, self._cache_count, self._env_ids,
                            object_pose)  # fmt: skip

    def forget(self, envs) -> None:
        """Envs (an (E,) bool mask) whose episode restarted: their last encoder pass saw another object or pose, so
        :meth:`gather_partial_cache` gives them zeros until the next pass. Device-only."""
        import torch

        count = wp.to_torch(self._cache_count)
        count.copy_(torch.where(torch.as_tensor(envs, device=count.device), 0, count))

    def gather_local_geo(self, point_features, object_pose, object_id) -> wp.array:
        """Fill and return local_geo (E, D n) from the full-cloud feature cache ``point_features`` ((points, D)
        float32, one row per point of ``object_clouds`` in its order, e.g. ``LocalGeoFeatures(mode="cached")()``):
        each keypoint's nearest partial point -> the nearest full-cloud point of the env's object (``object_pose``
        (E,) transforms, ``object_id`` (E,) int32) -> its row; zeros where the keypoint has no partial point within
        sigma_max. Uses the indices of the last :meth:`compute`."""
        c = self.object_clouds
        what = "CameraDexRep.gather_local_geo"
        if c is None:
            raise ValueError(f"{what}: build CameraDexRep with object_clouds (the full clouds) for Local-Geo")
        shape = tuple(point_features.shape)
        if len(shape) != 2 or shape[0] != c.num_points:
            raise ValueError(f"{what}: point_features need one row per full-cloud point ({c.num_points}, D), got "
                             f"{shape}")  # fmt: skip
        E, dev = self.num_envs, self.device
        features = as_warp(point_features, wp.float32, shape, f"{what} point_features", dev)
        object_pose = as_warp(object_pose, wp.transform, (E,), f"{what} object_pose", dev)
        object_id = as_warp(object_id, wp.int32, (E,), f"{what} object_id", dev)
        if not self._checked_ids:  # one host copy, on the first call only
            ids, poses = object_id.numpy(), object_pose.numpy()
            if ids.min() < 0 or ids.max() >= c.num_clouds:
                raise ValueError(f"{what}: object_id must lie in [0, {c.num_clouds}), got [{ids.min()}, {ids.max()}]")
            if not np.isfinite(poses).all():
                raise ValueError(f"{what}: object_pose has non-finite entries")
            self._checked_ids = True
        return self._gather(features, c.points, c.slot_start, c.slot_count, object_id, object_pose)

    def _gather(self, features, cloud_points, slot_start, slot_count, cloud_id, object_pose) -> wp.array:
        """local_geo from a cloud of feature rows in each env's object frame (cloud ``cloud_id[e]`` of the clouds
        ``cloud_points[slot_start[s]:][:slot_count[s]]``, row ``slot_start[s] + k`` of ``features``) by each
        keypoint's nearest partial point of the last :meth:`compute`."""
        E, n, D, dev = self.num_envs, self.extractor.num_keypoints, features.shape[1], self.device
        if self.local_geo is None or self.local_geo.shape[1] != D * n:
            self.local_geo = wp.zeros((E, D * n), dtype=wp.float32, device=dev)
        w = self.cameras.clouds
        wp.launch(CK.full_cloud_nearest_kernel, dim=(E, n),
                  inputs=[self.extractor.nearest_index, w.points, w.slot_start, cloud_points, slot_start, slot_count,
                          cloud_id, object_pose],
                  outputs=[self.nearest_full], device=dev)  # fmt: skip
        wp.launch(K.gather_local_geo_kernel, dim=(E, n, D),
                  inputs=[features, 0, slot_start, cloud_id, self.nearest_full], outputs=[self.local_geo],
                  device=dev)  # fmt: skip
        return self.local_geo

    # ------------------------------------------------------------------ on a HandEnv
    @classmethod
    def from_env(cls, env, cameras, poses, max_points: int = 1024, hand: str | None = None, localgeo: str = "cached",
                 localgeo_every: int = 1, **kwargs) -> CameraDexRep:  # fmt: skip
        """Cameras on a :class:`~dexrep_warp.tasks.hand_env.HandEnv`'s scene and DexRep of one of its hands (default:
        the first) with the env's DexRep parameters. ``localgeo``: "cached" (from the env's feature cache, when the env
        keeps one: ``localgeo_mode="cached"``), "partial" (the env's encoder on the partial clouds, every
        ``localgeo_every``-th step) or "none". ``kwargs`` go to :class:`DepthCameras`; :meth:`compute_env` runs a
        step."""
        if localgeo not in LOCALGEO_MODES:
            raise ValueError(f"CameraDexRep.from_env: localgeo={localgeo!r}; use one of {LOCALGEO_MODES}")
        if isinstance(localgeo_every, bool) or not isinstance(localgeo_every, int) or localgeo_every < 1:
            raise ValueError(f"CameraDexRep.from_env: localgeo_every={localgeo_every!r}; use a whole number >= 1")
        if localgeo_every > 1 and localgeo != "partial":
            raise ValueError(f"CameraDexRep.from_env: localgeo_every={localgeo_every} needs localgeo='partial' (the "
                             f"encoder's passes), got localgeo={localgeo!r}")  # fmt: skip
        if localgeo != "none" and env.localgeo is None:
            raise ValueError(f"CameraDexRep.from_env: localgeo={localgeo!r}, but the env has no Local-Geo encoder "
                             "(its observation preset uses none); pass localgeo='none'")  # fmt: skip
        sc = env.scene
        names = [h.name for h in sc.hands]
        name = names[0] if hand is None else hand
        if name not in names:
            raise ValueError(f"CameraDexRep.from_env: no hand {name!r} in the scene (hands: {names})")
        h = sc.hands[names.index(name)]
        rig = DepthCameras.from_scene(sc, cameras, poses, max_points, **kwargs)
        out = cls(rig, h.cfg.dexrep.with_config(env.cfg.dexrep), h.world_body_names(sc.bodies_per_world), env.clouds)
        out._env, out.localgeo_every = env, localgeo_every
        out._localgeo = "none" if localgeo == "cached" and env.localgeo.mode != "cached" else localgeo
        return out

    def compute_env(self) -> dict:
        """One step on the env of :meth:`from_env`: its observation groups from the cameras as torch tensors --
        ``dexrep`` (E, 4n + R^3): Surface and Occupancy; ``localgeo`` (E, 64 n, a view of local_geo) unless
        Local-Geo is "none"."""
        if self._env is None:
            raise ValueError("CameraDexRep.compute_env: build it with CameraDexRep.from_env")
        import torch

        env, sc = self._env, self._env.scene
        obj = sc.body_q[:, sc.object_body]
        self.compute(sc.body_q, obj, sc.object_id, env.localgeo() if self._localgeo == "cached" else None)
        if self._localgeo == "partial" and self.localgeo_every == 1:
            self.recompute_local_geo(env.localgeo.encoder, env.localgeo.chunk, env.localgeo.dtype)
        elif self._localgeo == "partial":
            if self._steps % self.localgeo_every == 0:
                self.refresh_partial_cache(env.localgeo.encoder, obj, env.localgeo.chunk, env.localgeo.dtype)
            self.gather_partial_cache(obj)
        self._steps += 1
        groups = {"dexrep": torch.cat([wp.to_torch(self.surface), wp.to_torch(self.occupancy)], 1)}
        if self._localgeo != "none":
            groups["localgeo"] = wp.to_torch(self.local_geo)
        return groups


# ---------------------------------------------------------------------------------------------- images
def depth_to_image(depth: np.ndarray) -> np.ndarray:
    """An (H, W) depth image as uint8 for a look: the nearest seen pixel 255, the farthest 1, nothing (0) black."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros(depth.shape, dtype=np.uint8)
    if valid.any():
        lo, hi = depth[valid].min(), depth[valid].max()
        scaled = (hi - depth[valid]) / (hi - lo) if hi > lo else np.ones(int(valid.sum()))
        out[valid] = np.round(1 + 254 * scaled).astype(np.uint8)
    return out


def save_depth_pngs(depth, folder, envs: Sequence[int] | None = None, prefix: str = "depth") -> list[Path]:
    """Write each env's and camera's depth image (``DepthCameras.depth``, or any (E, C, H, W) array) as an 8-bit
    grayscale PNG normalised per image (:func:`depth_to_image`): ``<folder>/<prefix>_env<e>_cam<c>.png``. Returns
    the paths. Reads the device (a host copy): for a look, not for every step."""
    from PIL import Image

    if isinstance(depth, wp.array):
        depth = depth.numpy()
    elif type(depth).__module__.startswith("torch"):
        depth = depth.detach().cpu().numpy()
    depth = np.asarray(depth)
    if depth.ndim != 4:
        raise ValueError(f"save_depth_pngs: need (E, C, H, W) depth images, got shape {depth.shape}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for e in range(depth.shape[0]) if envs is None else envs:
        for c in range(depth.shape[1]):
            path = folder / f"{prefix}_env{e}_cam{c}.png"
            Image.fromarray(depth_to_image(depth[e, c])).save(path)
            paths.append(path)
    return paths

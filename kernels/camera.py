"""Warp kernels of the batched depth camera (``dexrep_warp.camera``).

The ray casting itself is MuJoCo Warp's (``mujoco_warp.rays``: every geom type, the per-world ``geom_dataid`` of
swapped objects); these kernels feed it and read its hits:

* :func:`geom_poses_kernel` -- the geoms' world poses from the simulator's body poses (Newton's ``body_q``, current
  after a reset, where MuJoCo Warp's own ``geom_xpos`` is one substep old and not refreshed by a reset).
* :func:`camera_rays_kernel` -- one ray per pixel, starting on the near plane.
* :func:`depth_image_kernel` -- depth (z along the optical axis, with optional Gaussian noise), segmentation and
  the per-pixel "object" flag.
* :func:`object_counts_kernel` / :func:`compact_object_points_kernel` / :func:`pad_cloud_kernel` -- the object
  pixels of each env, in pixel order (an exclusive scan of the flags gives each one's rank), packed into a fixed
  capacity per env; more than the capacity are subsampled by an even stride over that order.
* :func:`full_cloud_nearest_kernel` -- for Local-Geo from the full-cloud cache: the object-cloud point nearest to
  each keypoint's nearest partial-cloud point.

Conventions: MuJoCo Warp stores quaternions (w, x, y, z) in ``wp.quat`` slots; Warp's are (x, y, z, w). Camera frames
are OpenCV's: +z along the optical axis, +x to the image's right, +y down; pixel (u, v) is column u, row v, its
centre at (u, v) in the intrinsics' pixel coordinates. Ray ``r`` of env ``e`` is pixel ``(c * H + v) * W + u``.
"""

import warp as wp

from dexrep_warp.kernels.dexrep import FLOAT_MAX, point_in_frame, unit_rotation, vec3_is_finite

# segmentation labels
SEG_NONE = wp.constant(-1)  # nothing hit between near and far
SEG_OTHER = wp.constant(0)  # a geom of another body (hand, table, floor)
SEG_OBJECT = wp.constant(1)  # a geom of the object


@wp.func
def mj_quat(q: wp.quat) -> wp.quat:
    """A MuJoCo (w, x, y, z) quaternion held in a wp.quat, as Warp's (x, y, z, w), normalised."""
    r = wp.quat(q[1], q[2], q[3], q[0])
    return r * (1.0 / wp.length(r))


@wp.kernel
def geom_poses_kernel(
    body_q: wp.array2d(dtype=wp.transform),
    body_column: wp.array(dtype=wp.int32),
    geom_bodyid: wp.array(dtype=wp.int32),
    geom_pos: wp.array2d(dtype=wp.vec3),
    geom_quat: wp.array2d(dtype=wp.quat),
    # outputs
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xmat: wp.array2d(dtype=wp.mat33),
):
    """One thread per (env, geom): the geom's world pose, ``body_q[e, body_column[body]] * (geom_pos, geom_quat)``
    (MuJoCo's geom frame on its body; for meshes the frame MuJoCo re-centred the vertices in). Bodies with column
    -1 are static: the geom's pose is its model pose. ``geom_pos``/``geom_quat`` have one row or one per env."""
    e, g = wp.tid()
    row = e % geom_pos.shape[0]
    pos = geom_pos[row, g]
    rot = mj_quat(geom_quat[e % geom_quat.shape[0], g])
    column = body_column[geom_bodyid[g]]
    if column >= 0:
        body = body_q[e, column]
        q = unit_rotation(body)
        pos = wp.transform_get_translation(body) + wp.quat_rotate(q, pos)
        rot = q * rot
    geom_xpos[e, g] = pos
    geom_xmat[e, g] = wp.quat_to_matrix(rot)


@wp.kernel
def camera_rays_kernel(
    camera_pose: wp.array2d(dtype=wp.transform),
    direction: wp.array2d(dtype=wp.vec3),
    near: wp.array(dtype=wp.float32),
    # outputs
    ray_origin: wp.array2d(dtype=wp.vec3),
    ray_direction: wp.array2d(dtype=wp.vec3),
):
    """One thread per (env, ray): the pixel's unit ray in the world, starting where it crosses the near plane (so
    that geometry nearer than ``near`` is clipped, as a rasteriser's near plane does). ``direction[c, p]`` is the
    unit ray of pixel p of camera c in the camera frame."""
    e, r = wp.tid()
    pixels = direction.shape[1]
    c = r // pixels
    d = direction[c, r - c * pixels]
    pose = camera_pose[e, c]
    q = unit_rotation(pose)
    world = wp.quat_rotate(q, d)
    ray_origin[e, r] = wp.transform_get_translation(pose) + world * (near[c] / d[2])
    ray_direction[e, r] = world


@wp.kernel
def depth_image_kernel(
    hit_distance: wp.array2d(dtype=wp.float32),
    hit_geom: wp.array2d(dtype=wp.int32),
    direction: wp.array2d(dtype=wp.vec3),
    near: wp.array(dtype=wp.float32),
    far: wp.array(dtype=wp.float32),
    geom_bodyid: wp.array(dtype=wp.int32),
    body_is_object: wp.array(dtype=wp.int32),
    noise_sigma: float,
    seed: int,
    step: wp.array(dtype=wp.int32),
    # outputs
    depth: wp.array4d(dtype=wp.float32),
    segmentation: wp.array4d(dtype=wp.int32),
    object_flag: wp.array(dtype=wp.int32),
):
    """One thread per (env, camera, row, column): the depth image and segmentation from MuJoCo Warp's hits.

    Depth is z along the optical axis, ``near + t d_z`` for a hit at distance t from the ray's start on the near
    plane; a hit beyond ``far``, no hit or a non-finite one (a non-finite camera pose) reads 0 and SEG_NONE. With
    ``noise_sigma > 0`` a hit's depth gets Gaussian noise of that standard deviation, drawn from (seed, step, pixel):
    repeatable for a seed, fresh at every step (``step`` is advanced on the device after each capture). The pixel's
    point moves with it along its ray (compact_object_points_kernel back-projects the noisy depth)."""
    e, c, v, u = wp.tid()
    height = depth.shape[2]
    width = depth.shape[3]
    p = v * width + u
    r = c * height * width + p
    t = hit_distance[e, r]
    d = direction[c, p]
    z = near[c] + t * d[2]
    label = SEG_NONE
    value = float(0.0)
    if t >= 0.0 and z <= far[c] and wp.isfinite(z):
        value = z
        label = SEG_OTHER
        if body_is_object[geom_bodyid[hit_geom[e, r]]] != 0:
            label = SEG_OBJECT
        if noise_sigma > 0.0:
            step_seed = wp.rand_init(seed, step[0])
            state = wp.rand_init(wp.randi(step_seed), e * depth.shape[1] * height * width + r)
            value = z + noise_sigma * wp.randn(state)
    depth[e, c, v, u] = value
    segmentation[e, c, v, u] = label
    object_flag[e * depth.shape[1] * height * width + r] = wp.where(label == SEG_OBJECT, 1, 0)


@wp.kernel
def object_counts_kernel(
    object_flag: wp.array(dtype=wp.int32),
    object_rank: wp.array(dtype=wp.int32),
    rays_per_env: int,
    max_points: int,
    # outputs
    object_pixels: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """One thread per env: its object pixels (from the exclusive scan of the flags) and the points it keeps."""
    e = wp.tid()
    first = e * rays_per_env
    last = first + rays_per_env - 1
    n = object_rank[last] + object_flag[last] - object_rank[first]
    object_pixels[e] = n
    counts[e] = wp.min(n, max_points)


@wp.func
def kept_slot(rank: int, total: int, capacity: int) -> int:
    """The cloud slot of the object pixel of rank ``rank`` (of ``total``), or -1 if it is dropped. Up to
    ``capacity`` pixels all are kept in order; beyond it slot k holds the pixel of rank floor(k total / capacity),
    an even stride over the pixel order (deterministic: no random draw). A pixel is that rank for at most one k,
    k = ceil(rank capacity / total), since the stride total / capacity exceeds 1."""
    if total <= capacity:
        return rank
    k = (wp.int64(rank) * wp.int64(capacity) + wp.int64(total) - wp.int64(1)) // wp.int64(total)
    if (k * wp.int64(total)) // wp.int64(capacity) == wp.int64(rank):
        return int(k)
    return -1


@wp.kernel
def compact_object_points_kernel(
    object_flag: wp.array(dtype=wp.int32),
    object_rank: wp.array(dtype=wp.int32),
    object_pixels: wp.array(dtype=wp.int32),
    depth: wp.array4d(dtype=wp.float32),
    hit_normal: wp.array2d(dtype=wp.vec3),
    camera_pose: wp.array2d(dtype=wp.transform),
    direction: wp.array2d(dtype=wp.vec3),
    # outputs
    points: wp.array2d(dtype=wp.vec3),
    normals: wp.array2d(dtype=wp.vec3),
    point_pixel: wp.array2d(dtype=wp.int32),
):
    """One thread per (env, ray): an object pixel kept by :func:`kept_slot` writes its world point (its ray scaled to
    the image's, possibly noisy, depth), its unit surface normal turned to face the camera, and its pixel index."""
    e, r = wp.tid()
    rays = hit_normal.shape[1]
    i = e * rays + r
    if object_flag[i] == 0:
        return
    slot = kept_slot(object_rank[i] - object_rank[e * rays], object_pixels[e], points.shape[1])
    if slot < 0:
        return
    pixels = direction.shape[1]
    c = r // pixels
    p = r - c * pixels
    v = p // depth.shape[3]
    u = p - v * depth.shape[3]
    d = direction[c, p]
    pose = camera_pose[e, c]
    q = unit_rotation(pose)
    ray = wp.quat_rotate(q, d)
    points[e, slot] = wp.transform_get_translation(pose) + ray * (depth[e, c, v, u] / d[2])
    n = hit_normal[e, r]
    if wp.dot(n, ray) > 0.0:
        n = -n
    length = wp.length(n)
    if length > 0.0:
        n = n / length
    normals[e, slot] = n
    point_pixel[e, slot] = r


@wp.kernel
def pad_cloud_kernel(
    counts: wp.array(dtype=wp.int32),
    # outputs
    points: wp.array2d(dtype=wp.vec3),
    normals: wp.array2d(dtype=wp.vec3),
    point_pixel: wp.array2d(dtype=wp.int32),
):
    """One thread per (env, slot): slots past the env's count get zeros (pixel -1), so that every slot is written."""
    e, k = wp.tid()
    if k >= counts[e]:
        points[e, k] = wp.vec3(0.0)
        normals[e, k] = wp.vec3(0.0)
        point_pixel[e, k] = -1


@wp.kernel
def points_in_object_frame_kernel(
    points: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    object_pose: wp.array(dtype=wp.transform),
    # outputs
    object_points: wp.array(dtype=wp.vec3),
):
    """One thread per (env, slot): each env's valid cloud points in its object's frame, in the same slots (by the
    transform full_cloud_nearest_kernel applies, so a point mapped back the same way is found at distance 0)."""
    e, k = wp.tid()
    if k < counts[e]:
        p = points[slot_start[e] + k]
        object_points[slot_start[e] + k] = point_in_frame(wp.transform(p, wp.quat_identity()), wp.vec3(0.0),
                                                          object_pose[e])  # fmt: skip


@wp.kernel
def advance_step_kernel(step: wp.array(dtype=wp.int32)):
    step[0] = step[0] + 1


@wp.kernel
def full_cloud_nearest_kernel(
    nearest_partial: wp.array2d(dtype=wp.int32),
    partial_points: wp.array(dtype=wp.vec3),
    partial_start: wp.array(dtype=wp.int32),
    cloud_points: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    slot_count: wp.array(dtype=wp.int32),
    object_id: wp.array(dtype=wp.int32),
    object_pose: wp.array(dtype=wp.transform),
    # outputs
    nearest_full: wp.array2d(dtype=wp.int32),
):
    """One thread per (env, keypoint): the index (within the object's full cloud, in its own frame) of the full-cloud
    point nearest to the keypoint's nearest partial-cloud point; -1 where the keypoint has none. A linear scan
    (exact; smallest index on ties)."""
    e, j = wp.tid()
    i = nearest_partial[e, j]
    best = int(-1)
    if i >= 0:
        p = partial_points[partial_start[e] + i]
        q = point_in_frame(wp.transform(p, wp.quat_identity()), wp.vec3(0.0), object_pose[e])
        if vec3_is_finite(q):
            s = object_id[e]
            start = slot_start[s]
            best_d2 = FLOAT_MAX
            for k in range(slot_count[s]):
                d2 = wp.length_sq(cloud_points[start + k] - q)
                if d2 < best_d2:
                    best_d2 = d2
                    best = k
    nearest_full[e, j] = best

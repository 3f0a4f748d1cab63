"""Warp kernels for the three DexRep features.

Conventions shared by every kernel:

* A *cloud* is a set of points with unit normals held in one flat buffer; the points of cloud ``s`` are
  ``points[slot_start[s] : slot_start[s] + slot_count[s]]``. Either every cloud has a hash grid of its own
  (``grids[s]``, built on its slice, so indices are local) or one grid holds all clouds with group ``s``
  (``grids`` has one entry, indices are into the flat buffer). For rigid
  objects a cloud is one object type in its own frame (built once); for per-step clouds it is one env's
  cloud in the world frame (rebuilt every step). ``env_slot[e]`` says which cloud env ``e`` looks at and
  ``cloud_to_world[e]`` where that cloud is (the object pose, or identity for world-frame clouds).
* Queries are moved into the cloud's frame, so a rigid cloud's grid never changes. The scan search and both
  occupancy scatters read only the flat buffer (``slot_start``/``slot_count``), no grid. The chunked search reads
  a reordered copy of the rigid clouds (``chunk_points``, with each point's index in its cloud in
  ``chunk_point_local``) cut into spatially compact chunks with bounding boxes (``dexrep_warp.clouds``).
* Transforms are Warp's ``(p, q)`` with quaternions in ``(x, y, z, w)`` order, normalised here wherever a pose
  becomes a rotation (:func:`unit_rotation`); points move between frames as R^T (p - t) (:func:`offset_from`).
"""

import functools
from typing import Any

import warp as wp

# Widens every hash-grid query so that rounding in the query's cell range can never drop a point that
# lies exactly on the search sphere (coordinates are O(1 m), float32 ulp is ~1e-7 m).
QUERY_PAD = wp.constant(1.0e-6)
FLOAT_MAX = wp.constant(3.0e38)


@wp.func
def vec3_is_finite(v: wp.vec3) -> bool:
    return wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])


@wp.func
def unit_rotation(t: wp.transform) -> wp.quat:
    """The rotation of pose t, normalised: simulators hand over quaternions slightly off unit length, and
    quat_rotate scales what it rotates by |q|^2 (1 % long: 2 %). A zero quaternion gives NaN (0 / 0, where
    wp.normalize would return zero), so it reads like a non-finite pose: nothing near."""
    q = wp.transform_get_rotation(t)
    return q * (1.0 / wp.length(q))


@wp.func
def keypoint_world(
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    e: int,
    j: int,
) -> wp.vec3:
    """Keypoint j of env e in the world frame."""
    body = body_q[e, keypoint_body[j]]
    return wp.transform_get_translation(body) + wp.quat_rotate(unit_rotation(body), keypoint_offset[j])


@wp.func
def clipped_query(q: wp.vec3, r: float, lower: wp.vec3, upper: wp.vec3):
    """Centre and half-width of a cube that covers the cube [q - r, q + r] clipped to a cloud's bounding box.

    Every cloud point within r of q lies in that intersection, so querying this smaller cube is exact and
    visits far fewer cells when the keypoint is far from a small object. A negative half-width means the
    intersection is empty. The cube is padded before it is clipped: q + r may round below a point exactly r
    away (on the box's face), which would empty the intersection before any padding of the query could help.
    """
    reach = wp.vec3(r + QUERY_PAD)
    lo = wp.max(q - reach, lower)
    hi = wp.min(q + reach, upper)
    half = 0.5 * wp.max(wp.max(hi[0] - lo[0], hi[1] - lo[1]), hi[2] - lo[2])
    if hi[0] < lo[0] or hi[1] < lo[1] or hi[2] < lo[2]:
        half = -1.0
    return 0.5 * (lo + hi), half


@wp.func
def cloud_query(grids: wp.array(dtype=wp.uint64), s: int, center: wp.vec3, radius: float):
    """Hash-grid query of cloud ``s``: its own grid, or its group in the shared grid."""
    if grids.shape[0] == 1:
        return wp.hash_grid_query(grids[0], center, radius, s)
    return wp.hash_grid_query(grids[s], center, radius)


@wp.func
def cloud_index_base(grids: wp.array(dtype=wp.uint64), slot_start: wp.array(dtype=wp.int32), s: int) -> int:
    """What to add to a query's point index to address the flat buffer."""
    if grids.shape[0] == 1:
        return 0
    return slot_start[s]


@wp.func
def store_nearest(
    e: int,
    j: int,
    n: int,
    local: int,
    d2: float,
    s: int,
    to_world: wp.transform,
    cloud_normals: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    sigma_max: float,
    distance_scale: float,
    normals_first: int,
    surface: wp.array2d(dtype=wp.float32),
    nearest_local: wp.array2d(dtype=wp.int32),
):
    """Write keypoint j's Surface entry from its nearest point (``local`` within cloud s, -1 for none)."""
    dist = sigma_max
    normal = wp.vec3(0.0)
    found = int(-1)
    if local >= 0 and d2 <= sigma_max * sigma_max:
        dist = wp.sqrt(d2)
        normal = wp.quat_rotate(unit_rotation(to_world), cloud_normals[slot_start[s] + local])
        found = local
    nearest_local[e, j] = found
    d_out = dist * distance_scale
    if normals_first != 0:
        surface[e, 3 * j + 0] = normal[0]
        surface[e, 3 * j + 1] = normal[1]
        surface[e, 3 * j + 2] = normal[2]
        surface[e, 3 * n + j] = d_out
    else:
        surface[e, 4 * j + 0] = d_out
        surface[e, 4 * j + 1] = normal[0]
        surface[e, 4 * j + 2] = normal[1]
        surface[e, 4 * j + 3] = normal[2]


@wp.func
def box_distance_sq(q: wp.vec3, lower: wp.vec3, upper: wp.vec3) -> float:
    """Squared distance from q to the box [lower, upper] (0 inside)."""
    d = wp.max(wp.max(lower - q, q - upper), wp.vec3(0.0))
    return wp.length_sq(d)


@wp.func
def offset_from(body: wp.transform, offset: wp.vec3, origin: wp.vec3) -> wp.vec3:
    """The world point ``body * offset`` minus ``origin``, as (p_body - origin) + R_body offset.

    Hand and object may lie far from the world origin, where float32 holds a position only to ~1e-7 of its
    size (50 m: ~4e-6 m); the difference of two such positions a hand's reach apart is exact, so this keeps
    the precision of the hand's scale. Forming the world point first, or R^T p - R^T t, does not (two large
    terms that cancel).
    """
    return (wp.transform_get_translation(body) - origin) + wp.quat_rotate(unit_rotation(body), offset)


@wp.func
def point_in_frame(body: wp.transform, offset: wp.vec3, frame: wp.transform) -> wp.vec3:
    """``frame^-1 * body * offset``: R_frame^T (p - t_frame), the difference taken first (see offset_from)."""
    rel = offset_from(body, offset, wp.transform_get_translation(frame))
    return wp.quat_rotate_inv(unit_rotation(frame), rel)


@wp.func
def keypoint_in_cloud_frame(
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    cloud_to_world: wp.array(dtype=wp.transform),
    e: int,
    j: int,
) -> wp.vec3:
    """Keypoint j of env e in the frame of the env's cloud (where the searches compare it with the points)."""
    return point_in_frame(body_q[e, keypoint_body[j]], keypoint_offset[j], cloud_to_world[e])


@wp.kernel
def nearest_scan_kernel(
    cloud_points: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    slot_count: wp.array(dtype=wp.int32),
    slot_lower: wp.array(dtype=wp.vec3),
    slot_upper: wp.array(dtype=wp.vec3),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    sigma_max: float,
    # outputs
    candidate_d2: wp.array3d(dtype=wp.float32),
    candidate_local: wp.array3d(dtype=wp.int32),
):
    """One thread per (env, keypoint, split k): the nearest of cloud points k, k + S, k + 2S, ... (S splits).

    An exact linear scan. With sigma_max about the size of a hand-held object, a hash-grid sphere of
    radius sigma_max holds most of the cloud anyway; the scan reads the points in order instead (the
    threads of a warp belong to one or two envs, so their reads coalesce or broadcast) and has no
    divergent cell loop. The S splits give the GPU enough threads. A keypoint whose distance to the
    cloud's bounding box exceeds sigma_max skips the scan: no point can be within range.
    """
    e, j, k = wp.tid()
    splits = candidate_d2.shape[2]
    s = env_slot[e]
    q = keypoint_in_cloud_frame(body_q, keypoint_body, keypoint_offset, cloud_to_world, e, j)
    best = int(-1)
    best_d2 = FLOAT_MAX
    # NaN fails the test, so a non-finite pose finds nothing
    if box_distance_sq(q, slot_lower[s], slot_upper[s]) <= sigma_max * sigma_max:
        start = slot_start[s]
        count = slot_count[s]
        i = k
        while i < count:
            d2 = wp.length_sq(cloud_points[start + i] - q)
            if d2 < best_d2:  # strict: the smallest index of this split on ties
                best_d2 = d2
                best = i
            i += splits
    candidate_d2[e, j, k] = best_d2
    candidate_local[e, j, k] = best


@wp.func
def scan_chunk(
    points: wp.array(dtype=wp.vec3),
    point_local: wp.array(dtype=wp.int32),
    begin: int,
    end: int,
    q: wp.vec3,
    best_in: int,
    best_d2_in: float,
):
    """The nearest of points[begin:end] to q and best_in (smallest local index on ties)."""
    best = best_in
    best_d2 = best_d2_in
    for i in range(begin, end):
        d2 = wp.length_sq(points[i] - q)
        if d2 <= best_d2:
            local = point_local[i]
            if d2 < best_d2 or local < best:
                best_d2 = d2
                best = local
    return best, best_d2


@wp.kernel
def nearest_chunks_kernel(
    chunk_points: wp.array(dtype=wp.vec3),
    chunk_point_local: wp.array(dtype=wp.int32),
    chunk_begin: wp.array(dtype=wp.int32),
    chunk_end: wp.array(dtype=wp.int32),
    chunk_lower: wp.array(dtype=wp.vec3),
    chunk_upper: wp.array(dtype=wp.vec3),
    slot_chunk_start: wp.array(dtype=wp.int32),
    slot_chunk_count: wp.array(dtype=wp.int32),
    slot_lower: wp.array(dtype=wp.vec3),
    slot_upper: wp.array(dtype=wp.vec3),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    sigma_max: float,
    # outputs
    candidate_d2: wp.array3d(dtype=wp.float32),
    candidate_local: wp.array3d(dtype=wp.int32),
):
    """One thread per (env, keypoint, split k): the nearest point within sigma_max among chunks k, k + S, ...
    of the env's cloud (ObjectClouds' spatially compact chunks), exact.

    The thread first scans its chunk whose bounding box is nearest, then every other chunk whose box lies
    within the best distance so far (and within sigma_max): a point of a skipped chunk is at least as far as
    its box, and float rounding keeps that order (the box and point distances are the same monotone
    operations), so no nearer point, nor a tie with a smaller index, is skipped. Without a point within
    sigma_max the thread reports none (-1) or a point beyond sigma_max, where the plain scan reports the
    nearest one beyond it; the Surface entry is the same either way (nothing within sigma_max).
    """
    e, j, k = wp.tid()
    splits = candidate_d2.shape[2]
    s = env_slot[e]
    q = keypoint_in_cloud_frame(body_q, keypoint_body, keypoint_offset, cloud_to_world, e, j)
    best = int(-1)
    best_d2 = FLOAT_MAX
    bound = sigma_max * sigma_max
    # NaN fails the test, so a non-finite pose finds nothing
    if box_distance_sq(q, slot_lower[s], slot_upper[s]) <= bound:
        first_chunk = slot_chunk_start[s]
        num_chunks = slot_chunk_count[s]
        nearest_box = int(-1)
        nearest_box_d2 = FLOAT_MAX
        c = k
        while c < num_chunks:
            d2 = box_distance_sq(q, chunk_lower[first_chunk + c], chunk_upper[first_chunk + c])
            if d2 < nearest_box_d2:
                nearest_box_d2 = d2
                nearest_box = c
            c += splits
        if nearest_box >= 0 and nearest_box_d2 <= bound:
            m = first_chunk + nearest_box
            best, best_d2 = scan_chunk(chunk_points, chunk_point_local, chunk_begin[m], chunk_end[m], q, best, best_d2)
            bound = wp.min(bound, best_d2)
            c = k
            while c < num_chunks:
                m = first_chunk + c
                if c != nearest_box and box_distance_sq(q, chunk_lower[m], chunk_upper[m]) <= bound:
                    best, best_d2 = scan_chunk(
                        chunk_points, chunk_point_local, chunk_begin[m], chunk_end[m], q, best, best_d2
                    )
                    bound = wp.min(bound, best_d2)
                c += splits
    candidate_d2[e, j, k] = best_d2
    candidate_local[e, j, k] = best


# Larger than any point index: the identity of a block-wide minimum over indices.
INDEX_MAX = wp.constant(2147483647)
# Threads per keypoint of the "chunks_block" search: one warp, a chunk's 32 points one per thread.
CHUNK_BLOCK_DIM = 32


@wp.func
def block_min_float(x: float) -> float:
    """The minimum of x over the threads of the block, returned to every thread (cooperative: all must call)."""
    return wp.tile_min(wp.tile(x))[0]


@wp.func
def block_min_int(x: int) -> int:
    """The minimum of x over the threads of the block, returned to every thread (cooperative: all must call)."""
    return wp.tile_min(wp.tile(x))[0]


@wp.func
def scan_chunk_block(
    points: wp.array(dtype=wp.vec3),
    point_local: wp.array(dtype=wp.int32),
    begin: int,
    end: int,
    q: wp.vec3,
    lane: int,
    width: int,
    best_in: int,
    best_d2_in: float,
):
    """The nearest of points[begin:end] to q and best_in (smallest local index on ties), the block's threads
    sharing the points; every thread gets the same answer."""
    lane_d2 = FLOAT_MAX
    lane_local = INDEX_MAX
    i = begin + lane
    while i < end:
        d2 = wp.length_sq(points[i] - q)
        local = point_local[i]
        if d2 < lane_d2 or (d2 == lane_d2 and local < lane_local):
            lane_d2 = d2
            lane_local = local
        i += width
    d2 = block_min_float(lane_d2)
    local = block_min_int(wp.where(lane_d2 == d2, lane_local, INDEX_MAX))
    best = best_in
    best_d2 = best_d2_in
    if local != INDEX_MAX and (d2 < best_d2 or (d2 == best_d2 and local < best)):
        best_d2 = d2
        best = local
    return best, best_d2


@wp.kernel
def nearest_chunks_block_kernel(
    chunk_points: wp.array(dtype=wp.vec3),
    chunk_point_local: wp.array(dtype=wp.int32),
    chunk_begin: wp.array(dtype=wp.int32),
    chunk_end: wp.array(dtype=wp.int32),
    chunk_lower: wp.array(dtype=wp.vec3),
    chunk_upper: wp.array(dtype=wp.vec3),
    slot_chunk_start: wp.array(dtype=wp.int32),
    slot_chunk_count: wp.array(dtype=wp.int32),
    slot_lower: wp.array(dtype=wp.vec3),
    slot_upper: wp.array(dtype=wp.vec3),
    cloud_normals: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    sigma_max: float,
    distance_scale: float,
    normals_first: int,
    # outputs
    surface: wp.array2d(dtype=wp.float32),
    nearest_local: wp.array2d(dtype=wp.int32),
    keypoints_world: wp.array2d(dtype=wp.vec3),
):
    """One block per (env, keypoint) (``wp.launch_tiled``, CHUNK_BLOCK_DIM threads): the exact nearest point
    within sigma_max, from the same chunks as ``nearest_chunks_kernel``, and its Surface entry.

    Chunks are scanned nearest box first, the block's threads together: each thread measures the boxes of
    chunks lane, lane + width, ...; a block minimum picks the nearest box not yet scanned (ties: the smallest
    chunk index, so the order is a strict one over (box distance, chunk) and "scanned" needs no flags); the
    threads then take one point of that chunk each and a block minimum merges them. The search ends when no
    unscanned box lies within the best distance so far (and sigma_max); as in the per-thread kernel, a
    skipped chunk's points are at least as far as its box, ties included, so the answer is exact and the
    smallest index wins ties. Every branch around a block minimum is the same in all threads of the block,
    as cooperative calls need. With one thread per block (Warp's CPU default) this is a serial best-first
    search with the same answer.
    """
    e, j, lane = wp.tid()
    width = wp.block_dim()
    n = keypoint_body.shape[0]
    s = env_slot[e]
    to_world = cloud_to_world[e]
    q = keypoint_in_cloud_frame(body_q, keypoint_body, keypoint_offset, cloud_to_world, e, j)
    best = int(-1)
    best_d2 = FLOAT_MAX
    bound = sigma_max * sigma_max
    # NaN fails the test, so a non-finite pose finds nothing
    if box_distance_sq(q, slot_lower[s], slot_upper[s]) <= bound:
        first_chunk = slot_chunk_start[s]
        num_chunks = slot_chunk_count[s]
        done_d2 = float(-1.0)  # the last chunk scanned, as (box distance, chunk)
        done_chunk = int(-1)
        searching = bool(True)
        while searching:
            # this thread's nearest unscanned chunk within the bound, then the block's
            lane_d2 = FLOAT_MAX
            lane_chunk = INDEX_MAX
            c = lane
            while c < num_chunks:
                d2 = box_distance_sq(q, chunk_lower[first_chunk + c], chunk_upper[first_chunk + c])
                if d2 <= bound and d2 < lane_d2 and (d2 > done_d2 or (d2 == done_d2 and c > done_chunk)):
                    lane_d2 = d2
                    lane_chunk = c
                c += width
            next_d2 = block_min_float(lane_d2)
            if next_d2 <= bound:
                next_chunk = block_min_int(wp.where(lane_d2 == next_d2, lane_chunk, INDEX_MAX))
                m = first_chunk + next_chunk
                best, best_d2 = scan_chunk_block(
                    chunk_points, chunk_point_local, chunk_begin[m], chunk_end[m], q, lane, width, best, best_d2
                )
                bound = wp.min(bound, best_d2)
                done_d2 = next_d2
                done_chunk = next_chunk
            else:
                searching = False
    if lane == 0:
        keypoints_world[e, j] = keypoint_world(body_q, keypoint_body, keypoint_offset, e, j)
        store_nearest(e, j, n, best, best_d2, s, to_world, cloud_normals, slot_start, sigma_max, distance_scale,
                      normals_first, surface, nearest_local)  # fmt: skip


@wp.kernel
def surface_from_candidates_kernel(
    candidate_d2: wp.array3d(dtype=wp.float32),
    candidate_local: wp.array3d(dtype=wp.int32),
    cloud_normals: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    sigma_max: float,
    distance_scale: float,
    normals_first: int,
    # outputs
    surface: wp.array2d(dtype=wp.float32),
    nearest_local: wp.array2d(dtype=wp.int32),
    keypoints_world: wp.array2d(dtype=wp.vec3),
):
    """One thread per (env, keypoint): the best of the scan's split candidates (smallest index on ties)."""
    e, j = wp.tid()
    n = keypoint_body.shape[0]
    keypoints_world[e, j] = keypoint_world(body_q, keypoint_body, keypoint_offset, e, j)
    best = int(-1)
    best_d2 = FLOAT_MAX
    for k in range(candidate_d2.shape[2]):
        i = candidate_local[e, j, k]
        d2 = candidate_d2[e, j, k]
        if i >= 0 and (d2 < best_d2 or (d2 == best_d2 and i < best)):
            best_d2 = d2
            best = i
    store_nearest(e, j, n, best, best_d2, env_slot[e], cloud_to_world[e], cloud_normals, slot_start, sigma_max,
                  distance_scale, normals_first, surface, nearest_local)  # fmt: skip


@wp.kernel
def surface_kernel(
    grids: wp.array(dtype=wp.uint64),
    cloud_points: wp.array(dtype=wp.vec3),
    cloud_normals: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    slot_lower: wp.array(dtype=wp.vec3),
    slot_upper: wp.array(dtype=wp.vec3),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    keypoint_body: wp.array(dtype=wp.int32),
    keypoint_offset: wp.array(dtype=wp.vec3),
    sigma_max: float,
    first_radius: float,
    distance_scale: float,
    normals_first: int,
    # outputs
    surface: wp.array2d(dtype=wp.float32),
    nearest_local: wp.array2d(dtype=wp.int32),
    keypoints_world: wp.array2d(dtype=wp.vec3),
):
    """One thread per (env, keypoint): exact nearest cloud point within ``sigma_max``, from hash-grid queries.

    The search radius starts at ``first_radius`` and doubles up to ``sigma_max`` while nothing is found; a
    round ends the search once its best distance is within its own radius, because every point inside that
    radius was visited, and a candidate found beyond the radius sets the next (last) round's radius.
    Keypoints near the surface (the ones that matter) therefore touch only a few cells, and each query
    cube is clipped to the cloud's bounding box.
    """
    e, j = wp.tid()
    n = keypoint_body.shape[0]
    keypoints_world[e, j] = keypoint_world(body_q, keypoint_body, keypoint_offset, e, j)

    s = env_slot[e]
    to_world = cloud_to_world[e]
    q = keypoint_in_cloud_frame(body_q, keypoint_body, keypoint_offset, cloud_to_world, e, j)

    best = int(-1)
    best_d2 = FLOAT_MAX
    if vec3_is_finite(q):
        lower = slot_lower[s]
        upper = slot_upper[s]
        base = cloud_index_base(grids, slot_start, s)
        r = wp.min(first_radius, sigma_max)
        searching = bool(True)
        while searching:
            center, half = clipped_query(q, r, lower, upper)
            if half >= 0.0:
                query = cloud_query(grids, s, center, half + QUERY_PAD)
                k = int(0)
                while wp.hash_grid_query_next(query, k):
                    i = base + k
                    d2 = wp.length_sq(cloud_points[i] - q)
                    # smallest index on exact ties: the result does not depend on traversal order
                    if d2 < best_d2 or (d2 == best_d2 and i < best):
                        best_d2 = d2
                        best = i
            if best_d2 <= r * r or r >= sigma_max:
                searching = False
            elif best >= 0:
                # a candidate beyond r bounds the answer: one more round of (just over) its distance
                # is the last; the margin keeps float rounding from failing the test above
                r = wp.min(wp.sqrt(best_d2) * 1.0001, sigma_max)
            else:
                r = wp.min(2.0 * r, sigma_max)

    local = int(-1)
    if best >= 0:
        local = best - slot_start[s]
    store_nearest(e, j, n, local, best_d2, s, to_world, cloud_normals, slot_start, sigma_max, distance_scale,
                  normals_first, surface, nearest_local)  # fmt: skip


@wp.func
def containing_voxel(p: wp.vec3, inv_voxel_size: float, resolution: int) -> int:
    """The paper's definition: the voxel that point p (anchor frame) falls in, -1 outside the grid. Voxels are
    half-open, [lo, hi) on each axis, so a point exactly on a face between two voxels belongs to the upper
    one, and a point on the grid's upper outer face is outside."""
    g = p * inv_voxel_size + wp.vec3(0.5 * float(resolution))
    res = float(resolution)
    # NaN fails every comparison, so non-finite poses mark nothing
    if g[0] >= 0.0 and g[0] < res and g[1] >= 0.0 and g[1] < res and g[2] >= 0.0 and g[2] < res:
        ix = int(wp.floor(g[0]))
        iy = int(wp.floor(g[1]))
        iz = int(wp.floor(g[2]))
        return (ix * resolution + iy) * resolution + iz
    return -1


@wp.func
def near_center_voxel(p: wp.vec3, voxel_size: float, resolution: int, k: int) -> int:
    """The authors' code's definition, candidate k of 8: a voxel whose centre lies within voxel_size / 2 of p
    (a ball around each centre; points in voxel corners are missed), -1 for none. The ball is inscribed in its
    voxel, so a point can only be near the centre of its own voxel, or of a neighbour when it lies on their
    shared face -- per axis the voxels floor(g) - 1 and floor(g), g being the point in voxel units; bit b of k
    picks the lower of the two on axis b."""
    half = 0.5 * float(resolution)
    g = p / voxel_size + wp.vec3(half)
    res = float(resolution)
    # NaN fails every comparison, so non-finite poses mark nothing
    if not (g[0] >= -1.0 and g[0] <= res + 1.0 and g[1] >= -1.0 and g[1] <= res + 1.0):
        return -1
    if not (g[2] >= -1.0 and g[2] <= res + 1.0):
        return -1
    ix = int(wp.floor(g[0])) - (k & 1)
    iy = int(wp.floor(g[1])) - ((k >> 1) & 1)
    iz = int(wp.floor(g[2])) - ((k >> 2) & 1)
    inside = ix >= 0 and ix < resolution and iy >= 0 and iy < resolution and iz >= 0
    if not (inside and iz < resolution):
        return -1
    c = wp.vec3(
        (float(ix) + 0.5 - half) * voxel_size,
        (float(iy) + 0.5 - half) * voxel_size,
        (float(iz) + 0.5 - half) * voxel_size,
    )
    if wp.length_sq(p - c) <= 0.25 * voxel_size * voxel_size:
        return (ix * resolution + iy) * resolution + iz
    return -1


@wp.func
def cloud_to_anchor_transform(to_world: wp.transform, body: wp.transform, anchor_offset: wp.transform) -> wp.transform:
    """``(body * anchor_offset)^-1 * to_world``: the cloud frame seen from the anchor, its translation
    R_anchor^T (t_cloud - t_anchor) with the difference taken first (see offset_from)."""
    q_anchor = unit_rotation(body) * wp.transform_get_rotation(anchor_offset)  # the offset's: built unit, on the host
    rel = offset_from(body, wp.transform_get_translation(anchor_offset), wp.transform_get_translation(to_world))
    return wp.transform(-wp.quat_rotate_inv(q_anchor, rel), wp.quat_inverse(q_anchor) * unit_rotation(to_world))


@wp.kernel
def cloud_to_anchor_kernel(
    cloud_to_world: wp.array(dtype=wp.transform),
    body_q: wp.array2d(dtype=wp.transform),
    anchor_body: int,
    anchor_offset: wp.transform,
    cloud_to_anchor: wp.array(dtype=wp.transform),
):
    """One thread per env: the transform from the env's cloud frame to the occupancy grid's anchor frame (once
    per env, not once per point in the scatter)."""
    e = wp.tid()
    cloud_to_anchor[e] = cloud_to_anchor_transform(cloud_to_world[e], body_q[e, anchor_body], anchor_offset)


@wp.kernel
def occupancy_kernel(
    cloud_points: wp.array(dtype=wp.vec3),
    slot_start: wp.array(dtype=wp.int32),
    slot_count: wp.array(dtype=wp.int32),
    env_slot: wp.array(dtype=wp.int32),
    cloud_to_anchor: wp.array(dtype=wp.transform),
    voxel_size: float,
    inv_voxel_size: float,
    resolution: int,
    near_center: int,
    occupancy: wp.array2d(dtype=wp.float32),
):
    """One thread per (env, cloud point): scatter the point into the voxels of the anchor frame, by the paper's
    definition (``near_center == 0``, :func:`containing_voxel`) or the authors' (:func:`near_center_voxel`).

    Scattering points costs O(points) per env, where asking every voxel for a neighbour would cost
    O(voxels x candidates); ``occupancy`` must be zeroed first. Flattened x-major: voxel (i, j, k) is column
    (i * R + j) * R + k.
    """
    e, i = wp.tid()
    s = env_slot[e]
    if i >= slot_count[s]:
        return
    p = wp.transform_point(cloud_to_anchor[e], cloud_points[slot_start[s] + i])
    # every writer stores the same value, so the races are benign
    if near_center == 0:
        v = containing_voxel(p, inv_voxel_size, resolution)
        if v >= 0:
            occupancy[e, v] = 1.0
    else:
        for k in range(8):
            v = near_center_voxel(p, voxel_size, resolution, k)
            if v >= 0:
                occupancy[e, v] = 1.0


# Threads per env of the block occupancy kernel.
OCCUPANCY_BLOCK_DIM = 256


@functools.cache
def occupancy_block_kernel(num_voxels: int):
    """The occupancy kernel for grids of ``num_voxels`` voxels (a tile's size is a compile-time constant, so
    one kernel per grid size).

    One block per env (``wp.launch_tiled``, OCCUPANCY_BLOCK_DIM threads): the env's grid lives in shared
    memory, zeroed there; the threads scatter the cloud's points into it (a point outside the grid marks an
    extra sink voxel, since every thread must take part in each element write) and the block writes the grid
    out in one coalesced store -- no separate zeroing pass, no scattered global stores, and no
    ``cloud_to_anchor_kernel`` (each thread computes the transform).
    """
    tile_voxels = num_voxels + 1  # the last one is the sink; the bounds-checked store leaves it out

    def occupancy_block(
        cloud_points: wp.array(dtype=wp.vec3),
        slot_start: wp.array(dtype=wp.int32),
        slot_count: wp.array(dtype=wp.int32),
        env_slot: wp.array(dtype=wp.int32),
        cloud_to_world: wp.array(dtype=wp.transform),
        body_q: wp.array2d(dtype=wp.transform),
        anchor_body: int,
        anchor_offset: wp.transform,
        voxel_size: float,
        inv_voxel_size: float,
        resolution: int,
        near_center: int,
        occupancy: wp.array2d(dtype=wp.float32),
    ):
        e, lane = wp.tid()
        width = wp.block_dim()
        s = env_slot[e]
        start = slot_start[s]
        count = slot_count[s]
        # the cloud-to-anchor transform, once per thread (cheap; saves cloud_to_anchor_kernel's launch)
        to_anchor = cloud_to_anchor_transform(cloud_to_world[e], body_q[e, anchor_body], anchor_offset)
        grid = wp.tile_zeros(shape=(1, tile_voxels), dtype=wp.float32, storage="shared")
        base = int(0)
        while base < count:  # the same trip count in every thread
            i = base + lane
            p = wp.vec3(FLOAT_MAX)  # outside the grid
            if i < count:
                p = wp.transform_point(to_anchor, cloud_points[start + i])
            if near_center == 0:
                v = containing_voxel(p, inv_voxel_size, resolution)
                grid[0, wp.where(v >= 0, v, tile_voxels - 1)] = 1.0
            else:
                for k in range(8):
                    v = near_center_voxel(p, voxel_size, resolution, k)
                    grid[0, wp.where(v >= 0, v, tile_voxels - 1)] = 1.0
            base += width
        wp.tile_store(occupancy, grid, offset=(e, 0))

    occupancy_block.__name__ = f"occupancy_block_{num_voxels}"
    return wp.kernel(occupancy_block, module="unique")


@wp.kernel
def gather_local_geo_kernel(
    point_features: wp.array2d(dtype=Any),
    rows_per_env: int,
    slot_start: wp.array(dtype=wp.int32),
    env_slot: wp.array(dtype=wp.int32),
    nearest_local: wp.array2d(dtype=wp.int32),
    local_geo: wp.array2d(dtype=Any),
):
    """One thread per (env, keypoint, channel): copy the nearest point's feature row (zeros if none).

    ``rows_per_env == 0``: one feature row per cloud point, aligned with the cloud buffer (features
    cached per object type). ``rows_per_env == P``: row ``e * P + i`` is point ``i`` of env ``e``
    (features recomputed per env and step). Generic over the element type: float32, or vec4 views of the same
    float32 buffers (a channel is then four floats: one 16-byte load and store per thread).
    """
    e, j, c = wp.tid()
    dim = point_features.shape[1]
    i = nearest_local[e, j]
    value = point_features.dtype(0.0)
    if i >= 0:
        row = int(0)
        if rows_per_env > 0:
            row = e * rows_per_env + i
        else:
            row = slot_start[env_slot[e]] + i
        value = point_features[row, c]
    local_geo[e, j * dim + c] = value


@wp.kernel
def clamp_counts_kernel(counts_in: wp.array(dtype=wp.int32), max_count: int, counts: wp.array(dtype=wp.int32)):
    """Valid points per env, clamped to [0, max_count]: every kernel trusts slot_count to stay inside its env's
    slice of the buffer."""
    e = wp.tid()
    counts[e] = wp.clamp(counts_in[e], 0, max_count)


@wp.kernel
def stage_world_clouds_kernel(
    points_in: wp.array2d(dtype=wp.vec3),
    normals_in: wp.array2d(dtype=wp.vec3),
    counts: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    groups: wp.array(dtype=wp.int32),
):
    """Copy per-env world-frame clouds into the flat grid buffer; padding points get group -1."""
    e, i = wp.tid()
    k = e * points_in.shape[1] + i
    points[k] = points_in[e, i]
    normals[k] = normals_in[e, i]
    if i < counts[e]:
        groups[k] = e
    else:
        groups[k] = -1

"""The batched depth camera (dexrep_warp.camera, Warp's CPU device) against a plain numpy ray caster.

A small MuJoCo model holds the object (three convex meshes; each world shows one of them through its own per-world
geom rows, as HandObjectScene re-draws objects) and two occluders, a box and a capsule, each on a free body. The
reference casts the same pixel rays in float64: Moller-Trumbore against the mesh's triangles, slabs against the box,
cylinder and spheres against the capsule. A pixel whose answer changes when the object grows and the occluders shrink
by a few float32 ulps (or the reverse) lies on a silhouette and is not compared. The last tests run the cameras on
the reorientation env's real scene.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import torch
import trimesh
import warp as wp
from conftest import DEVICE, SEED
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import dexrep_warp as dw
from dexrep_warp import camera as cam
from dexrep_warp.camera import CameraDexRep, CameraSpec, DepthCameras, look_at

pytestmark = pytest.mark.skipif(DEVICE != "cpu", reason="the camera tests build their MuJoCo Warp model on the CPU")

E, C, H, W = 3, 2, 20, 24  # envs, cameras per env, image rows and columns (not square: catches a swap)
BODY_COLUMN = [-1, 0, 1, 2]  # MuJoCo bodies: world, object, box, capsule -> columns of body_q
OBJECT, BOX, CAPSULE = 0, 1, 2  # body_q columns
# A face normal from float32 vertices turns by ~(vertex rounding / edge length): up to ~1e-4 on the convex hulls'
# smallest faces
NORMAL_ATOL = 5e-4
# MuJoCo Warp solves the capsule's quadratics in float32: near a silhouette (a ray nearly tangent) the root loses
# digits, ~5e-6 m at 0.2 mm from it and up to ~1e-4 m right at it. Pixels that keep their primitive when the
# object grows or shrinks by DEEP are compared to DEPTH_ATOL (+ the float32 rounding of the positions), the rest of
# the clear ones to SILHOUETTE_ATOL.
DEEP = 2e-4
DEPTH_ATOL = 1e-5
SILHOUETTE_ATOL = 2e-4


# ---------------------------------------------------------------------------------------------- the test model
@dataclasses.dataclass
class Geometry:
    meshes: list  # trimesh.Trimesh, object frame
    box_half: np.ndarray  # (3,)
    capsule: tuple[float, float]  # radius, half-length (axis z)


def random_geometry(rng) -> Geometry:
    meshes = [
        trimesh.convex.convex_hull(rng.normal(size=(40, 3)) * rng.uniform(0.01, 0.03, size=3)),
        trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.02, 0.04)),
        trimesh.creation.box(extents=rng.uniform(0.02, 0.06, size=3)),
    ]
    return Geometry(meshes, rng.uniform(0.005, 0.02, size=3), (rng.uniform(0.005, 0.012), rng.uniform(0.01, 0.03)))


GEOM_ROWS = (("geom_dataid", wp.int32), ("geom_size", wp.vec3), ("geom_pos", wp.vec3), ("geom_quat", wp.quat))


def build_model(geo: Geometry, kinds: np.ndarray):
    """The MuJoCo Warp model with per-world geom rows, world e showing mesh kinds[e] (:func:`select_objects`)."""
    import mujoco_warp as mjw

    spec = mujoco.MjSpec()
    for k, m in enumerate(geo.meshes):
        spec.add_mesh(name=f"mesh{k}", uservert=m.vertices.ravel().tolist(), userface=m.faces.ravel().tolist())
    body = spec.worldbody.add_body(name="object")
    body.add_freejoint()
    for k in range(len(geo.meshes)):
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh{k}")
    box = spec.worldbody.add_body(name="box")
    box.add_freejoint()
    box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=geo.box_half.tolist())
    capsule = spec.worldbody.add_body(name="capsule")
    capsule.add_freejoint()
    capsule.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[geo.capsule[0], geo.capsule[1], 0.0])
    host = spec.compile()
    m = mjw.put_model(host)
    m.host = host  # for DepthCameras(bvh_model=...)
    m.template_rows = {name: getattr(m, name).numpy()[:1] for name, _ in GEOM_ROWS}  # one row per mesh slot
    for name, dtype in GEOM_ROWS:
        setattr(m, name, wp.array(np.repeat(m.template_rows[name], len(kinds), axis=0), dtype=dtype, device=DEVICE))
    select_objects(m, kinds)
    return m


def select_objects(m, kinds: np.ndarray) -> None:
    """World e shows mesh kinds[e]: that mesh's geom row (mesh id, size, pose) copied into slot 0, the other slots
    empty (mesh id -1, size 0) -- SolverMuJoCo's padding and HandObjectScene's re-draw, in place."""
    slots = len([g for g in range(m.ngeom) if m.geom_bodyid.numpy()[g] == 1])
    for name, dtype in GEOM_ROWS:
        base = m.template_rows[name]
        rows = np.repeat(base, len(kinds), axis=0)
        for e, k in enumerate(kinds):
            rows[e, 0] = base[0, k]
            rows[e, 1:slots] = -1 if name == "geom_dataid" else 0
        getattr(m, name).assign(wp.array(rows, dtype=dtype, device=DEVICE))


def random_intrinsics(rng, near=0.01, far=1.0) -> list[CameraSpec]:
    return [
        CameraSpec(W, H, rng.uniform(18, 26), rng.uniform(18, 26), (W - 1) / 2 + rng.uniform(-2, 2),
                   (H - 1) / 2 + rng.uniform(-2, 2), near, far)
        for _ in range(C)
    ]  # fmt: skip


def unit(v):
    return v / np.linalg.norm(v)


def random_views(rng, offset: np.ndarray):
    """Object poses, body poses (E, 3, 7) and camera poses (E, C, 7), float32 values in float64: the object near
    ``offset``, cameras 0.2-0.4 m from it looking at it, the box between camera 0 and the object (covering part of
    it), the capsule next to the object."""
    bodies = np.zeros((E, 3, 7))
    poses = np.zeros((E, C, 7))
    for e in range(E):
        center = offset + rng.normal(size=3) * 0.02
        bodies[e, :, :3] = center
        bodies[e, :, 3:] = Rotation.random(3, random_state=int(rng.integers(1 << 30))).as_quat()
        for c in range(C):
            eye = center + unit(rng.normal(size=3)) * rng.uniform(0.2, 0.4)
            poses[e, c] = look_at(eye, center + rng.normal(size=3) * 0.01, up=unit(rng.normal(size=3)))
        eye = poses[e, 0, :3]
        side = np.cross(unit(center - eye), unit(rng.normal(size=3)))
        bodies[e, BOX, :3] = eye + rng.uniform(0.3, 0.6) * (center - eye) + side * rng.uniform(0.0, 0.02)
        bodies[e, CAPSULE, :3] = center + unit(rng.normal(size=3)) * rng.uniform(0.03, 0.06)
    return bodies.astype(np.float32).astype(np.float64), poses.astype(np.float32).astype(np.float64)


def make_rig(geo, kinds, specs, poses, max_points=4096, bvh=False, **kw) -> DepthCameras:
    m = build_model(geo, kinds)
    if bvh:
        kw["bvh_model"] = m.host
    return DepthCameras(m, E, 3, BODY_COLUMN, [1], specs, poses, max_points, **kw)


def to_wp(x, dtype=wp.transform):
    return wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=dtype, device=DEVICE)


def poison(rig: DepthCameras):
    """Garbage in every output, so that a value the kernels fail to write is caught."""
    for a in (rig.depth, rig.hit_distance):
        a.fill_(float("nan"))
    for a in (rig.points, rig.normals, rig.clouds.points, rig.clouds.normals):
        a.fill_(wp.vec3(float("nan")))
    rig.segmentation.fill_(7)
    rig.point_pixel.fill_(-7)
    rig.counts.fill_(-7)
    rig.clouds.slot_count.fill_(-7)


# ---------------------------------------------------------------------------------------------- the reference
def hits_triangles(o, d, tri):
    """Moller-Trumbore: (N, T) hit distances along unit rays o + t d (inf: none) and barycentrics u, v, and the
    (T, 3) face normals."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d[:, None], e2[None])
    det = (e1[None] * p).sum(-1)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - tri[:, 0]
    u = (s[None] * p).sum(-1) * inv
    q = np.cross(s, e1)
    v = (d[:, None] * q[None]).sum(-1) * inv
    t = (e2 * q).sum(-1)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(hit, t, np.inf), u, v, np.cross(e1, e2) / np.linalg.norm(np.cross(e1, e2), axis=1, keepdims=True)


def hit_mesh(o, d, mesh, pose, grow, margin):
    """Nearest hit of a convex mesh grown by ``grow`` (m; negative shrinks) about its centroid: (t, normal, edge); edge
    flags hits within ``margin`` of their face's border (float32 may pick the neighbouring face, of another normal)
    and hits on sliver faces."""
    v = mesh.vertices
    center = v.mean(0)
    h_min = np.min(np.abs(((center - mesh.triangles[:, 0]) * mesh.face_normals).sum(1)))
    v = center + (v - center) * (1.0 + grow / h_min)  # every face plane moves by at least |grow|
    tri = Rotation.from_quat(pose[3:]).apply(v.reshape(-1, 3)).reshape(v.shape)[mesh.faces] + pose[:3]
    t, u, v, n = hits_triangles(o, d, tri)
    rows = np.arange(len(d))
    best = np.argmin(t, axis=1)
    tb, ub, vb = t[rows, best], u[rows, best], v[rows, best]
    a, b, c = tri[best, 0], tri[best, 1], tri[best, 2]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    # distance to each edge: barycentric weight x the height over that edge
    to_edge = np.stack(
        [
            (1 - ub - vb) * area2 / np.linalg.norm(c - b, axis=1),
            ub * area2 / np.linalg.norm(c - a, axis=1),
            vb * area2 / np.linalg.norm(b - a, axis=1),
        ],
        1,
    )
    # a sliver face's normal is ill-conditioned in float32 (error ~ rounding / its least height): not compared either
    height = area2 / np.max([np.linalg.norm(c - b, axis=1), np.linalg.norm(c - a, axis=1),
                             np.linalg.norm(b - a, axis=1)], axis=0)  # fmt: skip
    return tb, n[best], np.isfinite(tb) & ((to_edge.min(1) < margin) | (height < 1e-4))


def hit_box(o, d, half, pose, grow, margin):
    rot = Rotation.from_quat(pose[3:])
    lo, ld = rot.inv().apply(o - pose[:3]), rot.inv().apply(d)
    h = half + grow
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - lo) / ld, (h - lo) / ld
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    enter, leave = tmin.max(1), tmax.min(1)
    hit = (enter <= leave) & (enter > 0)
    axis = tmin.argmax(1)
    n = np.zeros_like(ld)
    n[np.arange(len(d)), axis] = -np.sign(ld[np.arange(len(d)), axis])
    edge = (np.sort(tmin, axis=1)[:, -2] > enter - margin) & hit
    return np.where(hit, enter, np.inf), rot.apply(n), edge


def hit_capsule(o, d, radius, half_length, pose, grow):
    rot = Rotation.from_quat(pose[3:])
    lo, ld = rot.inv().apply(o - pose[:3]), rot.inv().apply(d)
    r, hl = radius + grow, half_length + grow
    best, normal = np.full(len(d), np.inf), np.zeros_like(ld)
    a = ld[:, 0] ** 2 + ld[:, 1] ** 2
    b = (lo[:2] * ld[:, :2]).sum(1)
    disc = b * b - a * ((lo[:2] ** 2).sum() - r * r)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((disc >= 0) & (a > 0), (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    z = lo[2] + t * ld[:, 2]
    t = np.where((t > 0) & (np.abs(z) <= hl), t, np.inf)
    p = lo + np.where(np.isfinite(t), t, 0)[:, None] * ld
    best, normal = t, np.stack([p[:, 0], p[:, 1], np.zeros(len(d))], 1) / r
    for side in (-1.0, 1.0):
        oc = lo - np.array([0.0, 0.0, side * hl])
        b = ld @ oc
        disc = b * b - (oc @ oc - r * r)
        t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        z = lo[2] + t * ld[:, 2]
        t = np.where((t > 0) & (side * z >= hl), t, np.inf)
        closer = t < best
        p = lo + np.where(np.isfinite(t), t, 0)[:, None] * ld
        best = np.where(closer, t, best)
        normal = np.where(closer[:, None], (p - [0.0, 0.0, side * hl]) / r, normal)
    return best, rot.apply(normal), np.zeros(len(d), dtype=bool)


def reference_image(spec: CameraSpec, cam_pose, geo, kind, bodies_e, grow_object=0.0, grow_occluders=0.0,
                    occluders=True, margin=1e-5):  # fmt: skip
    """One camera's reference: depth (0: nothing), hit primitive (-1 none, 0 object, 1 box, 2 capsule), world point,
    unit normal facing the camera, edge flags; (H, W) each."""
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    dc = np.stack([(u - spec.cx) / spec.fx, (v - spec.cy) / spec.fy, np.ones((H, W))], -1).reshape(-1, 3)
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    rot = Rotation.from_quat(cam_pose[3:])
    o, d = cam_pose[:3], rot.apply(dc)
    hits = [hit_mesh(o, d, geo.meshes[kind], bodies_e[OBJECT], grow_object, margin)]
    if occluders:
        hits.append(hit_box(o, d, geo.box_half, bodies_e[BOX], grow_occluders, margin))
        hits.append(hit_capsule(o, d, *geo.capsule, bodies_e[CAPSULE], grow_occluders))
    t = np.stack([h[0] for h in hits], 1)
    which = np.argmin(t, axis=1)
    rows = np.arange(len(d))
    tb = t[rows, which]
    z = tb * dc[:, 2]
    seen = np.isfinite(tb) & (z >= spec.near) & (z <= spec.far)
    normal = np.stack([h[1] for h in hits], 1)[rows, which]
    normal *= -np.sign((normal * d).sum(1, keepdims=True))
    edge = np.stack([h[2] for h in hits], 1)[rows, which]
    point = o + np.where(seen, tb, 0)[:, None] * d
    shape = (H, W)
    return (np.where(seen, z, 0).reshape(shape), np.where(seen, which, -1).reshape(shape), point.reshape(H, W, 3),
            normal.reshape(H, W, 3), edge.reshape(shape))  # fmt: skip


def reference(rig, geo, kinds, bodies, poses, tol, occluders=True):
    """Reference images for every env and camera, and the pixels that stay the same when the object grows and the
    occluders shrink by ``tol`` and the reverse ("clear"; the others lie on a silhouette) or by DEEP ("deep")."""
    out = {k: np.zeros((E, C, H, W) + s) for k, s in (("depth", ()), ("hit", ()), ("point", (3,)), ("normal", (3,)))}
    out["clear"] = np.zeros((E, C, H, W), dtype=bool)
    out["deep"] = np.zeros((E, C, H, W), dtype=bool)
    out["edge"] = np.zeros((E, C, H, W), dtype=bool)
    for e in range(E):
        for c in range(C):
            args = (rig.cameras[c], poses[e, c], geo, kinds[e], bodies[e])
            depth, hit, point, normal, edge = reference_image(*args, occluders=occluders, margin=8 * tol)
            _, hit_a, *_ = reference_image(*args, grow_object=tol, grow_occluders=-tol, occluders=occluders)
            _, hit_b, *_ = reference_image(*args, grow_object=-tol, grow_occluders=tol, occluders=occluders)
            _, hit_c, *_ = reference_image(*args, grow_object=DEEP, grow_occluders=-DEEP, occluders=occluders)
            _, hit_d, *_ = reference_image(*args, grow_object=-DEEP, grow_occluders=DEEP, occluders=occluders)
            for key, value in (("depth", depth), ("hit", hit), ("point", point), ("normal", normal), ("edge", edge)):
                out[key][e, c] = value
            out["clear"][e, c] = (hit == hit_a) & (hit == hit_b)
            out["deep"][e, c] = (hit == hit_c) & (hit == hit_d)
    out["segmentation"] = np.where(out["hit"] < 0, -1, np.where(out["hit"] == 0, 1, 0))
    return out


def check_depth(depth, ref, tol, where):
    clear, deep = ref["clear"], ref["clear"] & ref["deep"]
    assert deep.mean() > 0.8, f"too many silhouette pixels: {where}"
    np.testing.assert_allclose(depth[deep], ref["depth"][deep], atol=DEPTH_ATOL + tol, rtol=2e-6, err_msg=where)
    np.testing.assert_allclose(depth[clear], ref["depth"][clear], atol=SILHOUETTE_ATOL, err_msg=where)


def check_cloud(rig: DepthCameras, where: str):
    """The packed cloud against the cameras' own images: the object pixels in ray order, or an even stride over them
    beyond the capacity; points back-projected from the depth; padding zeros; the WorldClouds copy."""
    seg, depth = rig.segmentation.numpy(), rig.depth.numpy()
    counts, pixels = rig.counts.numpy(), rig.object_pixels.numpy()
    points, normals, pixel = rig.points.numpy(), rig.normals.numpy(), rig.point_pixel.numpy()
    P = rig.max_points
    dirs = np.stack([s.directions() for s in rig.cameras])  # (C, H * W, 3)
    poses = rig.poses.numpy()
    for e in range(E):
        flat = np.flatnonzero(seg[e].reshape(-1) == cam.SEG_OBJECT)
        n = len(flat)
        assert pixels[e] == n and counts[e] == min(n, P), where
        kept = flat if n <= P else flat[(np.arange(P) * n) // P]
        np.testing.assert_array_equal(pixel[e, : counts[e]], kept, err_msg=where)
        assert (pixel[e, counts[e] :] == -1).all() and (points[e, counts[e] :] == 0).all(), where
        assert (normals[e, counts[e] :] == 0).all(), where
        c, p = kept // (H * W), kept % (H * W)
        z = depth[e].reshape(C, -1)[c, p]
        ray = Rotation.from_quat(poses[e, c, 3:]).apply(dirs[c, p])
        expect = poses[e, c, :3] + ray * (z / dirs[c, p, 2])[:, None]
        np.testing.assert_allclose(points[e, : counts[e]], expect, atol=1e-5, rtol=1e-6, err_msg=where)
        nk = normals[e, : counts[e]]
        np.testing.assert_allclose(np.linalg.norm(nk, axis=1), 1.0, atol=1e-5, err_msg=where)
        assert ((nk * ray).sum(1) < 0).all(), f"a normal faces away from its camera: {where}"
    np.testing.assert_array_equal(rig.clouds.slot_count.numpy(), counts, err_msg=where)
    np.testing.assert_array_equal(rig.clouds.points.numpy().reshape(E, P, 3), points, err_msg=where)
    np.testing.assert_array_equal(rig.clouds.normals.numpy().reshape(E, P, 3), normals, err_msg=where)


# ---------------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("bvh", [False, True], ids=["brute_force", "bvh"])
@pytest.mark.parametrize("offset", [0.0, 100.0])
def test_depth_segmentation_normals_and_cloud_match_the_reference(rng, offset, bvh):
    """Random meshes, poses, intrinsics and occluders, near the origin and 100 m from it, cast geom by geom or
    through MuJoCo Warp's BVHs; two rounds on the same cameras with poisoned outputs (everything is rewritten), new
    poses and other objects in the worlds (their geom rows rewritten in place, as a re-draw does)."""
    geo = random_geometry(rng)
    shift = unit(rng.normal(size=3)) * offset
    # float32 holds coordinates to ~1e-7 of their size: the silhouette margin and the tolerances follow
    ulp = float(np.spacing(np.float32(offset + 1.0)))
    tol = 2e-6 + 16 * ulp
    # a capsule's normal comes from the hit point relative to its axis (a float32 root, and a difference of world
    # coordinates): its error is the hit's over the radius
    capsule_normal_atol = NORMAL_ATOL + (DEPTH_ATOL + 4 * ulp) / geo.capsule[0]
    kinds = np.array([0, 2, int(rng.integers(0, 3))])
    bodies, poses = random_views(rng, shift)
    rig = make_rig(geo, kinds, random_intrinsics(rng), poses, noise_sigma=0.0, bvh=bvh)
    for round_ in range(2):
        if round_:
            kinds = np.array([1, 1, int(rng.integers(0, 3))])  # every mesh is seen in some world over the rounds
            select_objects(rig.model, kinds)
            bodies, poses = random_views(rng, shift)
            rig.set_poses(poses)
        poison(rig)
        rig.capture(to_wp(bodies))
        ref = reference(rig, geo, kinds, bodies, poses, tol)
        where = f"seed {SEED} offset {offset} bvh {bvh} round {round_} kinds {kinds.tolist()}"
        depth, seg = rig.depth.numpy(), rig.segmentation.numpy()
        assert np.isfinite(depth).all() and set(np.unique(seg)) <= {-1, 0, 1}, where
        clear = ref["clear"]
        assert clear.mean() > 0.9, f"too many silhouette pixels: {where}"
        bad = clear & (seg != ref["segmentation"])
        assert not bad.any(), f"segmentation differs at {np.argwhere(bad)[:5].tolist()}: {where}"
        check_depth(depth, ref, tol, where)
        # normals: MuJoCo Warp's, turned to face the camera, of the same faces (away from silhouettes, where the
        # capsule's hit point is a float32 quadratic's root)
        hit = clear & ref["deep"] & (ref["hit"] >= 0) & ~ref["edge"]
        normal_px = rig._hit_normal.numpy().reshape(E, C, H, W, 3)[hit]
        normal_px /= np.linalg.norm(normal_px, axis=-1, keepdims=True)
        sign = np.sign((normal_px * ref["normal"][hit]).sum(-1, keepdims=True))
        normal_atol = np.where(ref["hit"] == CAPSULE, capsule_normal_atol, NORMAL_ATOL)
        err = np.abs(normal_px * sign - ref["normal"][hit]).max(-1)
        assert (err <= normal_atol[hit]).all(), (
            f"normals off by {err.max()} at {np.argwhere(hit)[err.argmax()]}: {where}"
        )
        check_cloud(rig, where)
        # the cloud's points and normals are the reference's at their pixels
        counts, pixel = rig.counts.numpy(), rig.point_pixel.numpy()
        assert (counts < rig.max_points).all(), where
        for e in range(E):
            px = pixel[e, : counts[e]]
            ok = (clear & ref["deep"] & ~ref["edge"])[e].reshape(-1)[px]
            np.testing.assert_allclose(rig.points.numpy()[e, : counts[e]][ok], ref["point"][e].reshape(-1, 3)[px][ok],
                                       atol=2 * tol, err_msg=where)  # fmt: skip
            normals, expect = rig.normals.numpy()[e, : counts[e]][ok], ref["normal"][e].reshape(-1, 3)[px][ok]
            np.testing.assert_allclose(normals, expect, atol=NORMAL_ATOL, err_msg=where)  # the object: a mesh
        # the scene has each case: the object, an occluder, nothing
        assert (seg == 1).any() and (seg == 0).any() and (seg == -1).any(), where


@pytest.mark.parametrize("occluder", ["box", "capsule"])
def test_an_occluder_hides_the_object_behind_it(rng, occluder):
    """A plate (box) filling camera 0's view 5 cm ahead of it hides the whole object there; a bar (capsule) across
    the middle of the view hides a stripe of it. Hidden pixels turn to "other" at a nearer depth, nothing else in
    camera 0 changes, and the images are the reference's; the occluder moved away gives the object back."""
    geo = random_geometry(rng)
    if occluder == "box":
        geo.box_half = np.array([0.06, 0.06, 0.002])
    else:
        geo.capsule = (0.006, 0.1)
    kinds = np.ones(E, dtype=np.int64)  # the sphere
    bodies, poses = random_views(rng, np.zeros(3))
    column = BOX if occluder == "box" else CAPSULE
    blocked = bodies.copy()
    blocked[:, [BOX, CAPSULE], :3] += 10.0  # neither occluder in sight ...
    for e in range(E):  # ... but this one in front of camera 0
        rot = Rotation.from_quat(poses[e, 0, 3:])
        ahead = 0.05 if occluder == "box" else 0.5 * np.linalg.norm(bodies[e, OBJECT, :3] - poses[e, 0, :3])
        blocked[e, column, :3] = poses[e, 0, :3] + rot.apply([0.0, 0.0, ahead])
        # the box faces the camera; the capsule's axis (its z) lies along the image's x axis
        turn = Rotation.identity() if occluder == "box" else Rotation.from_euler("y", 90, degrees=True)
        blocked[e, column, 3:] = (rot * turn).as_quat()
    blocked = blocked.astype(np.float32).astype(np.float64)
    free = blocked.copy()
    free[:, column, :3] += 10.0
    # a narrower view (about +-11 degrees) than the other tests': the object covers more pixels
    specs = [dataclasses.replace(s, fx=2.5 * s.fx, fy=2.5 * s.fy) for s in random_intrinsics(rng)]
    rig = make_rig(geo, kinds, specs, poses, noise_sigma=0.0)
    rig.capture(to_wp(free))
    seg_free, depth_free = rig.segmentation.numpy().copy(), rig.depth.numpy().copy()
    poison(rig)
    rig.capture(to_wp(blocked))
    seg, depth = rig.segmentation.numpy(), rig.depth.numpy()
    where = f"seed {SEED} {occluder}"
    was_object = seg_free[:, 0] == 1
    hidden = was_object & (seg[:, 0] != 1)
    assert hidden.any(), f"nothing hidden: {where}"
    assert (seg[:, 0][hidden] == 0).all() and (depth[:, 0][hidden] < depth_free[:, 0][hidden]).all(), where
    changed = seg[:, 0] != seg_free[:, 0]
    assert (changed <= (seg[:, 0] == 0)).all(), f"the occluder uncovered something: {where}"
    if occluder == "box":
        assert not (seg[:, 0] == 1).any(), f"the object shows through the plate: {where}"
    else:
        assert (was_object & ~hidden).any(), f"the bar hides all of the object: {where}"
    check_cloud(rig, where)
    ref = reference(rig, geo, kinds, blocked, poses, 4e-6)
    clear = ref["clear"]
    assert not (clear & (seg != ref["segmentation"])).any(), where
    check_depth(depth, ref, 4e-6, where)


@pytest.mark.parametrize("max_points", [1, 7, 40])
def test_more_object_pixels_than_capacity_are_subsampled_by_an_even_stride(rng, max_points):
    geo = random_geometry(rng)
    bodies, poses = random_views(rng, np.zeros(3))
    bodies[:, [BOX, CAPSULE], :3] += 10.0  # no occluders
    specs = [dataclasses.replace(s, fx=2.5 * s.fx, fy=2.5 * s.fy) for s in random_intrinsics(rng)]  # a closer look
    kinds = np.ones(E, dtype=np.int64)  # the sphere
    rig = make_rig(geo, kinds, specs, poses, max_points=max_points, noise_sigma=0.002, seed=3)
    for step in range(2):
        poison(rig)
        rig.capture(to_wp(bodies))
        where = f"seed {SEED} max_points {max_points} step {step}"
        assert (rig.object_pixels.numpy() > max_points).all(), f"the scene fits the capacity: {where}"
        check_cloud(rig, where)


def test_envs_without_object_pixels_have_empty_clouds(rng):
    """Cameras looking away from everything: depth 0, segmentation -1, count 0, the cloud all padding."""
    geo = random_geometry(rng)
    bodies, poses = random_views(rng, np.zeros(3))
    bodies[:, :, :3] += 50.0  # everything far behind the cameras' far plane
    rig = make_rig(geo, np.zeros(E, dtype=np.int64), random_intrinsics(rng), poses, max_points=16)
    poison(rig)
    rig.capture(to_wp(bodies))
    assert (rig.depth.numpy() == 0).all() and (rig.segmentation.numpy() == -1).all()
    assert (rig.counts.numpy() == 0).all() and (rig.object_pixels.numpy() == 0).all()
    check_cloud(rig, f"seed {SEED}")


def test_near_and_far_planes_clip(rng):
    """Geometry nearer than near is not drawn (what lies behind it is seen), geometry beyond far is nothing."""
    geo = random_geometry(rng)
    geo.box_half = np.full(3, 0.004)
    kinds = np.zeros(E, dtype=np.int64)
    bodies, poses = random_views(rng, np.zeros(3))
    for e in range(E):  # a small box 3 cm ahead of camera 0, in the middle of its view
        bodies[e, BOX, :3] = poses[e, 0, :3] + Rotation.from_quat(poses[e, 0, 3:]).apply([0.0, 0.0, 0.03])
    bodies = bodies.astype(np.float32).astype(np.float64)
    moved = bodies.copy()
    moved[:, BOX, :3] += 10.0
    specs = random_intrinsics(rng)
    seen = make_rig(geo, kinds, specs, poses, noise_sigma=0.0)
    seen.capture(to_wp(bodies))
    assert (seen.segmentation.numpy()[:, 0, H // 2, W // 2] == 0).all(), "the box is not in the view"
    clipped = [dataclasses.replace(s, near=0.05) for s in specs]
    rig = make_rig(geo, kinds, clipped, poses, noise_sigma=0.0)
    rig.capture(to_wp(bodies))
    twin = make_rig(geo, kinds, clipped, poses, noise_sigma=0.0)
    twin.capture(to_wp(moved))
    np.testing.assert_array_equal(rig.segmentation.numpy()[:, 0], twin.segmentation.numpy()[:, 0])
    np.testing.assert_allclose(rig.depth.numpy()[:, 0], twin.depth.numpy()[:, 0], atol=1e-6)
    assert (rig.depth.numpy()[rig.depth.numpy() > 0] >= 0.05 - 1e-6).all()
    radius = np.linalg.norm(geo.meshes[0].vertices, axis=1).max()
    dist = np.linalg.norm(poses[:, :, :3] - bodies[:, None, OBJECT, :3], axis=-1)
    far = [dataclasses.replace(s, far=float(dist.min() - radius - 0.005)) for s in specs]
    rig = make_rig(geo, kinds, far, poses, noise_sigma=0.0)
    rig.capture(to_wp(moved))
    assert (rig.segmentation.numpy() != 1).all() and (rig.counts.numpy() == 0).all()
    assert (rig.depth.numpy() <= far[0].far + 1e-6).all()


def wall_rig(rng, noise_sigma, seed, max_points=64):
    """Four envs whose one camera sees only the box, a wall 0.3 m ahead that fills the image (the "object" here)."""
    geo = random_geometry(rng)
    geo.box_half = np.array([1.0, 1.0, 0.01])
    n = 4
    bodies = np.zeros((n, 3, 7))
    bodies[..., 6] = 1.0
    bodies[:, OBJECT, :3] = bodies[:, CAPSULE, :3] = 100.0
    poses = np.stack([look_at([0.0, 0.0, 0.3 + 0.01 * e], [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0]) for e in range(n)])
    spec = CameraSpec.from_fov(32, 32, 60.0, 0.01, 2.0)
    model = build_model(geo, np.zeros(n, dtype=np.int64))
    rig = DepthCameras(model, n, 3, BODY_COLUMN, [2], spec, poses[:, None], max_points, noise_sigma=noise_sigma,
                       seed=seed)  # fmt: skip
    return rig, to_wp(bodies)


def test_depth_noise_is_gaussian_along_the_ray_with_sigma(rng):
    """Noise 2 mm: over 4096 pixels mean ~0 and std ~sigma, fresh at every capture, repeatable for a seed; the noisy
    point stays on its pixel's ray at the noisy depth."""
    seed = int(rng.integers(1 << 30))
    clean, body_q = wall_rig(rng, 0.0, seed)
    clean.capture(body_q)
    truth = clean.depth.numpy().copy()
    assert (truth > 0).all()
    rig, body_q = wall_rig(rng, 0.002, seed)
    noise = []
    for _ in range(2):
        rig.capture(body_q)
        noise.append((rig.depth.numpy() - truth).ravel())
    where = f"seed {SEED} noise seed {seed}"
    for x in noise:
        assert abs(x.mean()) < 4 * 0.002 / np.sqrt(x.size), where
        assert abs(x.std() / 0.002 - 1) < 0.06, f"std {x.std()}: {where}"
    assert abs(np.corrcoef(noise[0], noise[1])[0, 1]) < 0.1, f"the same noise twice: {where}"
    assert (np.abs(noise[0]) < 6 * 0.002).all() and np.isfinite(noise[0]).all(), where
    twin, _ = wall_rig(rng, 0.002, seed)
    twin.capture(body_q)
    np.testing.assert_array_equal(twin.depth.numpy().ravel() - truth.ravel(), noise[0], err_msg=where)
    rig.reseed(seed)
    rig.capture(body_q)
    np.testing.assert_array_equal(rig.depth.numpy().ravel() - truth.ravel(), noise[0], err_msg=where)
    check_cloud_points_on_rays(rig, where)


def check_cloud_points_on_rays(rig, where):
    poses, depth = rig.poses.numpy(), rig.depth.numpy()
    dirs = rig.cameras[0].directions()
    for e in range(rig.num_envs):
        k = rig.counts.numpy()[e]
        px = rig.point_pixel.numpy()[e, :k]
        local = Rotation.from_quat(poses[e, 0, 3:]).inv().apply(rig.points.numpy()[e, :k] - poses[e, 0, :3])
        np.testing.assert_allclose(local[:, 2], depth[e, 0].reshape(-1)[px], atol=2e-6, err_msg=where)
        np.testing.assert_allclose(np.cross(local, dirs[px]), 0.0, atol=2e-6, err_msg=where)


def test_a_non_finite_camera_pose_after_the_first_call_sees_nothing(rng):
    geo = random_geometry(rng)
    bodies, poses = random_views(rng, np.zeros(3))
    rig = make_rig(geo, np.zeros(E, dtype=np.int64), random_intrinsics(rng), poses, max_points=32)
    rig.capture(to_wp(bodies))
    assert (rig.counts.numpy() > 0).all()
    bad = poses.copy()
    bad[1, :, 0] = np.nan  # env 1: both cameras
    bad[2, 0, 3:] = 0.0  # env 2, camera 0: a zero quaternion
    rig.set_poses(to_wp(bad))
    poison(rig)
    rig.capture(to_wp(bodies))
    depth, seg = rig.depth.numpy(), rig.segmentation.numpy()
    assert np.isfinite(depth).all() and (depth[1] == 0).all() and (seg[1] == -1).all()
    assert (depth[2, 0] == 0).all() and (seg[2, 0] == -1).all() and (seg[2, 1] == 1).any()
    assert np.isfinite(rig.clouds.points.numpy()).all() and rig.counts.numpy()[1] == 0
    check_cloud(rig, f"seed {SEED}")


def one_line(excinfo):
    text = str(excinfo.value)
    assert "\n" not in text, text
    return text


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("fx", 0.0, "fx must be a positive"),
        ("fy", float("nan"), "fy must be a positive"),
        ("cx", float("inf"), "cx must be a finite"),
        ("width", 0, "width must be a positive int"),
        ("height", 2.5, "height must be a positive int"),
        ("near", 0.0, "0 < near < far"),
        ("far", 0.005, "0 < near < far"),
        ("far", float("inf"), "0 < near < far"),
    ],
)
def test_bad_intrinsics_are_one_line_errors(field, value, match):
    good = dict(width=16, height=16, fx=20.0, fy=20.0, cx=7.5, cy=7.5, near=0.01, far=1.0)
    with pytest.raises(ValueError, match=match) as e:
        CameraSpec(**{**good, field: value})
    one_line(e)


def test_bad_cameras_poses_and_inputs_are_one_line_errors(rng):
    geo = random_geometry(rng)
    kinds = np.zeros(E, dtype=np.int64)
    bodies, poses = random_views(rng, np.zeros(3))
    specs = random_intrinsics(rng)
    model = build_model(geo, kinds)

    def rig(**kw):
        args = dict(model=model, num_envs=E, num_bodies=3, body_column=BODY_COLUMN, object_bodies=[1], cameras=specs,
                    poses=poses, max_points=16)  # fmt: skip
        return DepthCameras(**{**args, **kw})

    bad_pose = poses.copy()
    bad_pose[0, 1, 2] = np.inf
    zero_quat = poses.copy()
    zero_quat[2, 0, 3:] = 0.0
    cases = [
        (dict(cameras=[specs[0], dataclasses.replace(specs[1], width=W + 1)]), "same width and height"),
        (dict(cameras=[]), "non-empty sequence"),
        (dict(poses=bad_pose), "non-finite"),
        (dict(poses=zero_quat), "zero-length quaternions"),
        (dict(poses=poses[:, :1]), r"poses must be \(2, 7\) or \(3, 2, 7\)"),
        (dict(max_points=0), "max_points must be a positive int"),
        (dict(noise_sigma=-0.001), "noise_sigma"),
        (dict(seed=-1), r"seed must be an int in \[0, 2\^31\)"),
        (dict(num_bodies=0), "num_bodies must be a positive int"),
        (dict(body_column=BODY_COLUMN[:3]), "body_column has 3 entries"),
        (dict(body_column=[-1, 0, 1, 3]), r"body_column entries must lie in \[-1, 3\)"),
        (dict(object_bodies=[7]), "object_bodies"),
        (dict(num_envs=E + 1), "has rows for 3 worlds"),
        (dict(bvh_model=mujoco.MjModel.from_xml_string("<mujoco/>")), "bvh_model has 0 geoms"),
    ]
    for kw, match in cases:
        with pytest.raises(ValueError, match=match) as e:
            rig(**kw)
        one_line(e)
    with pytest.raises(ValueError, match="distinct") as e:
        look_at([0.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    one_line(e)
    with pytest.raises(ValueError, match="fovy_deg") as e:
        CameraSpec.from_fov(16, 16, 180.0)
    one_line(e)
    r = rig()
    nan_bodies = bodies.copy()
    nan_bodies[1, BOX, 4] = np.nan
    with pytest.raises(ValueError, match="body_q has non-finite poses") as e:
        r.capture(to_wp(nan_bodies))
    one_line(e)
    with pytest.raises(ValueError, match=r"body_q: need a wp.array of") as e:
        r.capture(to_wp(bodies[:, :2]))
    one_line(e)


def test_camera_dexrep_bad_inputs_are_one_line_errors(rng):
    geo = random_geometry(rng)
    kinds = np.zeros(E, dtype=np.int64)
    bodies, poses = random_views(rng, np.zeros(3))
    rig = make_rig(geo, kinds, random_intrinsics(rng), poses, max_points=64)
    hand = dw.HandSpec("probe", (dw.Keypoint("box", (0.0, 0.0, 0.01)),), dw.Keypoint("box"), dw.DexRepConfig())
    names = ["object", "box", "capsule"]
    full = dw.ObjectClouds.from_meshes(geo.meshes, None, num_points=64)
    cases = [
        (lambda: CameraDexRep("rig", hand, names), "cameras must be DepthCameras"),
        (lambda: CameraDexRep(rig, hand, names, object_clouds="clouds"), "object_clouds must be ObjectClouds"),
        (lambda: CameraDexRep(rig, hand, names).compute_env(), "build it with CameraDexRep.from_env"),
    ]
    ok_pose, ok_id = to_wp(bodies[:, OBJECT]), wp.array(kinds.astype(np.int32), dtype=wp.int32, device=DEVICE)
    features = wp.zeros((full.num_points, 8), dtype=wp.float32, device=DEVICE)
    bad_pose = bodies[:, OBJECT].copy()
    bad_pose[0, 0] = np.nan
    bad_id = wp.array(np.array([0, 5, 0], dtype=np.int32), dtype=wp.int32, device=DEVICE)
    for args, match in (
        ((features, ok_pose, ok_id), "build CameraDexRep with object_clouds"),
        ((wp.zeros((3, 8), dtype=wp.float32, device=DEVICE), ok_pose, ok_id), "one row per full-cloud point"),
        ((features, ok_pose, bad_id), r"object_id must lie in \[0, 3\)"),
        ((features, to_wp(bad_pose), ok_id), "object_pose has non-finite entries"),
    ):
        clouds = None if "object_clouds" in match else full
        cases.append((lambda a=args, c=clouds: _gather(rig, hand, names, c, bodies, *a), match))
    for call, match in cases:
        with pytest.raises(ValueError, match=match) as e:
            call()
        one_line(e)


def _gather(rig, hand, names, clouds, bodies, *args):
    cd = CameraDexRep(rig, hand, names, object_clouds=clouds)
    cd.compute(to_wp(bodies))
    cd.gather_local_geo(*args)


def test_look_at_points_the_optical_axis_at_the_target(rng):
    for _ in range(5):
        eye, target = rng.normal(size=3), rng.normal(size=3)
        up = unit(rng.normal(size=3))
        pose = look_at(eye, target, up)
        rot = Rotation.from_quat(pose[3:])
        np.testing.assert_allclose(rot.apply([0.0, 0.0, 1.0]), unit(target - eye), atol=1e-12)
        assert rot.apply([0.0, -1.0, 0.0]) @ up > 0  # the image's up leans to up
        assert abs(rot.apply([1.0, 0.0, 0.0]) @ up) < 1e-12  # no roll
    pose = look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])  # straight down, along up
    np.testing.assert_allclose(Rotation.from_quat(pose[3:]).apply([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0], atol=1e-12)


def test_depth_pngs(rng, tmp_path):
    from PIL import Image

    depth = np.zeros((2, 1, 4, 5), dtype=np.float32)
    depth[0, 0, 1, 1], depth[0, 0, 2, 3], depth[0, 0, 3, 4] = 0.3, 0.5, 0.4
    depth[1, 0] = 0.7
    paths = cam.save_depth_pngs(torch.from_numpy(depth), tmp_path / "png")
    assert [p.name for p in paths] == ["depth_env0_cam0.png", "depth_env1_cam0.png"]
    img = np.asarray(Image.open(paths[0]))
    assert img.shape == (4, 5) and img.dtype == np.uint8
    assert img[1, 1] == 255 and img[2, 3] == 1 and img[3, 4] == 128 and (img[depth[0, 0] == 0] == 0).all()
    assert (np.asarray(Image.open(paths[1])) == 255).all()
    with pytest.raises(ValueError, match=r"need \(E, C, H, W\)"):
        cam.save_depth_pngs(depth[0, 0], tmp_path)


# ---------------------------------------------------------------------------------------------- on the real env
@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from dexrep_warp import localgeo as lg
    from dexrep_warp.tasks.reorient import ReorientEnv, ReorientEnvCfg

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("enc") / "encoder.pt"
    lg.save_encoder(path, lg.PointNetEncoder())
    cfg = ReorientEnvCfg(num_envs=2, device="cpu", objects=("009_gelatin_box", "013_apple"), localgeo_encoder=str(path))
    return ReorientEnv(cfg, verbose=False)


def env_views(env, rng):
    """Two cameras per env 0.3-0.4 m from the object, above the palm."""
    sc = env.scene
    poses = []
    for e in range(env.num_envs):
        center = sc.body_q[e, sc.object_body, :3].numpy().astype(np.float64)
        views = []
        for _ in range(2):
            d = unit(np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 1.5)]))
            views.append(look_at(center + d * rng.uniform(0.3, 0.4), center))
        poses.append(views)
    return np.array(poses)


def test_geom_poses_follow_the_simulator_bodies(env):
    """The geoms' world poses the cameras compute from Newton's body_q are MuJoCo Warp's own kinematics of the same
    state (meshes in MuJoCo's re-centred frames, quaternion orders, Newton's body order)."""
    import mujoco_warp as mjw

    env.step(torch.zeros(env.num_envs, env.num_actions))  # MuJoCo Warp's qpos is Newton's state after a step
    rig = DepthCameras.from_scene(env.scene, CameraSpec.from_fov(8, 8, 45.0), look_at([1.0, 0.5, 0.6], [1.0, 0.9, 0.2]),
                                  max_points=8)  # fmt: skip
    rig.capture(env.scene.body_q)
    m, d = env.scene.solver.mjw_model, env.scene.solver.mjw_data
    mjw.kinematics(m, d)
    np.testing.assert_allclose(rig._geom_xpos.numpy(), d.geom_xpos.numpy(), atol=2e-6)
    np.testing.assert_allclose(rig._geom_xmat.numpy(), d.geom_xmat.numpy(), atol=2e-6)


def test_each_world_sees_its_own_object_also_after_a_redraw(env, rng):
    """The object pixels lie on the env's object (near its full cloud, within the convex parts' deviation from it):
    after swapping the two worlds' objects (HandObjectScene.redraw_objects copies MuJoCo rows) each sees the other."""
    sc = env.scene
    poses = env_views(env, rng)
    spec = CameraSpec.from_fov(32, 32, 40.0, 0.05, 1.5)
    rig = DepthCameras.from_scene(sc, [spec, spec], poses, max_points=512, noise_sigma=0.0)
    clouds = env.clouds

    def distances(e, k):
        s, n = clouds.starts_host[k], clouds.counts_host[k]
        pose = sc.body_q[e, sc.object_body].numpy().astype(np.float64)
        full = Rotation.from_quat(pose[3:]).apply(clouds.points.numpy()[s : s + n]) + pose[:3]
        count = rig.counts.numpy()[e]
        return cKDTree(full).query(rig.points.numpy()[e, :count])[0]

    before = sc.object_id.clone()
    try:
        for swap in (False, True):
            if swap:
                sc.redraw_objects(1 - before.long())
            rig.capture(sc.body_q)
            assert (rig.counts.numpy() > 20).all(), f"swap {swap}"
            for e in range(env.num_envs):
                own, other = int(sc.object_id[e]), 1 - int(sc.object_id[e])
                # the cloud samples the visual mesh (~4 mm apart), the camera sees the convex parts
                mine, theirs = distances(e, own), distances(e, other)
                where = f"swap {swap} env {e}: {np.percentile(mine, 90)}, {np.percentile(theirs, 90)} m"
                assert np.percentile(mine, 90) < 0.0045, where
                assert np.percentile(theirs, 90) > 0.008, where  # the other object does not fit
    finally:
        sc.redraw_objects(before.long())


def test_the_bvh_cast_sees_what_the_brute_force_one_does_on_the_scene(env, rng):
    """The hand's colliders (capsules, boxes, a mesh), the objects' convex parts, the floor: the same images through
    MuJoCo Warp's BVHs as geom by geom, also after the objects are swapped (the BVH refit reads the per-world rows)."""
    sc = env.scene
    spec = CameraSpec.from_fov(40, 32, 50.0, 0.05, 1.5)
    poses = env_views(env, rng)
    rigs = [DepthCameras.from_scene(sc, [spec, spec], poses, 512, noise_sigma=0.0, bvh=b) for b in (False, True)]
    before = sc.object_id.clone()
    try:
        for swap in (False, True):
            if swap:
                sc.redraw_objects(1 - before.long())
            for rig in rigs:
                rig.capture(sc.body_q)
            (seg, depth), (seg_bvh, depth_bvh) = [(r.segmentation.numpy(), r.depth.numpy()) for r in rigs]
            same = (seg == seg_bvh) & (rigs[0].hit_geom.numpy() == rigs[1].hit_geom.numpy()).reshape(seg.shape)
            where = f"seed {SEED} swap {swap}"
            assert same.mean() > 0.995, where  # a few silhouette pixels may flip
            np.testing.assert_allclose(depth_bvh[same], depth[same], atol=2e-5, err_msg=where)
            assert (seg == 0).any() and (seg == 1).any(), where
    finally:
        sc.redraw_objects(before.long())


def test_camera_dexrep_on_the_env_matches_the_reference(env, rng):
    """compute_env: Surface and Occupancy of the partial clouds (the per-step WorldClouds path) against the numpy
    reference, Local-Geo rows of the full-cloud points nearest to each keypoint's nearest partial point."""
    from test_features import check_against_reference

    poses = env_views(env, rng)
    spec = CameraSpec.from_fov(24, 24, 40.0, 0.05, 1.5)
    cd = CameraDexRep.from_env(env, [spec, spec], poses, max_points=256, seed=int(rng.integers(1 << 30)))
    assert cd.extractor.nearest_search == "scan"
    sc = env.scene
    with pytest.raises(ValueError, match="no hand 'left' in the scene") as e:
        CameraDexRep.from_env(env, spec, poses[:, :1], hand="left")
    one_line(e)
    for step in range(2):
        if step:
            env.step(torch.zeros(env.num_envs, env.num_actions))
        cd.extractor.surface.fill_(float("nan"))
        cd.extractor.occupancy.fill_(float("nan"))
        if cd.local_geo is not None:
            cd.local_geo.fill_(float("nan"))
        groups = cd.compute_env()
        where = f"seed {SEED} step {step}"
        assert {k: tuple(v.shape) for k, v in groups.items()} == {"dexrep": (2, 1080), "localgeo": (2, 1280)}, where
        counts = cd.cameras.counts.numpy()
        assert (counts > 0).all(), where
        pts, nrm = cd.cameras.points.numpy(), cd.cameras.normals.numpy()
        partial = dw.ObjectClouds([p[:n] for p, n in zip(pts, counts)], [q[:n] for q, n in zip(nrm, counts)], None)
        identity = np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1))
        bodies = sc.body_q.numpy().astype(np.float64)
        check_against_reference(cd.extractor, partial, identity, np.arange(2), bodies, context=where)
        np.testing.assert_array_equal(groups["dexrep"].numpy(), np.concatenate([cd.surface.numpy(),
                                                                                 cd.occupancy.numpy()], 1))  # fmt: skip
        # Local-Geo: partial point -> nearest full-cloud point (object frame) -> its cached row
        table, near = env.localgeo().numpy(), cd.nearest_index.numpy()
        lg = groups["localgeo"].numpy().reshape(2, cd.extractor.num_keypoints, -1)
        c = env.clouds
        for e in range(2):
            k = int(sc.object_id[e])
            s, n = c.starts_host[k], c.counts_host[k]
            pose = sc.body_q[e, sc.object_body].numpy().astype(np.float64)
            tree = cKDTree(c.points.numpy()[s : s + n])
            for j, i in enumerate(near[e]):
                if i < 0:
                    np.testing.assert_array_equal(lg[e, j], 0.0, err_msg=where)
                    continue
                local = Rotation.from_quat(pose[3:]).inv().apply(pts[e, i] - pose[:3])
                d_ref, full = tree.query(local)
                got = cd.nearest_full.numpy()[e, j]
                if got != full:  # a tie in float32: as near as the reference's
                    assert abs(np.linalg.norm(tree.data[got] - local) - d_ref) < 1e-6, where
                np.testing.assert_array_equal(lg[e, j], table[s + got], err_msg=where)
        assert (near >= 0).any(), where


def test_local_geo_recomputed_from_the_partial_clouds(env, rng):
    """localgeo="partial": the env's encoder on each env's partial cloud; a valid point's row is the one of its env's
    valid points encoded alone (padding is copies of valid points, which per-point layers and max-pools ignore)."""
    from dexrep_warp import localgeo as lg

    with pytest.raises(ValueError, match="localgeo='dense'") as e:
        CameraDexRep.from_env(env, CameraSpec.from_fov(8, 8, 40.0), look_at([0, 0, 1], [0, 0, 0]), localgeo="dense")
    one_line(e)
    spec = CameraSpec.from_fov(24, 24, 40.0, 0.05, 1.5)
    cd = CameraDexRep.from_env(env, [spec, spec], env_views(env, rng), max_points=160, localgeo="partial")
    groups = cd.compute_env()
    where = f"seed {SEED}"
    counts, pts = cd.cameras.counts.numpy(), cd.cameras.points.numpy()
    assert (counts > 1).all() and (counts < 160).any(), where  # a padded cloud among them
    features = cd.encode_partial(env.localgeo.encoder).numpy()
    encoder = env.localgeo.encoder
    for e in range(env.num_envs):
        alone = torch.from_numpy(pts[e, : counts[e]])[None]
        with torch.no_grad():
            expect = encoder.forward_unchecked(lg.normalize_cloud(alone))[0][0].numpy()
        np.testing.assert_allclose(features[e, : counts[e]], expect, atol=2e-4, rtol=1e-4, err_msg=where)
        assert (features[e, counts[e] :] == 0).all(), where
    near = cd.nearest_index.numpy()
    rows = groups["localgeo"].numpy().reshape(env.num_envs, cd.extractor.num_keypoints, -1)
    expect = np.where((near >= 0)[..., None], np.take_along_axis(features, np.maximum(near, 0)[..., None], 1), 0.0)
    np.testing.assert_allclose(rows, expect, atol=2e-4, rtol=1e-4, err_msg=where)
    assert (near >= 0).any(), where


def test_local_geo_every_n_steps_gathers_from_the_last_pass(env, rng):
    """localgeo_every=3: the encoder on steps 0 and 3 (the every-step result there); on the steps between each
    keypoint's nearest partial point, in the object frame, takes the row of the nearest point of the last pass's
    cloud (a scipy KD-tree on the pass's points mapped into the object frame of that step) after the object moved;
    a forgotten env has zeros until the next pass."""
    spec = CameraSpec.from_fov(24, 24, 40.0, 0.05, 1.5)
    views = env_views(env, rng)
    for bad, match in ((0, "localgeo_every=0"), (2.0, "localgeo_every=2.0")):
        with pytest.raises(ValueError, match=match) as e:
            CameraDexRep.from_env(env, [spec, spec], views, max_points=160, localgeo="partial", localgeo_every=bad)
        one_line(e)
    with pytest.raises(ValueError, match="needs localgeo='partial'") as e:
        CameraDexRep.from_env(env, [spec, spec], views, max_points=160, localgeo="cached", localgeo_every=2)
    one_line(e)
    cd = CameraDexRep.from_env(env, [spec, spec], views, max_points=160, localgeo="partial", localgeo_every=3)
    encoder, sc, n = env.localgeo.encoder, env.scene, cd.extractor.num_keypoints
    body_q = sc.body_q  # torch (E, bodies, 7): p, q (x, y, z, w)
    saved = body_q.clone()
    where = f"seed {SEED}"

    def object_frame(points, pose):  # (E, P, 3) world -> each env's object frame, pose (E, 7)
        rot = Rotation.from_quat(pose[:, 3:])
        return np.stack([rot[e].inv().apply(points[e] - pose[e, :3]) for e in range(len(points))])

    def every_step_rows():
        return cd.recompute_local_geo(encoder).numpy().copy()

    try:
        # the object among the fingers (the spawn is above the palm, out of most keypoints' sigma_max), cameras on it
        cd.compute_env()
        body_q[:, sc.object_body, :3] = torch.from_numpy(cd.keypoints.numpy().mean(1))
        cd = CameraDexRep.from_env(env, [spec, spec], env_views(env, rng), max_points=160, localgeo="partial",
                                   localgeo_every=3)  # fmt: skip
        for step in range(5):
            if step:  # the object moves: ~1 cm and ~10 degrees
                pose = body_q[:, sc.object_body].numpy().astype(np.float64)
                turn = Rotation.from_rotvec(rng.normal(0.0, 0.1, (env.num_envs, 3)))
                pose[:, 3:] = (turn * Rotation.from_quat(pose[:, 3:])).as_quat()
                pose[:, :3] += rng.normal(0.0, 0.006, (env.num_envs, 3))
                body_q[:, sc.object_body] = torch.from_numpy(pose).float()
            if step == 2:
                cd.forget(torch.tensor([False, True]))
            rows = cd.compute_env()["localgeo"].numpy().copy()
            pose = body_q[:, sc.object_body].numpy().astype(np.float64)
            counts, pts = cd.cameras.counts.numpy(), cd.cameras.points.numpy().astype(np.float64)
            near = cd.nearest_index.numpy()
            if step % 3 == 0:
                np.testing.assert_allclose(rows, every_step_rows(), atol=1e-6, err_msg=f"{where}, step {step}")
                pass_counts, pass_points = counts.copy(), object_frame(pts, pose)
                pass_rows = cd.encode_partial(encoder).numpy()
                continue
            here = object_frame(pts, pose)
            expect = np.zeros((env.num_envs, n, pass_rows.shape[-1]), np.float32)
            for e in range(env.num_envs):
                if step == 2 and e == 1:
                    assert (near[e] >= 0).any(), where  # zeros although it has partial points near its keypoints
                    continue
                tree = cKDTree(pass_points[e, : pass_counts[e]])
                for j in np.flatnonzero(near[e] >= 0):
                    expect[e, j] = pass_rows[e, tree.query(here[e, near[e, j]])[1]]
            np.testing.assert_allclose(rows.reshape(expect.shape), expect, atol=1e-5, err_msg=f"{where}, step {step}")
            assert (near >= 0).sum() >= n // 2 and not np.allclose(rows, every_step_rows()), f"{where}, step {step}"
    finally:
        body_q.copy_(saved)

"""The Warp DexRep kernels (CPU device) against the numpy/scipy reference in dexrep_warp.reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp
from conftest import BODY_NAMES, DEVICE, SEED, object_clouds, random_scene, to_wp
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import dexrep_warp as dw
from dexrep_warp import features as features_module
from dexrep_warp import reference as ref

NUM_ENVS = 64
PAPER = dw.DexRepConfig.paper("reorient")
AUTHORS = dw.DexRepConfig.authors(surface_layout="interleaved", normalize_distance=False)
HASHGRID = dataclasses.replace(PAPER, nearest_search="hashgrid")
CHUNKS = dataclasses.replace(PAPER, nearest_search="chunks")
SEARCHES = ("scan", "chunks", "chunks_block", "hashgrid")
WORLD_SEARCHES = ("scan", "hashgrid")  # the chunked searches need rigid clouds


@pytest.fixture(params=[1, 32], ids=["serial", "block32"])
def block_threads(request, monkeypatch):
    """Threads per block of the "chunks_block" search on Warp's CPU device: 1 (Warp's default there) or a real
    32-thread block run as cooperative fibers (``wp.config.enable_cpu_blocks``), as on a GPU."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", request.param > 1)
    return request.param


def poison(ex: dw.DexRepExtractor):
    """Fill every output with garbage so that a value the kernels fail to write is caught."""
    for arr in (ex.surface, ex.occupancy, ex.local_geo):
        if arr is not None:
            arr.fill_(float("nan"))
    ex.nearest_index.fill_(-7)
    ex.keypoints.fill_(wp.vec3(float("nan")))


def env_cloud(clouds: dw.ObjectClouds, k: int):
    s, c = clouds.starts_host[k], clouds.counts_host[k]
    return clouds.points.numpy()[s : s + c].astype(np.float64), clouds.normals.numpy()[s : s + c].astype(np.float64)


def check_against_reference(ex, clouds, obj, ids, bodies, features=None, context="", keypoint_atol=2e-6):
    """Compare every output of ``ex`` (after compute) with the reference, env by env. ``keypoint_atol`` bounds the
    error of the world keypoints, which float32 holds only to ~1e-7 of their distance from the origin."""
    cfg = ex.config
    msg = f"seed {SEED} {context}"
    surface, occ, near = ex.surface.numpy(), ex.occupancy.numpy(), ex.nearest_index.numpy()
    kps = ex.keypoints.numpy()
    assert np.isfinite(surface).all() and np.isfinite(occ).all(), msg
    assert (near >= -1).all(), f"unwritten nearest_index: {msg}"
    kp_body, kp_off = ex.keypoint_body.numpy(), ex.keypoint_offset.numpy().astype(np.float64)
    anchor_off = np.array(ex.hand.anchor.offset)
    scale = 1.0 / cfg.sigma_max if cfg.normalize_distance else 1.0
    n = ex.num_keypoints
    for e in range(ex.num_envs):
        pts, nrm = env_cloud(clouds, ids[e])
        r = ref.dexrep_env(pts, nrm, obj[e], bodies[e], kp_body, kp_off, ex.anchor_body, anchor_off, cfg)
        where = f"env {e} object {ids[e]} {msg}"
        np.testing.assert_allclose(kps[e], r["keypoints"], atol=keypoint_atol, err_msg=where)
        if cfg.surface_layout == "normals_first":
            normals, dist = surface[e, : 3 * n].reshape(n, 3), surface[e, 3 * n :]
        else:
            packed = surface[e].reshape(n, 4)
            normals, dist = packed[:, 1:], packed[:, 0]
        # Distances must be exact (up to float32); the index may differ only on a tie or right at sigma_max.
        at_edge = np.abs(r["raw_distance"] - cfg.sigma_max) < ref.AMBIGUITY
        np.testing.assert_allclose(dist[~at_edge], r["distance"][~at_edge] * scale, atol=2e-6, err_msg=where)
        world_pts = ref.apply_pose(obj[e], pts)
        world_nrm = Rotation.from_quat(obj[e, 3:]).apply(nrm)
        for j in range(n):
            i = near[e, j]
            if at_edge[j]:
                continue
            if r["index"][j] < 0:
                assert i == -1 and np.all(normals[j] == 0), f"keypoint {j}: {where}"
                continue
            assert i >= 0, f"keypoint {j} found nothing within sigma_max: {where}"
            # a tie may pick another point, but at the same distance
            d_kernel = np.linalg.norm(world_pts[i] - r["keypoints"][j])
            assert abs(d_kernel - r["raw_distance"][j]) < 2e-6, f"keypoint {j} picked a farther point: {where}"
            np.testing.assert_allclose(normals[j], world_nrm[i], atol=2e-6, err_msg=f"keypoint {j}: {where}")
        lo, hi = r["occupancy_lower"], r["occupancy_upper"]
        bad = (occ[e] < lo) | (occ[e] > hi)
        assert not bad.any(), f"occupancy differs in voxels {np.flatnonzero(bad)[:10]}: {where}"
        assert set(np.unique(occ[e])) <= {0.0, 1.0}, where
    if features is not None:
        flat = features if features.ndim == 2 else None
        lg = ex.local_geo.numpy().reshape(ex.num_envs, n, -1)
        for e in range(ex.num_envs):
            for j in range(n):
                i = near[e, j]
                if i < 0:
                    expect = np.zeros(lg.shape[-1])
                elif flat is not None:
                    expect = flat[clouds.starts_host[ids[e]] + i]
                else:
                    expect = features[e, i]
                np.testing.assert_array_equal(lg[e, j], expect, err_msg=f"env {e} keypoint {j} {msg}")


@pytest.mark.parametrize(
    "cfg, grids, occupancy",
    [
        (PAPER, "per_object", "scatter"),
        (AUTHORS, "per_object", "scatter"),
        (CHUNKS, "per_object", "scatter"),
        (dataclasses.replace(PAPER, nearest_search="chunks_block"), "per_object", "block"),
        (dataclasses.replace(AUTHORS, nearest_search="chunks_block"), "per_object", "block"),
        (HASHGRID, "per_object", "scatter"),
        (HASHGRID, "grouped", "scatter"),
        (dataclasses.replace(AUTHORS, nearest_search="hashgrid"), "grouped", "scatter"),
    ],
    ids=[
        "paper",
        "authors",
        "paper-chunks",
        "paper-chunks-block-occupancy-block",
        "authors-chunks-block-occupancy-block",
        "paper-hashgrid",
        "paper-hashgrid-grouped",
        "authors-hashgrid-grouped",
    ],  # fmt: skip
)
def test_random_scenes_match_reference(rng, cfg, grids, occupancy):
    hand = dataclasses.replace(dw.SHADOW_HAND, config=cfg)
    clouds = object_clouds(rng, cfg, grids=grids)
    ex = dw.DexRepExtractor(hand, BODY_NAMES, clouds, NUM_ENVS, occupancy_kernel=occupancy)
    obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    features = rng.normal(size=(clouds.num_points, 64)).astype(np.float32)
    # two rounds on the same extractor: outputs must be fully rewritten each call
    for round_ in range(2):
        if round_:
            obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
        poison(ex)
        ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
        ex.gather_local_geo(wp.array(features, dtype=wp.float32, device=DEVICE))
        check_against_reference(ex, clouds, obj, ids, bodies, features, context=f"round {round_}")
    assert (ex.nearest_index.numpy() >= 0).any() and (ex.nearest_index.numpy() == -1).any(), "scene lacks a case"
    assert ex.occupancy.numpy().any(), "scene never occupies a voxel"


@pytest.mark.parametrize("cfg, occupancy", [(PAPER, "block"), (AUTHORS, "scatter")], ids=["paper", "authors"])
@pytest.mark.parametrize("offset", [50.0, 1000.0])
@pytest.mark.parametrize("search", SEARCHES)
def test_scenes_far_from_the_origin_match_the_reference(rng, search, offset, cfg, occupancy):
    """Hand and object 50 m and 1 km from the origin: distances, normals and occupancy as exact as near it. The
    keypoints reach the object frame as R^T (p - t) and the anchor frame likewise, not as R^T p - R^T t, whose two
    large terms cancel (50 m: ~2e-5 m off). The reference gets the float32 poses the kernels see; only the world
    keypoints themselves carry float32's rounding at that distance."""
    cfg = dataclasses.replace(cfg, nearest_search=search)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=cfg)
    clouds = object_clouds(rng, cfg, num_points=512)
    ex = dw.DexRepExtractor(hand, BODY_NAMES, clouds, 16, occupancy_kernel=occupancy)
    obj, ids, bodies = random_scene(rng, 16, clouds.num_clouds)
    shift = rng.normal(size=3)
    shift *= offset / np.linalg.norm(shift)
    obj[:, :3] += shift
    bodies[..., :3] += shift
    obj, bodies = (a.astype(np.float32).astype(np.float64) for a in (obj, bodies))
    poison(ex)
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    keypoint_atol = 2e-6 + float(np.spacing(np.float32(np.abs(bodies[..., :3]).max() + 0.1)))
    context = f"{search}, {offset} m away"
    check_against_reference(ex, clouds, obj, ids, bodies, context=context, keypoint_atol=keypoint_atol)
    assert (ex.nearest_index.numpy() >= 0).any() and ex.occupancy.numpy().any(), "scene lacks a case"


@pytest.mark.parametrize("scale", [1.01, 0.97])
@pytest.mark.parametrize("search", SEARCHES)
def test_unnormalised_quaternions_give_the_features_of_normalised_ones(rng, search, scale):
    """Simulators hand over quaternions slightly off unit length; used as they are, a quaternion 1 % long scales
    every rotated vector by 2 % (3.4 % distance error). The kernels normalise them: every object and body
    quaternion scaled by 1.01 or 0.97 gives the unit ones' features, with both occupancy kernels."""
    cfg = dataclasses.replace(PAPER, nearest_search=search)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=cfg)
    clouds = object_clouds(rng, cfg, num_points=512)
    obj, ids, bodies = random_scene(rng, 16, clouds.num_clouds)
    obj, bodies = (a.astype(np.float32).astype(np.float64) for a in (obj, bodies))
    scaled_obj, scaled_bodies = obj.copy(), bodies.copy()
    scaled_obj[:, 3:] *= scale
    scaled_bodies[..., 3:] *= scale
    for occupancy in ("scatter", "block"):
        ex = dw.DexRepExtractor(hand, BODY_NAMES, clouds, 16, occupancy_kernel=occupancy)
        outputs = []
        for o, b in ((obj, bodies), (scaled_obj, scaled_bodies)):
            poison(ex)
            ex.compute(to_wp(b, wp.transform), to_wp(o, wp.transform), to_wp(ids, wp.int32))
            outputs.append([a.numpy().copy() for a in (ex.surface, ex.nearest_index, ex.keypoints)])
        where = f"scale {scale}, {search}, {occupancy}, seed {SEED}"
        (surface, near, kps), (surface_s, near_s, kps_s) = outputs
        # q / |q| lands an ulp or two from the unit quaternion: keypoints (up to ~1 m out) move by ~1e-7 m
        np.testing.assert_allclose(surface_s, surface, atol=4e-6, err_msg=where)
        np.testing.assert_array_equal(near_s, near, err_msg=where)
        np.testing.assert_allclose(kps_s, kps, atol=4e-7, err_msg=where)
        # the occupancy (of the scaled poses, still in ex) against the reference of the unit ones: a point within
        # float32 rounding of a voxel face may fall either way
        check_against_reference(ex, clouds, obj, ids, bodies, context=where)


def test_torch_inputs_and_per_env_features(rng):
    clouds = object_clouds(rng, PAPER, num_points=256)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, NUM_ENVS)
    obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    tdev = wp.device_to_torch(DEVICE)
    t = lambda x: torch.tensor(x, dtype=torch.float32, device=tdev)  # noqa: E731
    poison(ex)
    ex.compute(t(bodies), t(obj), torch.tensor(ids, device=tdev))
    features = rng.normal(size=(NUM_ENVS, clouds.max_count + 3, 16)).astype(np.float32)
    ex.gather_local_geo(torch.tensor(features, device=tdev))
    check_against_reference(ex, clouds, obj, ids, bodies, features)


@pytest.mark.parametrize("layout", ["vec4", "odd_width", "strided", "misaligned"])
def test_local_geo_gather_in_every_layout(rng, layout, monkeypatch):
    """The gather moves four channels per thread (vec4 views) when the feature rows allow it -- width a multiple
    of 4, contiguous, 16-byte aligned -- and one otherwise; every layout gives the reference's rows."""
    clouds = object_clouds(rng, PAPER, num_points=128)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, NUM_ENVS)
    obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    tdev = wp.device_to_torch(DEVICE)
    width = 6 if layout == "odd_width" else 16
    table = torch.randn(clouds.num_points, 2 * width + 1, device=tdev)
    if layout == "strided":  # every other column
        features = table[:, : 2 * width : 2]
    elif layout == "misaligned":  # contiguous, but starting one float into the buffer
        features = table.reshape(-1)[1 : 1 + clouds.num_points * width].view(clouds.num_points, width)
    else:
        features = table[:, :width].contiguous()
    assert features.is_contiguous() == (layout != "strided")
    assert (features.data_ptr() % 16 == 0) == (layout != "misaligned")
    views = []
    monkeypatch.setattr(
        features_module, "_vec4_view", lambda a, view=features_module._vec4_view: views.append(a) or view(a)
    )
    poison(ex)
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    ex.gather_local_geo(features)
    feature_views = [v for v in views if v.ptr != ex.local_geo.ptr]  # f_l's own view is made once, at allocation
    assert len(feature_views) == (1 if layout == "vec4" else 0), "the gather took the other path"
    check_against_reference(ex, clouds, obj, ids, bodies, features.cpu().numpy(), context=layout)


def test_auto_search_and_occupancy_kernel_take_the_fastest_measured(rng):
    """The default search is the fastest measured for the clouds given (the scan with its measured thread count;
    an explicit scan_splits still wins), and the default occupancy kernel the fastest for each definition."""
    assert PAPER.nearest_search == "auto"
    clouds = object_clouds(rng, PAPER, num_points=64)
    world = dw.WorldClouds(NUM_ENVS, 64, None, device=DEVICE)
    rigid = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, NUM_ENVS)
    per_step = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, world, NUM_ENVS)
    assert (rigid.nearest_search, rigid.occupancy_kernel) == ("chunks_block", "block")
    assert (per_step.nearest_search, per_step._candidate_d2.shape[2]) == (
        "scan",
        features_module.DEFAULT_SPLITS["scan"],
    )
    scan = dataclasses.replace(dw.SHADOW_HAND, config=dataclasses.replace(PAPER, nearest_search="scan"))
    assert dw.DexRepExtractor(scan, BODY_NAMES, clouds, NUM_ENVS, scan_splits=3)._candidate_d2.shape[2] == 3
    authors = dataclasses.replace(dw.SHADOW_HAND, config=AUTHORS)
    assert dw.DexRepExtractor(authors, BODY_NAMES, clouds, NUM_ENVS).occupancy_kernel == "scatter"


@pytest.mark.parametrize("search", WORLD_SEARCHES)
def test_world_clouds_rebuilt_per_step(rng, search):
    """Per-env world-frame clouds with different valid counts give the reference's answer too (the scan
    needs no hash grid, so its clouds are built without one)."""
    cfg = dataclasses.replace(PAPER, nearest_search=search)
    clouds = object_clouds(rng, cfg, num_points=512)
    obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    cell = cfg.hash_cell_size if search == "hashgrid" else None
    world = dw.WorldClouds(NUM_ENVS, clouds.max_count, cell, device=DEVICE)
    assert (world.grid is None) == (search == "scan")
    ex = dw.DexRepExtractor(dataclasses.replace(dw.SHADOW_HAND, config=cfg), BODY_NAMES, world, NUM_ENVS)
    for step in range(2):  # the second update must replace the first cloud entirely
        if step:
            obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
        pts = np.full((NUM_ENVS, clouds.max_count, 3), 1e3)  # padding far away, and never a candidate
        nrm = np.zeros((NUM_ENVS, clouds.max_count, 3))
        counts = np.zeros(NUM_ENVS, dtype=np.int32)
        per_env_pts, per_env_nrm = [], []
        for e in range(NUM_ENVS):
            p, n = env_cloud(clouds, ids[e])
            p_w = ref.apply_pose(obj[e], p)
            n_w = Rotation.from_quat(obj[e, 3:]).apply(n)
            pts[e, : len(p)], nrm[e, : len(p)], counts[e] = p_w, n_w, len(p)
            per_env_pts.append(p_w)
            per_env_nrm.append(n_w)
        world.update(to_wp(pts, wp.vec3), to_wp(nrm, wp.vec3), to_wp(counts, wp.int32))
        poison(ex)
        ex.compute(to_wp(bodies, wp.transform))
        # the reference sees the world cloud with an identity pose
        world_set = dw.ObjectClouds(per_env_pts, per_env_nrm, PAPER.hash_cell_size, device=DEVICE)
        identity = np.tile([0, 0, 0, 0, 0, 0, 1.0], (NUM_ENVS, 1))
        check_against_reference(ex, world_set, identity, np.arange(NUM_ENVS), bodies, context=f"step {step}")


@pytest.mark.parametrize("occupancy", ["scatter", "block"])
@pytest.mark.parametrize("search", WORLD_SEARCHES)
def test_world_clouds_bad_counts_after_the_first_update_are_clamped(rng, search, occupancy):
    """Counts are checked on the first update() only; later ones are clamped to [0, max_points] on the device: a
    count above max_points reads neither the next env's points nor (last env) past the buffer, and a negative one
    reads as an empty cloud -- the same features as the clamped counts."""
    E, P = 4, 64
    cfg = dataclasses.replace(PAPER, nearest_search=search)
    cell = cfg.hash_cell_size if search == "hashgrid" else None
    hand = _single_body_hand(cfg, rng.uniform(-0.02, 0.02, (8, 3)))
    pts = rng.uniform(-0.03, 0.03, (E, P, 3))  # every env's cloud around the hand ...
    pts[0] += [10.0, 0.0, 0.0]  # ... but env 0's, 10 m away: only env 1's points (next in the buffer) are near it
    nrm = rng.normal(size=(E, P, 3))
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    body_q = to_wp(np.tile([0, 0, 0, 0, 0, 0, 1.0], (E, 1, 1)), wp.transform)
    outputs = []
    for counts in ([[P] * E, [2 * P, -3, 40, P + 5]], [[P, 0, 40, P]]):
        world = dw.WorldClouds(E, P, cell, device=DEVICE)
        ex = dw.DexRepExtractor(hand, ["probe"], world, E, occupancy_kernel=occupancy)
        for c in counts:  # the first update is checked (and valid), the later one is not
            world.update(to_wp(pts, wp.vec3), to_wp(nrm, wp.vec3), to_wp(np.array(c), wp.int32))
            poison(ex)
            ex.compute(body_q)
        outputs.append(
            [a.numpy() for a in (ex.surface, ex.nearest_index, ex.occupancy, ex.keypoints, world.slot_count)]
        )
    near = outputs[0][1]
    assert (near[:2] == -1).all() and (near[2:] >= 0).any(), f"env 0 or 1 found a point: {near} (seed {SEED})"
    assert not outputs[0][2][:2].any(), f"env 0 or 1 occupies a voxel (seed {SEED})"
    for got, want in zip(*outputs):
        np.testing.assert_array_equal(got, want, err_msg=f"seed {SEED}")
    np.testing.assert_array_equal(outputs[0][-1], [P, 0, 40, P])


def test_nothing_within_sigma_max(rng):
    clouds = object_clouds(rng, PAPER, num_points=128)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, 4)
    obj, ids, bodies = random_scene(rng, 4, clouds.num_clouds)
    bodies[..., :3] += np.array([1.0, 0.0, 0.0])  # the whole hand 1 m away from every object
    poison(ex)
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    ex.gather_local_geo(wp.ones((clouds.num_points, 8), dtype=wp.float32, device=DEVICE))
    n = ex.num_keypoints
    surface = ex.surface.numpy()
    np.testing.assert_array_equal(surface[:, 3 * n :], 1.0)  # sigma_max, scaled
    np.testing.assert_array_equal(surface[:, : 3 * n], 0.0)  # no normal
    np.testing.assert_array_equal(ex.nearest_index.numpy(), -1)
    np.testing.assert_array_equal(ex.local_geo.numpy(), 0.0)
    np.testing.assert_array_equal(ex.occupancy.numpy(), 0.0)


def _single_body_hand(cfg, keypoints):
    return dw.HandSpec("probe", tuple(dw.Keypoint("probe", tuple(k)) for k in keypoints), dw.Keypoint("probe"), cfg)


@pytest.mark.parametrize("occupancy", features_module.OCCUPANCY_KERNELS)
@pytest.mark.parametrize("search", SEARCHES)
def test_one_point_cloud_exact_distances(search, occupancy):
    cfg = dw.DexRepConfig(sigma_max=0.1, voxel_size=0.01, normalize_distance=False, nearest_search=search)
    point = np.array([[0.013, -0.017, 0.034]])
    clouds = dw.ObjectClouds([point], [np.array([[0.0, 0.0, 2.0]])], cfg.hash_cell_size, device=DEVICE)
    # keypoints at distances 0 (on the point), 0.05, just inside and just outside sigma_max
    offsets = point + np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.0999, 0], [0, 0, -0.1001]])
    ex = dw.DexRepExtractor(_single_body_hand(cfg, offsets), ["probe"], clouds, 1, occupancy_kernel=occupancy)
    identity = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    ex.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    dist = ex.surface.numpy()[0, 12:]
    np.testing.assert_allclose(dist, [0.0, 0.05, 0.0999, 0.1], atol=1e-6)
    np.testing.assert_array_equal(ex.nearest_index.numpy()[0], [0, 0, 0, -1])
    np.testing.assert_allclose(ex.surface.numpy()[0, :3], [0, 0, 1])  # normal was normalised
    occ = ex.occupancy.numpy()[0].reshape(10, 10, 10)
    assert occ.sum() == 1 and occ[6, 3, 8] == 1  # floor(p / l_v + 5) = floor(6.3, 3.3, 8.4)


def keypoints_at_float32_distances(rng, point, sigma_max):
    """Keypoints displaced from ``point`` along each axis, both ways, whose float32 distance to it is exactly
    sigma_max, one float32 step less and one more, with the expected (distance, found). ``point`` is redrawn (in
    place) until the float32 rounding of q + sigma_max (or q - sigma_max) falls short of it for one of the exact ones:
    the case where clipping a query cube to the point's bounds before padding it empties the cube."""
    f = np.float32
    s = f(sigma_max)
    steps = {"exact": s, "inside": np.nextafter(s, f(0)), "outside": np.nextafter(s, f(1))}
    while True:
        point[:] = rng.uniform(-0.05, 0.05, 3).astype(f)
        kps, expect, clipped = [], [], False
        for axis in range(3):
            for sign in (1.0, -1.0):
                for name, t in steps.items():
                    # the float32 q whose difference to the point rounds to t, near point - sign * t
                    near = f(point[axis] - f(sign) * t)
                    candidates, lo, hi = [near], near, near
                    for _ in range(4):
                        lo, hi = np.nextafter(lo, f(-1)), np.nextafter(hi, f(1))
                        candidates += [lo, hi]
                    q = [c for c in candidates if f(f(sign) * f(point[axis] - c)) == t]
                    if not q:
                        break
                    kp = point.astype(f).copy()
                    kp[axis] = q[0]
                    kps.append(kp)
                    expect.append((float(t) if name != "outside" else float(s), name != "outside"))
                    if name == "exact":
                        clipped |= bool(f(q[0] + f(sign) * s) * sign < point[axis] * sign)
        if len(kps) == 18 and clipped:
            return np.array(kps, dtype=np.float64), expect


@pytest.mark.parametrize("search", SEARCHES)
def test_every_search_finds_a_point_at_exactly_sigma_max(rng, search):
    """A keypoint exactly sigma_max (in float32) from the cloud's only point finds it, as does one a float32 step
    closer; one a step farther finds nothing -- the same answer from every search, on either side along each axis.
    The hash-grid search clipped its query cube to the cloud's bounds before padding it, and the rounding of
    q + sigma_max then left the point outside the cube."""
    cfg = dw.DexRepConfig(sigma_max=0.1, voxel_size=0.01, normalize_distance=False, nearest_search=search)
    point = np.zeros(3, dtype=np.float32)
    kps, expect = keypoints_at_float32_distances(rng, point, cfg.sigma_max)
    clouds = dw.ObjectClouds([point[None].astype(np.float64)], [np.ones((1, 3))], cfg.hash_cell_size, device=DEVICE)
    ex = dw.DexRepExtractor(_single_body_hand(cfg, kps), ["probe"], clouds, 1)
    identity = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    poison(ex)
    ex.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    n = len(kps)
    where = f"search {search}, point {point.tolist()}, seed {SEED}"
    found = np.array([e[1] for e in expect])
    np.testing.assert_array_equal(ex.nearest_index.numpy()[0], np.where(found, 0, -1), err_msg=where)
    np.testing.assert_allclose(ex.surface.numpy()[0, 3 * n :], [e[0] for e in expect], rtol=1e-7, err_msg=where)


@pytest.mark.parametrize("occupancy", features_module.OCCUPANCY_KERNELS)
@pytest.mark.parametrize("search", SEARCHES)
def test_points_and_keypoints_on_cell_and_voxel_faces(search, occupancy):
    """Dyadic sizes make every coordinate exact in float32, so faces are hit exactly."""
    lv = 2.0**-6  # 0.015625 m voxels, also the hash-grid cell
    cfg = dw.DexRepConfig(sigma_max=0.125, voxel_size=lv, normalize_distance=False, nearest_search=search)
    ticks = np.arange(-6, 7) * lv  # includes both outer faces at +-5 l_v and one voxel beyond
    grid = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), -1).reshape(-1, 3)
    normals = np.tile([1.0, 0.0, 0.0], (len(grid), 1))
    clouds = dw.ObjectClouds([grid], [normals], cfg.hash_cell_size, device=DEVICE)
    # keypoints on cell faces/corners (distance 0 to a point) and halfway between points (distance lv/2)
    kps = np.array([[0, 0, 0], [lv, -2 * lv, 3 * lv], [0.5 * lv, 0, 0], [0.5 * lv, 0.5 * lv, 0.5 * lv]])
    ex = dw.DexRepExtractor(_single_body_hand(cfg, kps), ["probe"], clouds, 1, occupancy_kernel=occupancy)
    identity = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    ex.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    n = len(kps)
    np.testing.assert_allclose(ex.surface.numpy()[0, 3 * n :], [0, 0, 0.5 * lv, 0.5 * np.sqrt(3) * lv], atol=1e-7)
    # Half-open voxels: a point on a face belongs to the upper voxel; points on the upper outer face
    # (+5 l_v) and beyond are outside, the lower outer face (-5 l_v) is inside. So ticks -5..4 occupy.
    occ = ex.occupancy.numpy()[0].reshape(10, 10, 10)
    np.testing.assert_array_equal(occ, 1.0)
    # a cloud only on the lower outer face x = -5 l_v fills the i = 0 slab; only on the upper face, nothing
    for face, slab in ((-5 * lv, 0), (5 * lv, None)):
        pts = grid[grid[:, 0] == face]
        one = dw.ObjectClouds([pts], [normals[: len(pts)]], cfg.hash_cell_size, device=DEVICE)
        ex_face = dw.DexRepExtractor(_single_body_hand(cfg, kps), ["probe"], one, 1, occupancy_kernel=occupancy)
        ex_face.compute(
            to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32)
        )
        expect = np.zeros((10, 10, 10))
        if slab is not None:
            expect[slab] = 1.0
        np.testing.assert_array_equal(ex_face.occupancy.numpy()[0].reshape(10, 10, 10), expect, err_msg=f"face {face}")
    # the authors' centre test misses all of them: corners are sqrt(3)/2 l_v from the centre
    authors = dataclasses.replace(cfg, occupancy_mode="near_center")
    ex2 = dw.DexRepExtractor(_single_body_hand(authors, kps), ["probe"], clouds, 1, occupancy_kernel=occupancy)
    ex2.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    np.testing.assert_array_equal(ex2.occupancy.numpy(), 0.0)
    # ... while a point on the centre of a face shared by two voxels is exactly l_v / 2 from both centres:
    # both are marked (voxel (4, 2, 7) and (5, 2, 7): x = 0 is the face between i = 4 and 5)
    face_centre = np.array([[0.0, (2.5 - 5) * lv, (7.5 - 5) * lv]])
    one = dw.ObjectClouds([face_centre], [normals[:1]], cfg.hash_cell_size, device=DEVICE)
    ex3 = dw.DexRepExtractor(_single_body_hand(authors, kps), ["probe"], one, 1, occupancy_kernel=occupancy)
    ex3.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    expect = np.zeros((10, 10, 10))
    expect[4, 2, 7] = expect[5, 2, 7] = 1.0
    np.testing.assert_array_equal(ex3.occupancy.numpy()[0].reshape(10, 10, 10), expect)


@pytest.mark.parametrize("axis", ["identity", "x", "y", "z"])
def test_identity_and_half_turn_rotations(rng, axis):
    clouds = object_clouds(rng, PAPER, num_points=512, with_single_point=False)
    obj, ids, bodies = random_scene(rng, 16, clouds.num_clouds, reach=0.08)
    quat = [0, 0, 0, 1.0] if axis == "identity" else Rotation.from_euler(axis, np.pi).as_quat()
    obj[:, 3:] = quat
    bodies[..., 3:] = quat  # anchor and links share the rotation: occupancy sees the object turned
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, 16)
    poison(ex)
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    check_against_reference(ex, clouds, obj, ids, bodies, context=axis)


def test_two_hands_share_one_cloud_set(rng):
    """Handover: each hand has its own extractor and features over the same object clouds."""
    clouds = object_clouds(rng, PAPER, num_points=256)
    names = [f"right/{b}" for b in BODY_NAMES] + [f"left/{b.split(':')[-1]}" for b in BODY_NAMES]
    right_links = {k.link: f"right/robot0:{k.link}" for k in dw.SHADOW_HAND.keypoints}

    def rename(spec, table):
        kps = tuple(dataclasses.replace(k, link=table[k.link]) for k in spec.keypoints)
        return dataclasses.replace(
            spec, keypoints=kps, anchor=dataclasses.replace(spec.anchor, link=table[spec.anchor.link])
        )

    left = rename(dw.SHADOW_HAND, {k.link: f"left/{k.link}" for k in dw.SHADOW_HAND.keypoints})
    right = rename(dw.SHADOW_HAND, right_links)
    obj, ids, bodies = random_scene(rng, 8, clouds.num_clouds)
    _, _, bodies2 = random_scene(rng, 8, clouds.num_clouds)
    both = np.concatenate([bodies, bodies2], axis=1)
    ex_r = dw.DexRepExtractor(right, names, clouds, 8)
    ex_l = dw.DexRepExtractor(left, names, clouds, 8)
    for ex in (ex_r, ex_l):
        poison(ex)
        ex.compute(to_wp(both, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    # each hand against the reference computed from its own bodies (indices shift by len(BODY_NAMES))
    n_b = len(BODY_NAMES)
    assert (ex_l.keypoint_body.numpy() >= n_b).all() and (ex_r.keypoint_body.numpy() < n_b).all()
    check_against_reference(ex_r, clouds, obj, ids, both, context="right hand")
    check_against_reference(ex_l, clouds, obj, ids, both, context="left hand")
    assert not np.array_equal(ex_r.surface.numpy(), ex_l.surface.numpy())


def test_repeatable(rng):
    clouds = object_clouds(rng, PAPER, num_points=256)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, NUM_ENVS)
    obj, ids, bodies = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    args = (to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    ex.compute(*args)
    first = (ex.surface.numpy().copy(), ex.occupancy.numpy().copy(), ex.nearest_index.numpy().copy())
    poison(ex)
    ex.compute(*args)
    for a, b in zip(first, (ex.surface.numpy(), ex.occupancy.numpy(), ex.nearest_index.numpy())):
        np.testing.assert_array_equal(a, b)


def doubled_cloud_scene(rng):
    """Clouds with every point twice (exact ties between equidistant points; the chunking may put the copies in
    different chunks), a random scene on them, its compute() arguments and the plain one-thread scan's answer."""
    clouds = object_clouds(rng, PAPER, num_points=256)
    slices = [slice(s, s + c) for s, c in zip(clouds.starts_host, clouds.counts_host)]
    pts, nrm = clouds.points.numpy(), clouds.normals.numpy()
    twice = lambda a: [np.repeat(a[k], 2, axis=0) for k in slices]  # noqa: E731
    doubled = dw.ObjectClouds(twice(pts), twice(nrm), None, device=DEVICE)
    scene = random_scene(rng, NUM_ENVS, clouds.num_clouds)
    obj, ids, bodies = scene
    args = (to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    base = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, doubled, NUM_ENVS, scan_splits=1)
    base.compute(*args)
    return doubled, scene, args, base


@pytest.mark.parametrize("search", ["scan", "chunks"])
@pytest.mark.parametrize("splits", [1, 3, 64])
def test_scan_splits_give_the_same_answer(rng, search, splits):
    """The scan's and the chunked search's results do not depend on how many threads share a keypoint (3
    divides neither the cloud sizes nor the chunk counts; 64 leaves some splits empty); exact ties between
    equidistant points resolve to the smallest index in every split layout, as the plain one-thread scan does."""
    doubled, scene, args, base = doubled_cloud_scene(rng)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=dataclasses.replace(PAPER, nearest_search=search))
    ex = dw.DexRepExtractor(hand, BODY_NAMES, doubled, NUM_ENVS, scan_splits=splits)
    poison(ex)
    ex.compute(*args)
    near = ex.nearest_index.numpy()
    np.testing.assert_array_equal(near, base.nearest_index.numpy())
    np.testing.assert_array_equal(ex.surface.numpy(), base.surface.numpy())
    assert (near[near >= 0] % 2 == 0).all(), "a tie picked the second copy of a point"
    check_against_reference(ex, doubled, *scene, context=f"{search}, {splits} splits")


def test_chunks_block_matches_the_one_thread_scan_on_ties(rng, block_threads):
    """The block search (serial, and with a real 32-thread block whose threads share each chunk) against the
    one-thread scan on clouds with every point twice, at random poses: the same indices and bytes, the first
    copy always winning, and the reference agrees. The block occupancy kernel (serial, or 256 threads sharing
    one grid) against the scatter one, too."""
    doubled, scene, args, base = doubled_cloud_scene(rng)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=dataclasses.replace(PAPER, nearest_search="chunks_block"))
    ex = dw.DexRepExtractor(hand, BODY_NAMES, doubled, NUM_ENVS, occupancy_kernel="block")
    poison(ex)
    ex.compute(*args)
    near = ex.nearest_index.numpy()
    np.testing.assert_array_equal(near, base.nearest_index.numpy())
    np.testing.assert_array_equal(ex.surface.numpy(), base.surface.numpy())
    np.testing.assert_array_equal(ex.keypoints.numpy(), base.keypoints.numpy())
    np.testing.assert_array_equal(ex.occupancy.numpy(), base.occupancy.numpy())  # the block occupancy kernel
    assert (near[near >= 0] % 2 == 0).all(), "a tie picked the second copy of a point"
    assert (near >= 0).any() and (near == -1).any(), "scene lacks a case"
    check_against_reference(ex, doubled, *scene, context=f"chunks_block, {block_threads} threads")


@pytest.mark.parametrize(
    "search, splits, cpu_blocks",
    [("scan", 1, False), ("scan", 3, False), ("chunks", 1, False), ("chunks", 3, False),
     ("chunks_block", None, False), ("chunks_block", None, True)],
)  # fmt: skip
def test_ties_across_the_cloud_pick_the_smallest_index(rng, monkeypatch, search, splits, cpu_blocks):
    """Keypoints on the mirror plane of a mirror-symmetric cloud are exactly as far from a point as from its
    mirror image. The images come second in the cloud but lie on the low-x side, which the chunked searches
    keep in their first chunks and so may scan first: the smallest index must still win (for the block search
    also with a real 32-thread block, where the tie is settled across threads)."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", cpu_blocks)
    half = np.column_stack([rng.uniform(0.01, 0.05, 128), rng.uniform(-0.02, 0.02, (128, 2))])
    cloud = np.concatenate([half, half * [-1.0, 1.0, 1.0]])
    cfg = dw.DexRepConfig(sigma_max=0.1, voxel_size=0.01, normalize_distance=False, nearest_search=search)
    clouds = dw.ObjectClouds([cloud], [np.tile([0.0, 0.0, 1.0], (256, 1))], None, device=DEVICE)
    kps = np.column_stack([np.zeros(16), rng.uniform(-0.03, 0.03, (16, 2))])
    ex = dw.DexRepExtractor(_single_body_hand(cfg, kps), ["probe"], clouds, 1, scan_splits=splits)
    identity = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    ex.compute(to_wp(identity[None], wp.transform), to_wp(identity, wp.transform), to_wp(np.zeros(1), wp.int32))
    near = ex.nearest_index.numpy()[0]
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731  (what the kernels see)
    expect = cKDTree(f32(half)).query(f32(kps))[1]
    assert (near < 128).all(), f"a tie picked the mirror image: {near}"
    np.testing.assert_array_equal(near, expect)


def test_chunks_tile_each_cloud_with_boxes_that_hold_them(rng):
    """ObjectClouds' chunks: a permutation of each cloud, in runs of 32 points (all full but one), each inside
    its bounding box; the boxes are compact (far smaller than the cloud)."""
    clouds = object_clouds(rng, PAPER, num_points=700)
    pts, local = clouds.chunk_points.numpy(), clouds.chunk_point_local.numpy()
    begin, end = clouds.chunk_begin.numpy(), clouds.chunk_end.numpy()
    lower, upper = clouds.chunk_lower.numpy(), clouds.chunk_upper.numpy()
    first, count = clouds.slot_chunk_start.numpy(), clouds.slot_chunk_count.numpy()
    original = clouds.points.numpy()
    for k, (s, c) in enumerate(zip(clouds.starts_host, clouds.counts_host)):
        np.testing.assert_array_equal(np.sort(local[s : s + c]), np.arange(c), err_msg=f"cloud {k}")
        np.testing.assert_array_equal(pts[s : s + c], original[s + local[s : s + c]], err_msg=f"cloud {k}")
        chunks = range(first[k], first[k] + count[k])
        assert begin[first[k]] == s and end[first[k] + count[k] - 1] == s + c
        sizes = np.array([end[m] - begin[m] for m in chunks])
        assert count[k] == -(-c // 32) and sizes.max() <= 32 and (sizes < 32).sum() <= 1, (k, sizes)
        for m in chunks:
            inside = pts[begin[m] : end[m]]
            assert (inside >= lower[m]).all() and (inside <= upper[m]).all(), f"cloud {k} chunk {m}"
        if c >= 256:
            extent = original[s : s + c].max(0) - original[s : s + c].min(0)
            mean_box = np.mean([np.prod(upper[m] - lower[m]) for m in chunks])
            assert mean_box < np.prod(extent) / 8, f"cloud {k}: chunk boxes are not compact"


def test_sample_surface_points_lie_on_the_mesh():
    import trimesh

    half = np.array([0.03, 0.05, 0.02])
    mesh = trimesh.creation.box(extents=2 * half)
    pts, nrm = dw.sample_surface(mesh, 2048, seed=3)
    assert pts.shape == (2048, 3) and nrm.shape == (2048, 3)
    # on a box surface: inside the box and on one of its faces
    scaled = np.abs(pts) / half
    assert scaled.max() < 1 + 1e-12 and np.abs(scaled.max(axis=1) - 1).max() < 1e-12
    # area-weighted: the share of points on the two largest faces matches their share of the area
    on_z = np.abs(scaled[:, 2] - 1) < 1e-12
    area_z = 2 * 4 * half[0] * half[1] / mesh.area
    assert abs(on_z.mean() - area_z) < 0.05
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    again, _ = dw.sample_surface(mesh, 2048, seed=3)
    np.testing.assert_array_equal(pts, again)

"""Bad input gets a one-line ValueError that names the argument."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp
from conftest import BODY_NAMES, DEVICE, object_clouds, random_scene, to_wp

import dexrep_warp as dw

CFG = dw.SHADOW_HAND.config


@pytest.fixture
def setup(rng):
    clouds = object_clouds(rng, CFG, num_points=64)
    obj, ids, bodies = random_scene(rng, 4, clouds.num_clouds)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, 4)
    return ex, clouds, obj, ids, bodies


def one_line(excinfo):
    text = str(excinfo.value)
    assert "\n" not in text, text
    return text


def test_unknown_link():
    clouds = dw.ObjectClouds([np.zeros((1, 3))], [np.ones((1, 3))], 0.01, device=DEVICE)
    with pytest.raises(ValueError, match="'ffdistal' is not a body") as e:
        dw.DexRepExtractor(dw.SHADOW_HAND, [b for b in BODY_NAMES if "ffdistal" not in b], clouds, 2)
    one_line(e)
    with pytest.raises(ValueError, match="matches several bodies"):
        dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES + ["other/ffdistal"], clouds, 2)


def test_unknown_hand_and_bad_config():
    with pytest.raises(ValueError, match="unknown hand 'allegro_v9'"):
        dw.get_hand("allegro_v9")
    with pytest.raises(ValueError, match="sigma_max"):
        dw.DexRepConfig(sigma_max=-0.1)
    with pytest.raises(ValueError, match="occupancy_mode"):
        dw.DexRepConfig(occupancy_mode="dense")
    with pytest.raises(ValueError, match="unknown task"):
        dw.DexRepConfig.paper("juggle")
    with pytest.raises(ValueError, match="nearest_search='kdtree'"):
        dw.DexRepConfig(nearest_search="kdtree")


def test_hashgrid_search_needs_clouds_with_a_grid():
    clouds = dw.ObjectClouds([np.zeros((1, 3))], [np.ones((1, 3))], None, device=DEVICE)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=dataclasses.replace(CFG, nearest_search="hashgrid"))
    with pytest.raises(ValueError, match="needs clouds built with a cell_size") as e:
        dw.DexRepExtractor(hand, BODY_NAMES, clouds, 2)
    one_line(e)
    with pytest.raises(ValueError, match="scan_splits must be a positive int"):
        dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, 2, scan_splits=0)
    with pytest.raises(ValueError, match="occupancy_kernel='tiles'; use one of \\('auto', 'scatter', 'block'\\)") as e:
        dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, clouds, 2, occupancy_kernel="tiles")
    one_line(e)


@pytest.mark.parametrize("search", ["chunks", "chunks_block"])
def test_chunks_search_needs_rigid_clouds(search):
    world = dw.WorldClouds(2, 16, None, device=DEVICE)
    hand = dataclasses.replace(dw.SHADOW_HAND, config=dataclasses.replace(CFG, nearest_search=search))
    match = f"nearest_search='{search}' needs ObjectClouds.*use nearest_search='scan'"
    with pytest.raises(ValueError, match=match) as e:
        dw.DexRepExtractor(hand, BODY_NAMES, world, 2)
    one_line(e)


@pytest.mark.parametrize(
    "points, normals, match",
    [
        ([], [], "points is empty"),
        ([np.zeros((0, 3))], [np.zeros((0, 3))], "need \\(P, 3\\) with P >= 1"),
        ([np.zeros((4, 2))], [np.zeros((4, 2))], "need \\(P, 3\\)"),
        ([np.zeros((4, 3))], [np.ones((3, 3))], "normals have shape"),
        ([np.full((4, 3), np.nan)], [np.ones((4, 3))], "non-finite"),
        ([np.zeros((4, 3))], [np.zeros((4, 3))], "zero-length normals"),
    ],
)
def test_bad_clouds(points, normals, match):
    with pytest.raises(ValueError, match=match) as e:
        dw.ObjectClouds(points, normals, 0.01, device=DEVICE)
    one_line(e)


def test_wrong_shapes_and_dtypes(setup):
    ex, clouds, obj, ids, bodies = setup
    good = (to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    cases = [
        ((to_wp(bodies[:, :-1], wp.transform), good[1], good[2]), "body_q: need a wp.array of transform"),
        ((good[0], to_wp(obj[:3], wp.transform), good[2]), "object_pose"),
        ((good[0], good[1], wp.array(ids.astype(np.float32), dtype=wp.float32, device=DEVICE)), "object_id"),
        ((torch.tensor(bodies, dtype=torch.float64), good[1], good[2]), "body_q: need a torch.float32 tensor"),
        ((bodies, good[1], good[2]), "body_q: need a wp.array or torch.Tensor, got ndarray"),
        ((good[0], None, None), "ObjectClouds need object_pose"),
    ]
    for args, match in cases:
        with pytest.raises(ValueError, match=match) as e:
            ex.compute(*args)
        one_line(e)


def test_non_finite_pose_and_bad_ids_are_caught_on_first_call(setup):
    ex, clouds, obj, ids, bodies = setup
    bad = bodies.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="body_q has non-finite poses"):
        ex.compute(to_wp(bad, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    bad_obj = obj.copy()
    bad_obj[0, 6] = np.inf
    with pytest.raises(ValueError, match="object_pose has non-finite"):
        ex.compute(to_wp(bodies, wp.transform), to_wp(bad_obj, wp.transform), to_wp(ids, wp.int32))
    with pytest.raises(ValueError, match=r"object_id must lie in \[0, "):
        ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids + 100, wp.int32))


def test_nan_after_first_call_yields_empty_features_not_nan(setup):
    """Later calls do not sync to check values; a NaN pose then reads as 'nothing near', never NaN."""
    ex, clouds, obj, ids, bodies = setup
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    bodies = bodies.copy()
    bodies[:] = np.nan
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    n = ex.num_keypoints
    assert np.isfinite(ex.surface.numpy()).all() and np.isfinite(ex.occupancy.numpy()).all()
    np.testing.assert_array_equal(ex.surface.numpy()[:, 3 * n :], 1.0)
    np.testing.assert_array_equal(ex.nearest_index.numpy(), -1)
    np.testing.assert_array_equal(ex.occupancy.numpy(), 0.0)


def test_zero_quaternions_are_caught_on_first_call_and_read_as_nothing_near_after(setup):
    """A zero quaternion is no rotation (normalising it gives NaN): like a non-finite pose, it raises on the first
    call and reads as 'nothing near' (never NaN features) after."""
    ex, clouds, obj, ids, bodies = setup
    args = lambda b, o: (to_wp(b, wp.transform), to_wp(o, wp.transform), to_wp(ids, wp.int32))  # noqa: E731
    zero_body, zero_obj = bodies.copy(), obj.copy()
    zero_body[0, :, 3:] = 0.0  # every body of env 0
    zero_obj[1, 3:] = 0.0  # env 1's object
    with pytest.raises(ValueError, match="body_q has zero-length quaternions") as e:
        ex.compute(*args(zero_body, obj))
    one_line(e)
    with pytest.raises(ValueError, match="object_pose has zero-length quaternions") as e:
        ex.compute(*args(bodies, zero_obj))
    one_line(e)
    ex.compute(*args(bodies, obj))
    good = [a.numpy().copy() for a in (ex.surface, ex.nearest_index, ex.occupancy)]
    ex.compute(*args(zero_body, zero_obj))
    surface, near, occ = (a.numpy() for a in (ex.surface, ex.nearest_index, ex.occupancy))
    n = ex.num_keypoints
    assert np.isfinite(surface).all() and np.isfinite(occ).all()
    np.testing.assert_array_equal(surface[:2, 3 * n :], 1.0)
    np.testing.assert_array_equal(surface[:2, : 3 * n], 0.0)
    np.testing.assert_array_equal(near[:2], -1)
    np.testing.assert_array_equal(occ[:2], 0.0)
    for got, want in zip((surface, near, occ), good):  # the other envs are untouched
        np.testing.assert_array_equal(got[2:], want[2:])


def test_bad_local_geo_features(setup):
    ex, clouds, obj, ids, bodies = setup
    with pytest.raises(ValueError, match="call compute\\(\\) first"):
        ex.gather_local_geo(wp.zeros((clouds.num_points, 64), dtype=wp.float32, device=DEVICE))
    ex.compute(to_wp(bodies, wp.transform), to_wp(obj, wp.transform), to_wp(ids, wp.int32))
    for feats, match in [
        (wp.zeros((clouds.num_points + 1, 64), dtype=wp.float32, device=DEVICE), "one row per cloud point"),
        (wp.zeros((4, clouds.max_count - 1, 64), dtype=wp.float32, device=DEVICE), "per-env features need shape"),
        (
            torch.zeros((clouds.num_points, 64), dtype=torch.float16, device=wp.device_to_torch(DEVICE)),
            "need a torch.float32 tensor",
        ),
        (wp.zeros(10, dtype=wp.float32, device=DEVICE), "need \\(points, D\\) or \\(E, P, D\\)"),
    ]:
        with pytest.raises(ValueError, match=match) as e:
            ex.gather_local_geo(feats)
        one_line(e)


def test_world_clouds_reject_object_poses(rng):
    world = dw.WorldClouds(4, 32, 0.01, device=DEVICE)
    ex = dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, world, 4)
    _, _, bodies = random_scene(rng, 4, 1)
    with pytest.raises(ValueError, match="pass no object_pose"):
        ex.compute(to_wp(bodies, wp.transform), to_wp(np.zeros((4, 7)), wp.transform), to_wp(np.zeros(4), wp.int32))
    with pytest.raises(ValueError, match="WorldClouds.update points"):
        world.update(wp.zeros((4, 31), dtype=wp.vec3, device=DEVICE), wp.zeros((4, 32), dtype=wp.vec3, device=DEVICE))
    with pytest.raises(ValueError, match="WorldClouds holds 4 envs"):
        dw.DexRepExtractor(dw.SHADOW_HAND, BODY_NAMES, world, 5)


def test_occupancy_mode_accepts_the_names_the_docs_use():
    """The README calls the definitions "paper" and "authors": both are aliases, stored as the canonical name so
    that equality and the code downstream see one name."""
    paper = dw.DexRepConfig(occupancy_mode="paper")
    assert paper.occupancy_mode == "any_point" and paper == dw.DexRepConfig(occupancy_mode="any_point")
    authors = dataclasses.replace(CFG, occupancy_mode="authors")
    assert authors.occupancy_mode == "near_center" and authors == dataclasses.replace(CFG, occupancy_mode="near_center")
    assert dw.DexRepConfig(occupancy_mode="authors") == dw.DexRepConfig.authors()
    assert hash(paper) == hash(dw.DexRepConfig())
    with pytest.raises(ValueError, match="occupancy_mode='dense'; use one of .*'paper'") as e:
        dw.DexRepConfig(occupancy_mode="dense")
    one_line(e)


@pytest.mark.parametrize("bad", [33, -1])
def test_world_clouds_counts_out_of_range_are_caught_on_first_update(bad):
    """A count above max_points would read the next env's points (the last env's, past the buffer); a negative
    one would read as an empty cloud."""
    world = dw.WorldClouds(4, 32, None, device=DEVICE)
    points = wp.zeros((4, 32), dtype=wp.vec3, device=DEVICE)
    counts = np.array([32, bad, 0, 5], dtype=np.int32)
    with pytest.raises(
        ValueError, match=rf"WorldClouds.update counts must lie in \[0, 32\].*got \[{min(bad, 0)}, "
    ) as e:
        world.update(points, points, to_wp(counts, wp.int32))
    one_line(e)

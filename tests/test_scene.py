"""A scene of several mounted hands, a table and one object (Warp's CPU device)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import dexrep_warp as dw
from dexrep_warp.tasks.scene import HandMountCfg, HandObjectScene, SceneCfg, TableCfg

YAW_PI = (0.0, 0.0, math.sin(math.pi / 2), math.cos(math.pi / 2))


@pytest.fixture(scope="module")
def two_hands():
    cfg = SceneCfg(
        hands=(HandMountCfg(prefix="throw"), HandMountCfg(prefix="catch", pos=(2.0, 0.5, 0.0), rot=YAW_PI)),
        table=TableCfg(top=0.05, center=(1.0, 1.0), half_extents=(0.3, 0.3, 0.02)),
        redraw_objects=False,
    )
    return HandObjectScene(cfg, 2, ["009_gelatin_box", "013_apple"], device="cpu", verbose=False)


def test_two_prefixed_hands_have_their_own_slices_and_poses(two_hands):
    sc = two_hands
    throw, catch = sc.hands
    assert (throw.name, catch.name) == ("throw", "catch")
    assert throw.bodies.stop == catch.bodies.start and catch.bodies.stop == sc.object_body  # the object is last
    assert throw.body_names == catch.body_names  # the same model twice
    assert throw.actuators == slice(0, 20) and catch.actuators == slice(20, 40) and sc.num_actuators == 40
    assert sc.hand_dofs == 48 and sc.object_q_start == sc.hand_coords
    # every body of the catching hand is the throwing hand's body turned by pi about z and moved by (2, 0.5, 0)
    q = sc.body_q[0]
    a, b = q[throw.bodies, :3].numpy(), q[catch.bodies, :3].numpy()
    expected = np.stack([2.0 - a[:, 0], 0.5 - a[:, 1], a[:, 2]], axis=1)
    np.testing.assert_allclose(b, expected, atol=1e-5)
    # the object spawns above the first hand's palm
    palm = q[throw.palm, :3].numpy()
    np.testing.assert_allclose(q[sc.object_body, :3].numpy(), palm + np.array(sc.cfg.spawn_offset), atol=1e-5)


def test_each_hands_extractor_reads_its_own_links(two_hands):
    sc = two_hands
    clouds = dw.ObjectClouds([np.zeros((1, 3))], [np.array([[0.0, 0.0, 1.0]])], 0.01, device="cpu")
    obj = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]).expand(2, 7).contiguous()
    keypoints = {}
    for hand in sc.hands:
        ex = dw.DexRepExtractor(hand.cfg.dexrep, hand.world_body_names(sc.bodies_per_world), clouds, 2)
        ex.compute(sc.body_q, obj, torch.zeros(2, dtype=torch.int32))
        keypoints[hand.name] = ex.keypoints.numpy()
        links = hand.body_indices([k.link for k in hand.cfg.dexrep.keypoints[5:]], "test")  # link origins
        np.testing.assert_allclose(keypoints[hand.name][:, 5:], sc.body_q[:, links, :3].numpy(), atol=1e-6)
    assert np.abs(keypoints["throw"] - keypoints["catch"]).max() > 0.5  # two hands, not one read twice


def test_the_table_is_a_static_box_and_bad_mounts_are_clear_errors(two_hands):
    import newton

    m = two_hands.model
    boxes = (m.shape_type.numpy() == int(newton.GeoType.BOX)) & (m.shape_body.numpy() == -1)
    assert boxes.sum() == 2  # one per world
    with pytest.raises(ValueError, match="distinct, non-empty prefixes"):
        HandObjectScene(SceneCfg(hands=(HandMountCfg(), HandMountCfg())), 2, ["013_apple"], device="cpu")
    with pytest.raises(ValueError, match="its asset has a floor, so it turns about z only"):
        HandObjectScene(SceneCfg(hands=(HandMountCfg(rot=(1.0, 0.0, 0.0, 0.0)),)), 2, ["013_apple"], device="cpu")
    with pytest.raises(ValueError, match="unknown hand 'robotiq'"):
        HandObjectScene(SceneCfg(hands=(HandMountCfg(hand="robotiq"),)), 2, ["013_apple"], device="cpu")


def test_the_object_rests_on_the_other_hand_and_on_the_table(two_hands):
    """Collision groups keep the hands apart from each other but not from the object: dropped above the catching
    hand's palm (world 0) or above the table (world 1), the object comes to rest there instead of falling through."""
    sc = two_hands
    catch = sc.hands[1]
    q = sc.joint_q.clone()
    q[:, : sc.hand_coords] = sc.default_joint_q[: sc.hand_coords]
    start = torch.tensor([[*(sc.body_q[0, catch.palm, :3] + torch.tensor([0.0, 0.1, 0.08])).tolist()],
                          [1.0, 1.0, sc.cfg.table.top + 0.06]])  # fmt: skip
    q[:, sc.object_q_start : sc.object_q_start + 3] = start
    q[:, sc.object_q_start + 3 : sc.object_q_start + 7] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    sc.joint_q.copy_(q)
    sc.joint_qd.zero_()
    sc.joint_target_q.copy_(q)
    sc.reset_worlds(torch.ones(2, dtype=torch.bool))
    for _ in range(60):
        sc.simulate()
    z = sc.body_q[:, sc.object_body, 2]
    assert start[0, 2] - 0.12 < z[0] < start[0, 2], float(z[0])  # on the palm (catching hand's palm faces up too)
    assert sc.cfg.table.top < z[1] < start[1, 2], float(z[1])  # on the table


def test_a_mounts_drive_sets_its_actuators_gains():
    """--set env.scene.hands.N.drive.<field> reaches the model: the mount's drive replaces the hand record's."""
    import dataclasses

    from dexrep_warp.tasks.scene import mount

    stiff = mount("shadow")
    stiff = dataclasses.replace(
        stiff, drive=dataclasses.replace(stiff.drive, finger_stiffness=20.0, wrist_stiffness=7.0)
    )
    sc = HandObjectScene(SceneCfg(hands=(stiff,)), 1, ["013_apple"], device="cpu", verbose=False)
    kp = sc.solver.mjw_model.actuator_gainprm.numpy().reshape(-1, sc.num_actuators, 10)[0, :, 0]
    wrist = np.array(["WRJ" in j for j in sc.actuator_joints])
    assert np.allclose(kp[wrist], 7.0) and np.allclose(kp[~wrist], 20.0), kp

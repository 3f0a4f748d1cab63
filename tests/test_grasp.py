"""The grasp env on Warp's CPU device (2 worlds) and its pure parts: the reward terms against hand-computed values, the
object at rest after a reset, fingertip distances and penetration against numpy, success and falls, the joint order
against MuJoCo's model, the arm servos, fewer fingers, and the demo replay (resampling, tendons, squeeze, raise,
recording, the test split refused)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
import trimesh
import warp as wp
from helpers import hold, place_object
from scipy.spatial.transform import Rotation

from dexrep_warp.assets import manifest as mf
from dexrep_warp.dapg import load_demo_pairs
from dexrep_warp.demos import myodm
from dexrep_warp.demos.replay import (
    ReplayCfg,
    ReplayResult,
    demo_actions,
    lead_targets,
    noisy_copy,
    raise_targets,
    replay_demos,
    replay_steps,
    replay_targets,
    resample,
    settle_targets,
    squeeze_offsets,
    squeeze_targets,
)
from dexrep_warp.demos.retarget import ARM, JOINTS, AdroitRetargeter, adroit_xml, project_to_tendons, tendon_limits
from dexrep_warp.tasks import get_task, mdp
from dexrep_warp.tasks.grasp import FINGER_BODIES, FINGERS, PREGRASP, kept_fingers

E = 2
OBJECTS = ("apple", "mug")  # grasp train objects
PAPER = dict(approach_scale=0.1, lift_height=0.02, lift_bonus=1.0, penetration_scale=0.01, penetration_unit=1000.0,
             penetration_floor=-100.0, penetration_gate=-30.0, near_radius=0.1, near_bonus=10.0, close_radius=0.05,
             close_bonus=20.0, target_scale=0.5)  # fmt: skip


def make_env(num_envs=E, objects=OBJECTS, **fields):
    spec = get_task("grasp")
    cfg = spec.env_cfg()
    cfg.device, cfg.num_envs, cfg.objects = "cpu", num_envs, tuple(objects)
    for k, v in fields.items():
        setattr(cfg, k, v)
    return spec.env(cfg, verbose=False)


@pytest.fixture(scope="module")
def env():
    return make_env()


def random_case(rng, n=256):
    t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    target = rng.uniform(-0.2, 0.2, (n, 3)) + [0, 0, 0.3]
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    to_target = rng.choice([0.03, 0.07, 0.2], n) + rng.uniform(-0.015, 0.015, n)  # inside, between, outside the radii
    obj = target + direction * to_target[:, None]
    return dict(
        tip_distance=t(rng.uniform(0.0, 0.1, (n, 5))),
        palm_pos=t(obj + rng.normal(size=(n, 3)) * 0.05),
        object_pos=t(obj),
        target_pos=t(target),
        lift=t(rng.uniform(-0.01, 0.05, n)),
        # no contact, shallow (term above the gate), deep (below the gate) and past the floor
        penetration=t(rng.choice([0.0, 0.001, 0.006, 0.009, 0.02], n) * rng.uniform(0.8, 1.0, n)),
    )


def test_paper_reward_terms_by_hand(rng):
    case = random_case(rng)
    r = mdp.grasp_reward(kind="paper", **case, **PAPER)
    c = {k: v.numpy() for k, v in case.items()}
    approach = 0.1 * (1.0 / (10.0 * c["tip_distance"].sum(1) + 0.25) - 1.0)
    lift = (c["lift"] > 0.02).astype(float)
    pen = np.maximum(0.01 * (1.0 - np.exp(1000.0 * c["penetration"])), -100.0)
    d = np.linalg.norm(c["object_pos"] - c["target_pos"], axis=1)
    target = np.where(d < 0.05, 20.0, np.where(d < 0.1, 10.0, 0.0)) * (pen > -30.0)
    for name, want in (("approach", approach), ("lift", lift), ("penetration", pen), ("target", target)):
        np.testing.assert_allclose(r["terms"][name].numpy(), want, rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(r["reward"].numpy(), approach + lift + pen + target, rtol=1e-9, atol=1e-12)
    # every branch was exercised: both bonuses, the gate closed on a near object, the floor
    assert {0.0, 10.0, 20.0} <= set(target.tolist()) and ((d < 0.1) & (pen <= -30.0)).any() and (pen == -100.0).any()
    # hand-computed points: fingertips on the surface give the approach term its maximum 0.1 (1 / 0.25 - 1) = 0.3
    one = {k: v[:1] for k, v in case.items()} | {"tip_distance": torch.zeros(1, 5, dtype=torch.float64),
                                                  "penetration": torch.zeros(1, dtype=torch.float64)}  # fmt: skip
    assert mdp.grasp_reward(kind="paper", **one, **PAPER)["terms"]["approach"].item() == pytest.approx(0.3)
    one["penetration"] = torch.tensor([0.001], dtype=torch.float64)  # 1 mm: 0.01 (1 - e)
    assert mdp.grasp_reward(kind="paper", **one, **PAPER)["terms"]["penetration"].item() == pytest.approx(
        0.01 * (1 - np.e)
    )


def test_dapg_reward_has_the_right_sign_and_gates(rng):
    case = random_case(rng)
    r = mdp.grasp_reward(kind="dapg", **case, **(PAPER | {"lift_height": 0.04}))
    c = {k: v.numpy() for k, v in case.items()}
    palm_obj = np.linalg.norm(c["palm_pos"] - c["object_pos"], axis=1)
    palm_t = np.linalg.norm(c["palm_pos"] - c["target_pos"], axis=1)
    d = np.linalg.norm(c["object_pos"] - c["target_pos"], axis=1)
    lifted = c["lift"] > 0.04
    want = -0.1 * palm_obj + lifted * (1.0 - 0.5 * (palm_t + d)) + 10.0 * (d < 0.1) + 20.0 * (d < 0.05)
    np.testing.assert_allclose(r["reward"].numpy(), want, rtol=1e-9, atol=1e-12)
    assert lifted.any() and (~lifted).any()
    # the palm nearer the object scores higher (gymnasium-robotics' relocate adds +0.1 |palm - object| instead)
    near = case | {"palm_pos": case["object_pos"] + 0.01}
    far = case | {"palm_pos": case["object_pos"] + 0.2}
    args = PAPER | {"lift_height": 0.04}
    unlifted = case["lift"] <= 0.04
    assert (mdp.grasp_reward(kind="dapg", **near, **args)["reward"] > mdp.grasp_reward(kind="dapg", **far, **args)[
        "reward"])[unlifted].all()  # fmt: skip
    with pytest.raises(ValueError, match="kind='relocate'"):
        mdp.grasp_reward(kind="relocate", **case, **PAPER)


def test_penetration_term_edges():
    depth = torch.tensor([0.0, 1e-4, 1e-3, 5e-3, 1e-2, 1.0, 1e3])
    pen = mdp.grasp_penetration(depth, scale=0.01, unit=1000.0, floor=-100.0)
    assert pen[0] == 0.0 and torch.isfinite(pen).all() and pen[-1] == -100.0 and pen[-2] == -100.0
    assert (pen[1:] <= pen[:-1]).all() and pen[3] > -30.0 > pen[4]  # 5 mm passes the target gate, 10 mm does not


def test_layout_start_and_the_object_at_rest(env):
    sc, cfg = env.scene, env.cfg
    env.reset()
    obs = env.get_observations()
    n = 22  # the Adroit's DexRep keypoints
    assert {k: v.shape[1] for k, v in obs.items()} == {"prop": 105, "dexrep": 4 * n + 1000, "localgeo": 64 * n}
    assert env.num_actions == 30 and sorted(env.joint_names) == sorted(JOINTS) == sorted(PREGRASP)
    assert env.max_episode_length == 200 and sc.cfg.control_dt == 0.01 and sc.sim_dt == pytest.approx(0.002)
    # the hand at the pre-grasp pose, which keeps the model's distal tendon couplings
    pregrasp = np.array([PREGRASP[j] for j in env.joint_names])
    np.testing.assert_allclose(sc.joint_q[:, : sc.hand_coords].numpy(), np.tile(pregrasp, (E, 1)), atol=1e-6)
    demo_order = np.array([PREGRASP[j] for j in JOINTS])
    A, lo, hi, _, _ = tendon_limits()
    assert ((demo_order @ A.T >= lo) & (demo_order @ A.T <= hi)).all()
    # the object in the spawn box, its lowest collision vertex `spawn_clearance` above the table
    start = sc.body_q[:, sc.object_body, :3].clone()
    assert ((start[:, 0] >= -0.05) & (start[:, 0] <= 0.05) & (start[:, 1] >= -0.05) & (start[:, 1] <= 0.0)).all()
    np.testing.assert_allclose(lowest_point(env), cfg.scene.table.top + cfg.spawn_clearance, atol=1e-5)
    rot = sc.body_q[:, sc.object_body, 3:7].clone()
    for _ in range(20):
        _, _, done, _ = env.step(hold(env))
        assert not done.any()
    # it settles by the clearance, without sliding, tipping or being pushed by the hand
    moved = sc.body_q[:, sc.object_body, :3] - start
    assert (moved[:, :2].norm(dim=1) < 0.002).all() and ((moved[:, 2] < 0) & (moved[:, 2] > -0.004)).all(), moved
    turn = Rotation.from_quat(sc.body_q[:, sc.object_body, 3:7].numpy()) * Rotation.from_quat(rot.numpy()).inv()
    assert (turn.magnitude() < 0.03).all()
    assert abs(lowest_point(env) - cfg.scene.table.top).max() < 1e-3
    # the hand clear of the table: every hand body above it, no hand contact with the table or the object (MuJoCo's
    # contacts of the last step)
    assert (sc.body_q[:, sc.hands[0].bodies, 2] > cfg.scene.table.top + 0.03).all()
    assert (env._penetration()[0] == 0).all() and (env._penetration()[1] == 0).all()


def lowest_point(env) -> np.ndarray:
    """(E,) the lowest world z of each env's object collision vertices (numpy, from the Newton model)."""
    sc, model = env.scene, env.scene.model
    out = []
    for e in range(env.num_envs):
        pose = sc.body_q[e, sc.object_body].numpy().astype(np.float64)
        # the env's current object: the shapes of a world built with it
        donor = int(np.flatnonzero(sc.object_of_env == int(sc.object_id[e]))[0])
        body = donor * sc.bodies_per_world + sc.object_body
        z = []
        for i in np.flatnonzero(model.shape_body.numpy() == body):
            if not model.shape_flags.numpy()[i] & 2 or model.shape_source[i] is None:
                continue
            x = model.shape_transform.numpy()[i]
            v = Rotation.from_quat(x[3:]).apply(
                np.asarray(model.shape_source[i].vertices) * model.shape_scale.numpy()[i]
            )
            z.append((Rotation.from_quat(pose[3:]).apply(v + x[:3]) + pose[:3])[:, 2].min())
        out.append(min(z))
    return np.array(out)


def test_fingertip_distance_and_penetration_against_numpy(env, rng):
    sc = env.scene
    env.reset()
    env.step(torch.tensor(rng.uniform(-0.2, 0.2, (E, 30)), dtype=torch.float32) + hold(env))
    dist = env._tip_distance().numpy()
    keypoints = wp.to_torch(env._tips.keypoints).numpy().reshape(E, -1, 3)
    points = wp.to_torch(env.clouds.points).numpy()
    for e in range(E):
        k = int(sc.object_id[e])
        s, c = int(env.clouds.starts_host[k]), int(env.clouds.counts_host[k])
        pose = sc.body_q[e, sc.object_body].numpy().astype(np.float64)
        world = Rotation.from_quat(pose[3:]).apply(points[s : s + c]) + pose[:3]
        want = np.linalg.norm(keypoints[e][:, None] - world[None], axis=-1).min(1)
        np.testing.assert_allclose(dist[e], want, atol=2e-5)
    assert dist.shape == (E, 5)
    # the object pushed into the first finger's tip: the deepest hand-object contact, read from MuJoCo's contacts
    tip = keypoints[:, 0]
    place_object(env, torch.tensor(tip, dtype=torch.float32))
    env.step(hold(env))
    table, obj = (p.numpy() for p in env._penetration())
    data = sc.solver.mjw_data
    n = int(data.nacon.numpy()[0])
    geom, world, depth = data.contact.geom.numpy()[:n], data.contact.worldid.numpy()[:n], -data.contact.dist.numpy()[:n]
    role = env._geom_role.numpy()[geom]
    for e in range(E):
        for got, other in ((table, 3), (obj, 2)):
            pair = (world == e) & (role == 1).any(1) & (role == other).any(1)
            assert got[e] == pytest.approx(max(0.0, depth[pair].max()) if pair.any() else 0.0, abs=1e-7)
    assert (obj > 0).any(), obj
    env.reset()


def test_success_lift_and_fall(env):
    sc = env.scene
    env.reset()
    start = env._start.clone()
    place_object(env, start + torch.tensor([0.0, 0.0, 0.30]))  # at the target (it falls 0.5 mm in the step)
    _, reward, done, extras = env.step(hold(env))
    assert env.last_episode["success_rate"].tolist() == [1.0, 1.0] and env.last_episode["lift_rate"].tolist() == [1, 1]
    assert extras["log"]["reward/target"].item() == 20.0 and not done.any()
    np.testing.assert_allclose(env.last_episode["final_lift"].numpy(), 0.30, atol=2e-3)
    place_object(env, start + torch.tensor([[0.0, 0.0, 0.24], [0.0, 0.0, 0.36]]))  # 6 cm short, 6 cm over
    env.step(hold(env))
    assert env.last_episode["success_rate"].tolist() == [0.0, 0.0]
    assert env.success(start + torch.tensor([0.0, 0.0, 0.26]), torch.full((E,), 0.26)).all()
    place_object(env, torch.tensor([[0.7, 0.0, -0.2], [0.0, 0.0, 0.05]]))  # env 0 off the table, below it
    _, _, done, _ = env.step(hold(env))
    assert done.tolist() == [True, False] and env.last_episode["fall_rate"].tolist() == [1.0, 0.0]
    assert sc.body_q[0, sc.object_body, 2] > -0.01  # env 0 was reset onto the table
    env.reset()


def test_joint_order_matches_the_mujoco_model(env, rng):
    """The env's hand coordinates by name (the demos' JOINTS order mapped) give MuJoCo's forward kinematics of
    adroit_relocate.xml, body by body, and the env's action scaling is demo_actions' in that order."""
    sc = env.scene
    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    d = mujoco.MjData(m)
    joints = [m.joint(n).id for n in JOINTS]
    q = rng.uniform(m.jnt_range[joints, 0], m.jnt_range[joints, 1], size=(E, 30))
    perm = [JOINTS.index(n) for n in env.joint_names]
    mask = torch.ones(E, dtype=torch.bool)
    env._place(
        mask, torch.tensor(q[:, perm], dtype=torch.float32), env._start.clone(), torch.tensor([[0, 0, 0, 1.0]] * E)
    )
    sc.reset_worlds(mask)
    for e in range(E):
        d.qpos[[m.jnt_qposadr[j] for j in joints]] = q[e]
        mujoco.mj_kinematics(m, d)
        for i, name in enumerate(sc.hands[0].body_names):
            np.testing.assert_allclose(sc.body_q[e, i, :3].numpy(), d.xpos[m.body(name).id], atol=2e-6, err_msg=name)
    # demo_actions clips to [-1, 1]: a few joints' ranges reach past their actuators' control ranges
    actions = env._actions_of(torch.tensor(q[:, perm], dtype=torch.float32)).numpy()
    np.testing.assert_allclose(np.clip(actions, -1, 1), demo_actions(q)[:, perm], atol=1e-5)
    env.reset()


def test_arm_servos_follow_their_targets(env):
    sc = env.scene
    env.reset()
    mj = sc.solver.mj_model
    arm = slice(0, 6)  # the first six actuators: ARTx .. ARRz, position servos on the joint targets
    np.testing.assert_allclose(mj.actuator_gainprm[arm, 0], 2000.0)
    np.testing.assert_allclose(mj.actuator_biasprm[arm, :3], [[0.0, -2000.0, -200.0]] * 6)
    assert (sc.actuated_coords[arm] == np.arange(6)).all()
    target = sc.joint_target_q[:, : sc.hand_coords].clone()
    target[:, 2] += 0.05  # ARTz up 5 cm
    target[:, 3] += 0.1  # ARRx
    for _ in range(60):
        env.step(env._actions_of(target))
    np.testing.assert_allclose(sc.joint_q[:, :6].numpy(), target[:, :6].numpy(), atol=2e-3)
    env.reset()


@pytest.mark.parametrize("fingers", [4, 3, 2])
def test_fewer_fingers(fingers, rng):
    env = make_env(num_envs=1, objects=("apple",), fingers=fingers)
    sc = env.scene
    kept = kept_fingers(fingers)
    removed = [b for f in FINGERS if f not in kept for b in FINGER_BODIES[f]]
    # no MuJoCo geom on a removed finger (no contacts, nothing drawn); the kept fingers keep theirs
    shapes = sc.solver.mjc_geom_to_newton_shape.numpy()[0]
    bodies = {sc.hands[0].body_names[b] for b in sc.model.shape_body.numpy()[shapes[shapes >= 0]] if 0 <= b < 25}
    assert not bodies & set(removed) and {f"{f}distal" for f in kept} <= bodies
    assert env.cfg.scene.hands[0].removed_bodies == tuple(removed)
    # DexRep without their keypoints (the anchor, on mfproximal, stays: its link still moves)
    n = env.dexrep["adroit"].hand.num_keypoints
    full = [k.link for k in sc.hands[0].cfg.dexrep.keypoints]
    assert n == sum(1 for link in full if link not in removed) < 22
    assert env.get_observations()["dexrep"].shape[1] == 4 * n + 1000 and env._num_tips == len(kept)
    # their actuators held at the pre-grasp targets whatever the actions; the others follow them
    actions = torch.tensor(rng.uniform(-1, 1, (1, 30)), dtype=torch.float32)
    env.step(actions)
    names = [env.joint_names[c] for c in sc.actuated_coords]
    held = np.array([n.startswith(tuple(f.upper() + "J" for f in FINGERS if f not in kept)) for n in names])
    targets = sc.joint_target_q[0, sc.actuated_index].numpy()
    want = sc.actuator_lower + 0.5 * (actions[0] + 1) * (sc.actuator_upper - sc.actuator_lower)
    np.testing.assert_allclose(targets[~held], want.numpy()[~held], atol=1e-6)
    np.testing.assert_allclose(targets[held], [PREGRASP[n] for n in np.array(names)[held]], atol=1e-4)
    assert held.sum() == sum(5 if f in ("lf", "th") else 4 for f in FINGERS if f not in kept)


def test_finger_settings():
    assert kept_fingers(5) == FINGERS and kept_fingers(("ff", "th")) == kept_fingers(2) == ("th", "ff")
    for bad in (6, 1, ("th", "xx"), ("th", "th"), ()):
        with pytest.raises(ValueError, match="fingers="):
            kept_fingers(bad)


def test_resample_tendons_and_squeeze_ramp(rng):
    q = rng.uniform(-1, 1, (7, 30))
    out = resample(q, fps=50.0, control_dt=0.01)  # 0.12 s -> 12 steps, the last the last frame
    t = np.arange(1, 13) * 0.01
    want = np.stack([np.interp(t, np.arange(7) / 50.0, q[:, j]) for j in range(30)], 1)
    np.testing.assert_allclose(out, want, atol=1e-12)
    assert len(resample(q, fps=25.0, control_dt=0.01)) == 24  # half speed: twice the steps
    # the tendon projection lands inside the couplings and the ranges, and keeps a feasible pose
    A, lo, hi, lower, upper = tendon_limits()
    assert A.shape == (4, 30) and {JOINTS[j] for j in np.flatnonzero(A.any(0))} == {
        f"{f}J{i}" for f in ("FF", "MF", "RF", "LF") for i in (0, 1)}  # fmt: skip
    p = project_to_tendons(rng.uniform(lower, upper, (50, 30)))
    v = p @ A.T
    assert (v >= lo - 1e-9).all() and (v <= hi + 1e-9).all() and (p >= lower).all() and (p <= upper).all()
    np.testing.assert_allclose(project_to_tendons(p), p, atol=1e-12)
    # squeeze: the offsets ramp in over `lead` frames up to the last frame before the first held one, then stay
    held = np.zeros(7, dtype=bool)
    held[4:] = True
    offsets = rng.normal(size=30)
    ramp = np.array([0, 0, 0.5, 1, 1, 1, 1])  # last frame before lift-off: 3; from frame 3 - 2 on
    np.testing.assert_allclose(squeeze_targets(q, held, offsets, lead=2), q + ramp[:, None] * offsets[None])
    np.testing.assert_array_equal(squeeze_targets(q, np.zeros(7, dtype=bool), offsets, 2), q)  # never lifted


def test_squeeze_offsets_press_each_touching_fingertip_with_the_force(rng, monkeypatch):
    """Against a sphere of random size and pose touching one random fingertip: that finger's offset is J^T F n / kp
    (J by finite differences of the fingertip sphere's centre, n the inward normal, kp its servos' gains), the offset
    of a fingertip farther than `touch` is zero, and a demo that never lifts gets none."""
    rt = AdroitRetargeter(scale=1.0)
    lower, upper = tendon_limits()[3:]
    q = project_to_tendons(rng.uniform(lower, upper, (1, 30)))[0]
    tips = rt.keypoints(q)[list(myodm.TIP_INDEX)]
    k = int(rng.integers(5))
    radius, gap, force, touch = rng.uniform(0.02, 0.06), rng.uniform(0.0, 0.002), rng.uniform(1.0, 10.0), 0.003
    u = Rotation.random(random_state=int(rng.integers(2**31))).apply([1.0, 0.0, 0.0])  # object centre -> tip
    centre = tips[k] - (radius + rt.tip_radius[k] + gap) * u
    rot = Rotation.random(random_state=int(rng.integers(2**31)))
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    monkeypatch.setattr(myodm, "object_mesh", lambda name: myodm.ObjectMesh(name, sphere, np.zeros(3)))
    held = np.array([False, False, True])
    pose = np.r_[centre, rot.as_quat()[[3, 0, 1, 2]]]
    demo = {"object": "apple", "q": np.tile(q, (3, 1)), "held": held, "object_pose": np.tile(pose, (3, 1))}
    out = squeeze_offsets(demo, force, touch, rt)
    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    kp = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[a, 0]): m.actuator_gainprm[a, 0]
          for a in range(m.nu)}  # fmt: skip
    # the polygonal sphere's surface lies within 0.1 % of the radius of the exact sphere's
    gaps = np.linalg.norm(tips - centre, axis=1) - radius - rt.tip_radius
    for i, f in enumerate(myodm.FINGERS):
        cols = [j for j, n in enumerate(JOINTS) if n.startswith(f.upper() + "J")]
        if gaps[i] > touch + 1e-3 * radius:
            np.testing.assert_array_equal(out[cols], 0.0)
            continue
        if gaps[i] > touch - 1e-3 * radius and i != k:
            continue  # on the edge of `touch`
        jac = np.zeros((3, len(cols)))
        for c, j in enumerate(cols):
            dq = np.zeros(30)
            dq[j] = 1e-6
            jac[:, c] = (rt.keypoints(q + dq)[myodm.TIP_INDEX[i]] - rt.keypoints(q - dq)[myodm.TIP_INDEX[i]]) / 2e-6
        # inward: from a fingertip sphere's centre outside the object to its nearest surface point (for one inside:
        # from that point to the centre)
        local = rot.inv().apply(tips[i] - centre)
        nearest = trimesh.proximity.closest_point(sphere, local[None])[0][0]
        inside = bool(sphere.contains(local[None])[0])
        inward = rot.apply(nearest - local) / np.linalg.norm(nearest - local) * (-1.0 if inside else 1.0)
        want = jac.T @ (force * inward) / np.array([kp[JOINTS[j]] for j in cols])
        np.testing.assert_allclose(out[cols], want, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(out[:8], 0.0)  # the arm and the wrist
    assert np.abs(out[[j for j, n in enumerate(JOINTS) if n.startswith(myodm.FINGERS[k].upper() + "J")]]).max() > 0
    never = squeeze_offsets(demo | {"held": np.zeros(3, bool)}, force, touch, rt)
    np.testing.assert_array_equal(never, 0.0)
    with pytest.raises(ValueError, match="force"):
        squeeze_offsets(demo, -1.0, touch, rt)


def test_arm_lead_and_settle(rng):
    # lead: the chosen columns read `frames` later in the demo (interpolated, held at the last frame), others unchanged
    q = rng.uniform(-1, 1, (6, 30))
    led = lead_targets(q, 1.5, [0, 4])
    np.testing.assert_allclose(led[:, 0], [np.interp(min(t + 1.5, 5), np.arange(6), q[:, 0]) for t in range(6)])
    np.testing.assert_allclose(
        led[[0, 3, 4, 5], 4], [(q[1, 4] + q[2, 4]) / 2, (q[4, 4] + q[5, 4]) / 2, q[5, 4], q[5, 4]]
    )
    np.testing.assert_array_equal(np.delete(led, [0, 4], 1), np.delete(q, [0, 4], 1))
    np.testing.assert_array_equal(lead_targets(q, 0.0, [0, 4]), q)
    # settle: the step whose target is the last frame before lift-off (frame 3 of held[4:]) repeats `settle` times
    targets = rng.uniform(-1, 1, (12, 30))  # resample at 0.5 frames a step: step k plays frame (k + 1) / 2
    held = np.zeros(7, dtype=bool)
    held[4:] = True
    out = settle_targets(targets, held, 0.5, 3)
    assert out.shape == (15, 30)
    np.testing.assert_array_equal(out[:6], targets[:6])  # step 5 plays frame 3
    np.testing.assert_array_equal(out[6:9], np.repeat(targets[5:6], 3, 0))
    np.testing.assert_array_equal(out[9:], targets[6:])
    np.testing.assert_array_equal(settle_targets(targets, np.zeros(7, bool), 0.5, 3), targets)  # never lifted
    np.testing.assert_array_equal(settle_targets(targets, held, 0.5, 0), targets)


def test_replay_targets_pause_without_lead_then_raise_and_hold(rng):
    """The schedule: resampled, paused before lift-off, the forearm raised, held; the arm's columns led afterwards,
    so the paused arm target is the pre-lift frame's own."""
    q = project_to_tendons(rng.uniform(*tendon_limits()[3:], (7, 30)))
    q[:, JOINTS.index("ARTy")] = rng.uniform(0.0, 0.1, 7)  # room for the raise below the slide's upper end
    held = np.zeros(7, dtype=bool)
    held[4:] = True
    demo = {"q": q, "held": held, "fps": 50.0}
    cfg = ReplayCfg(speed=1.0, settle_steps=3, raise_height=rng.uniform(0.01, 0.08), raise_steps=4, hold_steps=2,
                    arm_lead=0.02)  # fmt: skip
    out = replay_targets(demo, cfg, 0.01)
    assert out.shape == (12 + 3 + 4 + 2, 30) and replay_steps(demo, cfg, 0.01) == len(out)
    base = settle_targets(resample(q, 50.0, 0.01), held, 0.5, 3)  # 15 steps; steps 5-8 play frame 3
    y = JOINTS.index("ARTy")
    up = np.repeat(base[-1:], 4, 0)
    up[:, y] += cfg.raise_height * np.arange(1, 5) / 4
    want = np.concatenate([base, up, np.repeat(up[-1:], 2, 0)])
    arm = [JOINTS.index(n) for n in ARM]
    lead = np.minimum(np.arange(len(want)) + 2, len(want) - 1)  # 0.02 s = 2 steps ahead
    want[:, arm] = want[lead][:, arm]
    np.testing.assert_allclose(out, want, atol=1e-12)
    np.testing.assert_allclose(out[5, arm], q[3, arm], atol=1e-12)  # in the pause the arm aims at frame 3 itself
    np.testing.assert_allclose(out[-1, y] - base[-1, y], cfg.raise_height, atol=1e-12)
    np.testing.assert_array_equal(raise_targets(base, 0.05, 0), base)
    top = raise_targets(np.tile(tendon_limits()[4], (2, 1)), 0.05, 3)  # at the slide's upper end: stays there
    np.testing.assert_array_equal(top[:, y], tendon_limits()[4][y])


def demo_at_rest(env, e: int, frames: int = 6) -> dict:
    """A demo of env e's object as it rests now, the hand at its pre-grasp pose with the arm rising 2 cm."""
    sc = env.scene
    q = np.tile([PREGRASP[j] for j in JOINTS], (frames, 1))
    q[:, JOINTS.index("ARTz")] += np.linspace(0.0, 0.02, frames)
    pose = sc.body_q[e, sc.object_body].numpy().astype(np.float64)
    return {"object": sc.object_names[int(sc.object_id[e])], "q": q, "fps": 50.0, "held": np.zeros(frames, bool),
            "object_pose": np.tile(np.r_[pose[:3], pose[6], pose[3:6]], (frames, 1))}  # fmt: skip


def test_replay_records_pairs_and_refuses_test_objects(env):
    env.reset()
    demos = [demo_at_rest(env, 0), demo_at_rest(env, 1, frames=4)]
    # the second demo's thumb target past its range (as a squeezed finger's can be): recorded as the env's clamp
    thumb = env.joint_names.index("THJ4")
    demos[1]["q"][:, JOINTS.index("THJ4")] = float(env.scene.actuator_upper[thumb]) + 0.2
    cfg = ReplayCfg(hold_steps=3, min_lift=-1.0, speed=1.0, raise_steps=0)  # keep whatever runs to its end
    result = replay_demos(env, demos, cfg)
    assert np.abs(result.actions).max() <= 1.0 and (result.actions[13:, thumb] == 1.0).all()
    steps = [10 + 3, 6 + 3]  # (frames - 1) / 50 Hz at 100 Hz, then the hold
    assert result.kept.tolist() == [True, True] and result.steps.tolist() == steps
    assert len(result.actions) == len(result.demo) == sum(steps) and result.demo.tolist() == [0] * 13 + [1] * 9
    assert set(result.pairs) == {"prop", "dexrep", "localgeo"} and all(
        len(v) == sum(steps) for v in result.pairs.values()
    )
    # the recorded actions are the demo's targets, resampled, in the env's actuator order; the first observation is
    # the reset state at the demo's first frame; the arm's targets run cfg.arm_lead (0.1 s: 5 frames) ahead
    perm = [JOINTS.index(n) for n in env.joint_names]
    arm = [JOINTS.index(n) for n in ARM]
    targets = resample(lead_targets(project_to_tendons(demos[0]["q"]), 5.0, arm)[:, perm], 50.0, 0.01)
    assert cfg.arm_lead == 0.1 and not np.allclose(
        targets, resample(project_to_tendons(demos[0]["q"])[:, perm], 50.0, 0.01)
    )
    want = env._actions_of(torch.tensor(targets, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(result.actions[:10], want, atol=1e-6)
    np.testing.assert_allclose(result.actions[10:13], np.tile(want[-1], (3, 1)), atol=1e-6)
    sc = env.scene
    q0 = np.array([PREGRASP[j] for j in env.joint_names])
    scaled = 2 * (q0 - sc.hand_lower.numpy()) / (sc.hand_upper - sc.hand_lower).numpy() - 1
    np.testing.assert_allclose(result.pairs["prop"][0, :30], scaled, atol=1e-5)
    # the object never left the table: with the default 3 cm the demos are not kept, their rise is reported
    strict = replay_demos(env, demos, ReplayCfg(hold_steps=3, speed=1.0))
    assert strict.kept.tolist() == [False, False] and (np.abs(strict.lift) < 0.01).all() and len(strict.actions) == 0
    bad = demos[0] | {"object": mf.split_objects("grasp", "test")[0]}
    with pytest.raises(ValueError, match="grasp test object"):
        replay_demos(env, [bad])
    with pytest.raises(ValueError, match="no object"):
        replay_demos(env, [demos[0] | {"object": "banana"}])
    env.reset()


_ASSETS = all(importlib.util.find_spec(p) for p in ("envpool_assets_mujoco_large", "gymnasium_robotics"))


def test_replayed_pairs_are_written_per_object_in_the_dapg_format(tmp_path):
    """The kept demos' rows of a replay go to one pairs file per object, with the demo's provenance."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
    import make_demos

    rng = np.random.default_rng()
    demo = np.array([0, 0, 0, 2, 2])  # demo 1 was dropped
    result = ReplayResult(objects=["mug", "apple", "cup"], kept=np.array([True, False, True]), lift=np.zeros(3),
                          max_lift=np.zeros(3), steps=np.array([3, 4, 2]), pairs={"prop": rng.normal(size=(5, 7))},
                          actions=rng.uniform(-1, 1, size=(5, 30)), demo=demo)  # fmt: skip
    demos = [{"object": o, "clip": f"{o}_lift", "licence": "L", "attribution": "A"} for o in result.objects]
    paths = make_demos.write_pairs(tmp_path, demos, result)
    assert [p.name for p in paths] == ["mug.npz", "cup.npz"]
    cup = load_demo_pairs(tmp_path / "cup.npz")
    np.testing.assert_allclose(cup.obs["prop"].numpy(), result.pairs["prop"][3:], rtol=1e-6)
    np.testing.assert_allclose(cup.actions.numpy(), result.actions[3:], rtol=1e-6)
    assert cup.sources[0].clip == "cup_lift" and len(load_demo_pairs(tmp_path)) == 5
    # a demo and its kept noisy copies: one file of the object with the rows of both
    result.objects, demos[2] = ["mug", "apple", "mug"], demos[0] | {"copy": 1}
    paths = make_demos.write_pairs(tmp_path / "copies", demos, result)
    assert [p.name for p in paths] == ["mug.npz"]
    mug = load_demo_pairs(tmp_path / "copies" / "mug.npz")
    np.testing.assert_allclose(mug.actions.numpy(), result.actions, rtol=1e-6)


def test_noisy_copies_are_correlated_bounded_and_start_at_the_demo():
    """replay.noisy_copy against its definition on a long demo in the middle of random ranges: the first frame kept,
    the noise's std sigma * half range * sqrt(2/3) (linear interpolation of unit knots), correlated within a knot
    interval and not across several, every joint within its range; sigma 0 is the demo."""
    rng = np.random.default_rng()
    T, J, fps, sigma = 2000, 30, 50.0, float(rng.uniform(0.02, 0.1))
    lower = rng.uniform(-2.0, 0.0, J)
    upper = lower + rng.uniform(0.5, 2.0, J)
    q = np.tile(0.5 * (lower + upper), (T, 1))
    demo = {"q": q, "joint_lower": lower, "joint_upper": upper, "fps": fps, "object": "mug"}
    copy = noisy_copy(demo, sigma, np.random.default_rng(int(rng.integers(1 << 30))))
    assert copy["object"] == "mug" and copy["q"] is not q and (demo["q"] == q).all()
    np.testing.assert_array_equal(copy["q"][0], q[0])
    assert ((copy["q"] >= lower) & (copy["q"] <= upper)).all()
    unit = (copy["q"] - q) / (sigma * 0.5 * (upper - lower))
    assert abs(unit.std() / np.sqrt(2 / 3) - 1.0) < 0.1, unit.std()
    lag = lambda k: np.mean([np.corrcoef(unit[:-k, j], unit[k:, j])[0, 1] for j in range(J)])  # noqa: E731
    assert lag(1) > 0.95 and lag(30) < 0.3, (lag(1), lag(30))  # knots every 0.2 s = 10 frames
    np.testing.assert_array_equal(noisy_copy(demo, 0.0, rng)["q"], q)
    wide = noisy_copy(demo, 50.0, rng)["q"]  # far past the ranges: clipped to them
    assert ((wide >= lower) & (wide <= upper)).all() and (wide == upper).any() and (wide == lower).any()
    with pytest.raises(ValueError, match="sigma -1"):
        noisy_copy(demo, -1.0, rng)


@pytest.mark.skipif(not _ASSETS, reason="the MyoDM clips are not installed (assets-requirements.txt)")
def test_make_demos_replay_writes_its_outcome(tmp_path, capsys):
    """The real pipeline: one short retargeted demo, replayed and kept; its outcome and its pairs written."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
    import make_demos

    report = make_demos.main(["--objects", "apple", "--clip", "apple_lift", "--max_frames", "8", "--out",
                              str(tmp_path), "--replay", "--obs", "base", "--copies", "1"])  # fmt: skip
    rows = json.loads((tmp_path / "replay.json").read_text())["demos"]
    assert [(r["object"], r["copy"]) for r in rows] == [("apple", 0), ("apple", 1)]
    assert rows == report["replay"]["demos"]
    assert report["replay"]["kept_per_object"] == {"apple": sum(r["kept"] for r in rows)}
    # the clip's grasp holds: squeezed, raised and held, the apple ends lifted
    assert rows[0]["kept"] and rows[0]["lift_m"] >= ReplayCfg().min_lift and rows[0]["max_lift_m"] >= rows[0]["lift_m"]
    pairs = tmp_path / "pairs" / "apple.npz"
    demo_pairs = load_demo_pairs(pairs)  # the file run.py --demos reads: the demo's and its kept copy's rows
    steps = sum(r["steps"] for r in rows if r["kept"])
    assert demo_pairs.obs["prop"].shape == (steps, 105) == (len(demo_pairs), 105)
    assert "replay: " in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        make_demos.main(["--objects", "mug", "--replay_only", "--out", str(tmp_path)])
    assert e.value.code == 2
    assert "no demo file for ['mug']" in capsys.readouterr().err

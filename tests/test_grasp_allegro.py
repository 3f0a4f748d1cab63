"""The grasp task with the free-floating Allegro (``hand="allegro"``): its wrist drive, mount, keypoints and a scripted
grasp (Warp's CPU device)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dexrep_warp import quat
from dexrep_warp.tasks import get_task
from dexrep_warp.tasks.grasp import HAND_DEFAULTS
from dexrep_warp.tasks.scene import WRIST_JOINTS, WristDriveCfg

E = 2
OBJECTS = ("cubesmall", "apple")


def make_env(num_envs=E, objects=OBJECTS, obs="dexrep", object_mass=None, **fields):
    cfg = get_task("grasp").env_cfg(hand="allegro")
    cfg.device, cfg.num_envs, cfg.objects, cfg.obs = "cpu", num_envs, tuple(objects), obs
    if object_mass is not None:
        cfg.scene.object_mass = object_mass
    for k, v in fields.items():
        setattr(cfg, k, v)
    return get_task("grasp").env(cfg, verbose=False)


@pytest.fixture(scope="module")
def env():
    return make_env()


def test_layout_mount_and_keypoints(env):
    sc, cfg = env.scene, env.cfg
    env.reset()
    assert env.joint_names[:6] == list(WRIST_JOINTS) and len(env.joint_names) == 22 and env.num_actions == 22
    assert (cfg.target_height, cfg.success_mode, cfg.success_tolerance) == (0.16, "position", 0.05)
    assert HAND_DEFAULTS["allegro"]["target_height"] == 0.16
    # the six wrist actuators come first: position servos with the drive's gains, acting over the joints' ranges
    drive, mj = cfg.scene.hands[0].wrist_drive, sc.solver.mj_model
    ke = [drive.linear_stiffness] * 3 + [drive.angular_stiffness] * 3
    kd = [drive.linear_damping] * 3 + [drive.angular_damping] * 3
    np.testing.assert_allclose(mj.actuator_gainprm[:6, 0], ke)
    np.testing.assert_allclose(mj.actuator_biasprm[:6, :3], np.stack([np.zeros(6), -np.array(ke), -np.array(kd)], 1))
    assert (sc.actuated_coords[:6] == np.arange(6)).all()
    lo, hi = (
        [drive.linear_range[0]] * 3 + [drive.angular_range[0]] * 3,
        [drive.linear_range[1]] * 3 + [drive.angular_range[1]] * 3,
    )
    np.testing.assert_allclose(sc.actuator_lower[:6].numpy(), lo, rtol=1e-6)
    np.testing.assert_allclose(sc.actuator_upper[:6].numpy(), hi, rtol=1e-6)
    # palm down at the start, the palm point (the DexRep anchor) over the spawn area's centre, ~6 cm above the cube
    palm = sc.body_q[:, sc.hands[0].palm]
    normal = quat.quat_rotate(palm[:, 3:7], torch.tensor(sc.hands[0].cfg.palm_normal).expand(E, 3))
    np.testing.assert_allclose(normal.numpy(), [[0.0, 0.0, -1.0]] * E, atol=1e-5)
    point = env.palm_position()
    np.testing.assert_allclose(point[:, :2].numpy(), [[0.0, -0.025]] * E, atol=1e-5)
    obj = sc.body_q[:, sc.object_body, :3]
    assert ((point[:, 2] - obj[:, 2]) > 0.03).all()
    # every keypoint resolves (16: four per finger), the fingertip distances are the four tip bodies'
    assert env.dexrep["allegro"].hand.num_keypoints == 16 and env._num_tips == 4
    obs = env.get_observations()
    assert {k: v.shape[1] for k, v in obs.items()} == {"prop": 81, "dexrep": 4 * 16 + 1000, "localgeo": 64 * 16}


def test_wrist_servos_follow_targets_along_world_axes(env):
    """Slide targets move the palm along world x, y, z by the same amounts; a turn about z leaves the palm origin
    (the joint's origin) in place and turns the palm by that angle."""
    sc = env.scene
    env.reset()
    palm0 = sc.body_q[:, sc.hands[0].palm].clone()
    target = sc.joint_target_q[:, : sc.hand_coords].clone()
    shift = torch.tensor([0.03, -0.02, 0.05])
    target[:, :3] += shift
    target[:, 5] += 0.2
    for _ in range(60):
        env.step(env._actions_of(target))
    np.testing.assert_allclose(sc.joint_q[:, :6].numpy(), target[:, :6].numpy(), atol=3e-3)
    palm = sc.body_q[:, sc.hands[0].palm]
    np.testing.assert_allclose((palm[:, :3] - palm0[:, :3]).numpy(), shift.expand(E, 3).numpy(), atol=3e-3)
    turn = quat.quat_mul(palm[:, 3:7], quat.quat_conjugate(palm0[:, 3:7]))  # world-frame rotation
    np.testing.assert_allclose(quat.rotation_distance(turn, torch.tensor([[0.0, 0.0, np.sin(0.1), np.cos(0.1)]] * E))
                               .numpy(), 0.0, atol=5e-3)  # fmt: skip
    env.reset()


def test_base_observations():
    env = make_env(num_envs=1, objects=("cubesmall",), obs="base")
    obs = env.get_observations()
    assert list(obs.keys()) == ["prop"] and obs["prop"].shape == (1, 22 + 22 + 9 + 6 + 22)
    obs, reward, _, _ = env.step(torch.zeros(1, 22))
    assert torch.isfinite(obs["prop"]).all() and torch.isfinite(reward).all()


def test_bad_settings():
    cfg = get_task("grasp").env_cfg(hand="allegro")
    cfg.device, cfg.num_envs, cfg.objects = "cpu", 1, ("cubesmall",)
    with pytest.raises(ValueError, match="fingers=4"):
        get_task("grasp").env(dataclasses.replace(cfg, fingers=4), verbose=False)
    no_drive = dataclasses.replace(cfg.scene, hands=(dataclasses.replace(cfg.scene.hands[0], wrist_drive=None),))
    with pytest.raises(ValueError, match="wrist_drive"):
        get_task("grasp").env(dataclasses.replace(cfg, scene=no_drive), verbose=False)
    welded = dataclasses.replace(cfg.scene, hands=(dataclasses.replace(cfg.scene.hands[0], fixed_base=True),))
    with pytest.raises(ValueError, match="fixed_base and wrist_drive"):
        get_task("grasp").env(dataclasses.replace(cfg, scene=welded), verbose=False)
    flat = dataclasses.replace(cfg.scene.hands[0], wrist_drive=WristDriveCfg(linear_range=(0.0, 0.2)))
    with pytest.raises(ValueError, match="linear_range"):
        get_task("grasp").env(dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, hands=(flat,))),
                              verbose=False)  # fmt: skip
    with pytest.raises(ValueError, match="grasp: hand 'shadow'"):
        get_task("grasp").env_cfg(hand="shadow")


@pytest.mark.xfail(strict=True, reason="the scripted top-down close does not hold the cube yet: the fingers press "
                   "on the table and the thumb pushes the cube sideways; it rises < 1 mm (docs/grasp.md)")  # fmt: skip
def test_scripted_grasp_lifts_a_light_object():
    """Lower the palm over a 50 g cube, close the fingers around it, lift the wrist 20 cm: the cube rises >= 5 cm."""
    env = make_env(num_envs=1, objects=("cubesmall",), obs="base", object_mass=0.05, episode_length=1000)
    sc = env.scene
    env.reset()
    start = sc.body_q[0, sc.object_body, :3].clone()
    palm = sc.body_q[0, sc.hands[0].palm, :3]
    target = sc.joint_target_q[:, : sc.hand_coords].clone()
    # the palm origin (the fingers' base) 3 cm behind the cube's centre, 4.5 cm above it: the palm face just clear
    target[0, :3] += start - palm + torch.tensor([0.03, 0.01, 0.045])

    def run(n):
        for _ in range(n):
            env.step(env._actions_of(target))

    run(40)
    lo, hi = sc.hand_lower, sc.hand_upper
    for i, name in enumerate(env.joint_names[6:], start=6):  # flex every finger, the thumb opposed
        frac = 1.0 if name == "thj0" else 0.7 if name.startswith("th") else 0.0 if name.endswith("0") else 0.85
        target[0, i] = 0.0 if frac == 0.0 else lo[i] + frac * (hi[i] - lo[i])
    run(60)
    target[0, 2] += 0.20
    run(60)
    rise = float(sc.body_q[0, sc.object_body, 2] - start[2])
    assert rise >= 0.05, f"the cube rose {rise:.4f} m"

"""The two-hand handover env on Warp's CPU device (2 worlds): reward, sticky success, falls, time-outs, layout."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import hold, place_object
from scipy.spatial.transform import Rotation

from dexrep_warp.assets import manifest as mf
from dexrep_warp.tasks import get_task

E = 2


@pytest.fixture(scope="module")
def env():
    spec = get_task("handover")
    cfg = spec.env_cfg()
    cfg.device, cfg.num_envs = "cpu", E
    cfg.objects = tuple(mf.split_objects("handover", "train")[:E])
    return spec.env(cfg, verbose=False)


def test_layout_and_the_two_hands(env):
    sc = env.scene
    obs = env.get_observations()
    assert {k: v.shape[1] for k, v in obs.items()} == {"prop": 338, "dexrep_throw": 1080, "localgeo_throw": 1280,
                                                       "dexrep_catch": 1080, "localgeo_catch": 1280}  # fmt: skip
    assert env.num_actions == 40 and [h.actuators for h in sc.hands] == [slice(0, 20), slice(20, 40)]
    prop = obs["prop"].numpy()
    lo, hi = sc.hand_lower.numpy(), sc.hand_upper.numpy()
    for k, h in enumerate(sc.hands):  # joint positions scaled to [-1, 1] over each joint's range, as the authors'
        q = sc.joint_q[:, h.coords].numpy().astype(np.float64)
        scaled = 2.0 * (q - lo[h.dofs]) / (hi[h.dofs] - lo[h.dofs]) - 1.0
        np.testing.assert_allclose(prop[:, 157 * k : 157 * k + 24], scaled, atol=1e-5)
    np.testing.assert_allclose(prop[:, 314:321], sc.body_q[:, sc.object_body].numpy(), atol=1e-6)  # object pose
    vel = sc.body_qd[:, sc.object_body].numpy()  # linear, then 0.2 x angular velocity
    np.testing.assert_allclose(prop[:, 321:327], np.concatenate([vel[:, :3], 0.2 * vel[:, 3:]], 1), atol=1e-6)
    np.testing.assert_allclose(prop[:, 327:334], torch.cat([env._goal_pos, env.goal_quat], 1).numpy(), atol=1e-6)
    for k, (h, tips) in enumerate(zip(sc.hands, env._fingertips)):  # each hand's own fingertips (157 per hand)
        np.testing.assert_allclose(prop[:, 157 * k + 72 : 157 * k + 79], sc.body_q[:, tips[0]].numpy(), atol=1e-6)
        assert tips.min() >= h.bodies.start and tips.max() < h.bodies.stop
    # the goal lies 0.25 m from the start towards the catching hand's palm, above it
    catch_palm = sc.body_q[0, sc.hands[1].palm, :3]
    start, goal = env._start[0], env._goal_pos[0]
    assert torch.linalg.norm(goal - catch_palm) < torch.linalg.norm(start - catch_palm) - 0.2
    assert goal[2] > catch_palm[2]
    # start and goal rotations are the authors' Rx(a) Ry(b) = (sa cb, ca sb, sa sb, ca cb) (half-angles): z w = x y
    for q in (env.goal_quat.numpy(), sc.body_q[:, sc.object_body, 3:7].numpy()):
        np.testing.assert_allclose(q[:, 2] * q[:, 3], q[:, 0] * q[:, 1], atol=1e-6)


def test_reward_sticky_success_and_the_final_pose(env):
    env.reset()
    sc = env.scene
    place_object(env, env._goal_pos.clone())  # at the goal: the flag is set
    _, reward, done, _ = env.step(hold(env))
    obj = sc.body_q[:, sc.object_body].numpy().astype(np.float64)
    d = np.linalg.norm(obj[:, :3] - env._goal_pos.numpy(), axis=1)
    theta = (Rotation.from_quat(obj[:, 3:7]) * Rotation.from_quat(env.goal_quat.numpy()).inv()).magnitude()
    np.testing.assert_allclose(reward.numpy(), np.exp(-0.2 * (50 * d + theta)), rtol=1e-4)  # the authors'
    reached = d < 0.02
    assert reached.any(), d  # the object barely moves in one step
    assert np.array_equal(env.last_episode["goal_reached_rate"].numpy() == 1, reached)
    place_object(env, env._start.clone())  # away from the goal again: still reached, not at the final pose
    env.cfg.reward.kind = "paper"
    try:
        _, reward, _, _ = env.step(hold(env))
    finally:
        env.cfg.reward.kind = "authors"
    obj = sc.body_q[:, sc.object_body].numpy()
    d = np.linalg.norm(obj[:, :3] - env._goal_pos.numpy(), axis=1)
    np.testing.assert_allclose(reward.numpy(), np.exp(-10 * d), rtol=1e-4)  # the paper's, no bonus out there
    assert np.array_equal(env.last_episode["goal_reached_rate"].numpy() == 1, reached)
    assert (env.last_episode["final_pose_rate"] == 0).all()


def test_a_dropped_object_ends_the_episode_and_so_does_the_time_limit(env):
    env.reset()
    sc = env.scene
    pos = env._start.clone()
    pos[0, 2] -= env.cfg.fall_depth + 0.05  # env 0: below the fall depth
    place_object(env, pos)
    env.episode_length_buf[1] = env.max_episode_length - 1  # env 1: its last step
    _, _, done, extras = env.step(hold(env))
    assert done.tolist() == [True, True]
    assert not extras["time_outs"][0] and extras["time_outs"][1]
    assert env.last_episode["fall_rate"].tolist() == [1.0, 0.0]
    # both re-spawned on the throwing palm, a new episode
    assert (env.episode_length_buf == 0).all()
    assert (sc.body_q[:, sc.object_body, :3] - env._start).abs().max() <= env.cfg.reset_position_noise + 1e-5


@pytest.fixture(scope="module")
def egg_env():
    spec = get_task("handover_egg")
    cfg = spec.env_cfg()
    cfg.device, cfg.num_envs = "cpu", E
    return spec.env(cfg, verbose=False)


def test_the_egg_task_is_bidexhands_handover_with_the_egg_at_its_real_size(egg_env):
    from rsl_rl.runners import OnPolicyRunner

    from dexrep_warp.tasks import handover

    env, sc = egg_env, egg_env.scene
    spec = get_task("handover_egg")
    default = spec.env_cfg()
    assert (default.num_envs, default.obs) == (2048, "base")  # the published run's
    assert spec.presets[0] == "bidexhands" and next(iter(spec.obs_presets)) == "base"  # run.py's defaults
    assert sc.object_names == mf.split_objects("handover_egg", "test") == ["egg"] and sc.object_scales == [1.0]
    assert sc.cfg.table is None and env.cfg.reward.success_tolerance == 0.03
    # Bi-DexHands' density (500 kg/m^3) x the ellipsoid's volume, whatever the mesh's volume
    a, b, c = mf.load_manifest()["objects"]["egg"]["source"]["geom"]["size"]
    mass = sc.model.body_mass.numpy().reshape(E, -1)[:, sc.object_body]
    np.testing.assert_allclose(mass, 500.0 * 4.0 / 3.0 * np.pi * a * b * c, rtol=1e-6)
    # MuJoCo collides with the egg's whole 642-vertex hull, at its real size (semi-axes 3 and 4 cm)
    mj = sc.solver.mj_model
    (geom,) = [g for g in range(mj.ngeom) if mj.geom_bodyid[g] == mj.nbody - 1]
    mesh = mj.geom_dataid[geom]
    assert mj.mesh_graph[mj.mesh_graphadr[mesh]] == 642
    v0, n = mj.mesh_vertadr[mesh], mj.mesh_vertnum[mesh]
    np.testing.assert_allclose(np.ptp(mj.mesh_vert[v0 : v0 + n], axis=0), [2 * a, 2 * b, 2 * c], atol=1e-6)
    assert {k: v.shape[1] for k, v in env.get_observations().items()} == {"prop": 338}
    # the bidexhands preset: the raw 338 values into Bi-DexHands' MLP [1024, 1024, 512], their log-std, 0.8^2 at first
    runner = OnPolicyRunner(env, spec.agent("bidexhands", env.cfg).to_rsl_rl(seed=0), log_dir=None, device="cpu")
    actor = runner.alg.get_policy()
    weights = [p.shape for k, p in actor.state_dict().items() if k.startswith("mlp.") and k.endswith(".weight")]
    assert weights == [(1024, 338), (1024, 1024), (512, 1024), (40, 512)]
    assert torch.allclose(actor.distribution.log_std_param, torch.full((40,), np.log(0.8**2)))
    assert handover.BIDEXHANDS_INIT_STD == pytest.approx(0.8**2)


def test_the_egg_reward_and_bidexhands_success_tolerance(egg_env):
    """2.5 cm from the goal: within Bi-DexHands' 3 cm (not within the authors' 2 cm); the reward as computed by hand
    from the object's pose after the step."""
    env, sc = egg_env, egg_env.scene
    env.reset()
    place_object(env, env._goal_pos + torch.tensor([0.025, 0.0, 0.0]))
    _, reward, done, _ = env.step(hold(env))
    obj = sc.body_q[:, sc.object_body].numpy().astype(np.float64)
    d = np.linalg.norm(obj[:, :3] - env._goal_pos.numpy(), axis=1)
    assert ((0.02 < d) & (d < 0.03)).all(), d  # one step of 17 ms barely moves it
    theta = (Rotation.from_quat(obj[:, 3:7]) * Rotation.from_quat(env.goal_quat.numpy()).inv()).magnitude()
    np.testing.assert_allclose(reward.numpy(), np.exp(-0.2 * (50 * d + theta)), rtol=1e-4)
    assert env.last_episode["goal_reached_rate"].tolist() == [1.0, 1.0] and not done.any()

"""Every registered task with every hand it takes, and every hand record against its model (Warp's CPU device)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dexrep_warp import quat
from dexrep_warp.assets import manifest as mf
from dexrep_warp.features import resolve_links
from dexrep_warp.hands import get_hand, hand_names
from dexrep_warp.rl import DistillationCfg, RunnerCfg
from dexrep_warp.runs import runner_class
from dexrep_warp.tasks import agents, get_task, task_names

# the authors' layouts for the Shadow hand; the same layouts for another hand's joints, fingertips and actions
PROP = {
    ("reorient", "shadow"): 211,
    ("reorient_real", "shadow"): 211,
    ("handover", "shadow"): 338,
    ("handover_egg", "shadow"): 338,
    ("reorient", "allegro"): 3 * 16 + 24 + 19 * 4 + 16,
    ("reorient_real", "allegro"): 3 * 16 + 24 + 19 * 4 + 16,
    ("grasp", "adroit"): 105,
    ("grasp", "allegro"): 3 * (6 + 16) + 9 + 6,  # the 6 wrist and 16 finger joints, velocities and actions
}
# task groups other than prop and the DexRep ones: the grasp baselines' (DAPG's 39 values, the 1024-d global feature)
OTHER_GROUPS = {"hand2obj": 39, "pglo": 1024}
HAND2OBJ = {"allegro": 6 + 16 + 9}  # DAPG's layout for another hand's joints
TEACHER = {"reorient": "dexrep", "reorient_real": "dexrep", "handover": "dual"}  # the partial presets' teachers
CASES = [(t, h, o) for t in task_names() for h in get_task(t).hands for o in get_task(t).obs_presets]


@pytest.mark.parametrize("task,hand,obs", CASES, ids=["-".join(c) for c in CASES])
def test_every_task_builds_steps_and_observes_what_its_agent_expects(task, hand, obs, rng):
    spec = get_task(task)
    cfg = spec.env_cfg(hand=hand)
    cfg.device, cfg.num_envs, cfg.obs = "cpu", 2, obs
    cfg.objects = tuple(mf.split_objects(spec.env.split_task, "train")[:2])
    env = spec.env(cfg, verbose=False)
    rec = get_hand(hand)
    wrists = sum(m.wrist_drive is not None for m in cfg.scene.hands)  # a wrist drive: six more actions
    assert env.num_actions == rec.num_actions * len(env.scene.hands) + 6 * wrists
    n = rec.dexrep.num_keypoints
    groups = spec.obs_presets[obs]
    sizes = {g: 4 * n + cfg.dexrep.num_voxels if g.startswith("dexrep") else 64 * n for g in groups if g != "prop"}
    sizes |= {g: OTHER_GROUPS[g] for g in groups if g in OTHER_GROUPS}
    if "hand2obj" in groups:
        sizes["hand2obj"] = HAND2OBJ.get(hand, OTHER_GROUPS["hand2obj"])
    sizes["prop"] = PROP[task, hand]
    for _ in range(3):
        actions = torch.tensor(rng.uniform(-1, 1, size=(2, env.num_actions)), dtype=torch.float32)
        obs_td, reward, done, extras = env.step(actions)
        assert {k: v.shape[1] for k, v in obs_td.items()} == {g: sizes[g] for g in groups}
        assert all(torch.isfinite(v).all() for v in obs_td.values())
        assert torch.isfinite(reward).all() and reward.abs().max() < 300  # distance, rotation and bonus terms
        assert done.dtype == torch.bool and set(extras) >= {"time_outs", "log"}
    assert set(env.last_episode) == set(spec.metrics)
    assert set(env.observation_slices()) <= set(spec.feature_sets)
    # every preset's agent builds on this env's observations (rsl-rl resolves its classes from class_name): PPO, or
    # for a preset with partial-cloud groups the distillation of a PPO teacher into a student
    for preset in spec.presets:
        agent = spec.agent(preset, cfg)
        student, teacher = agents.student_teacher_groups(groups)
        if student == list(groups):
            assert isinstance(agent, RunnerCfg)
        else:
            assert isinstance(agent, DistillationCfg)
            assert agent.obs_groups == {"student": student, "teacher": teacher}
            assert agent.teacher == spec.agent(preset, dataclasses.replace(cfg, obs=TEACHER[task])).actor
        runner = runner_class(agent.class_name)(env, agent.to_rsl_rl(seed=0), log_dir=None, device="cpu")
        assert runner.alg.get_policy()(env.get_observations()).shape == (2, env.num_actions)


@pytest.mark.parametrize("name", hand_names())
def test_hand_record_matches_its_model(name):
    """The palm, fingertips, keypoints and anchor resolve on the model, and its actuators are the record's actions."""
    import warnings

    import newton
    from newton.usd import SchemaResolverMjc, SchemaResolverNewton

    rec = get_hand(name)
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        builder.add_usd(str(mf.ASSETS_DIR / mf.load_manifest()["robots"][rec.asset]["usd"]),
                        schema_resolvers=[SchemaResolverMjc(), SchemaResolverNewton()])  # fmt: skip
    names = [label.rsplit("/", 1)[-1] for label in builder.body_label]
    what = f"hand {name}"
    resolve_links([rec.palm], names, what)
    resolve_links(list(rec.fingertips), names, what)
    keypoints = resolve_links([k.link for k in rec.dexrep.keypoints], names, what)
    resolve_links([rec.dexrep.anchor.link], names, what)
    assert len(keypoints) == rec.dexrep.num_keypoints
    assert np.isfinite(np.array([k.offset for k in rec.dexrep.keypoints])).all()
    solver = newton.solvers.SolverMuJoCo(builder.finalize(device="cpu"), use_mujoco_cpu=True)
    assert solver.mj_model.nu == rec.num_actions


@pytest.mark.parametrize("hand", get_task("reorient").hands)
def test_every_reorientation_hand_is_palm_up_and_catches_the_spawned_object(hand):
    """Held at its default pose, the hand catches the object spawned above its palm: a third of a second later the
    object lies on the palm (below its spawn, above the palm, no fall), whatever the hand. (Round objects roll off
    a still Shadow palm later: its palm is not level.)"""
    spec = get_task("reorient")
    cfg = spec.env_cfg(hand=hand)
    cfg.device, cfg.num_envs, cfg.obs = "cpu", 2, "base"
    cfg.objects = tuple(mf.split_objects("reorient", "train")[:2])
    cfg.reset_dof_pos_noise = 0.0
    env = spec.env(cfg, verbose=False)
    sc = env.scene
    still = env._actions_of(sc.joint_q[:, : sc.hand_coords])
    palm = sc.body_q[:, sc.hands[0].palm, :3].clone()
    face = quat.quat_rotate(sc.body_q[:, sc.hands[0].palm, 3:7], torch.tensor(get_hand(hand).palm_normal).expand(2, 3))
    assert (face[:, 2] > 0.9).all(), face  # the palm looks up
    start = sc.body_q[:, sc.object_body, 2].clone()
    for _ in range(20):
        _, _, done, _ = env.step(still)
        assert not done.any(), "the object fell past the palm"
    z = sc.body_q[:, sc.object_body, 2]
    assert ((z > palm[:, 2]) & (z < start - 0.03)).all(), (z - palm[:, 2], start - palm[:, 2])

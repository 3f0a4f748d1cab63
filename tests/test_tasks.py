"""Every registered task with every hand it takes, and every hand record against its model (Warp's CPU device)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dexrep_warp.assets import manifest as mf
from dexrep_warp.features import resolve_links
from dexrep_warp.hands import get_hand, hand_names
from dexrep_warp.rl import RunnerCfg
from dexrep_warp.tasks import get_task, task_names

PROP = {"reorient": 211, "reorient_real": 211, "handover": 338}  # the authors' layouts
CASES = [(t, h, o) for t in task_names() for h in get_task(t).hands for o in get_task(t).obs_presets]


@pytest.mark.parametrize("task,hand,obs", CASES, ids=["-".join(c) for c in CASES])
def test_every_task_builds_steps_and_observes_what_its_agent_expects(task, hand, obs, rng):
    from rsl_rl.runners import OnPolicyRunner

    spec = get_task(task)
    cfg = spec.env_cfg(hand=hand)
    cfg.device, cfg.num_envs, cfg.obs = "cpu", 2, obs
    cfg.objects = tuple(mf.split_objects(spec.env.split_task, "train")[:2])
    env = spec.env(cfg, verbose=False)
    rec = get_hand(hand)
    assert env.num_actions == rec.num_actions * len(env.scene.hands)
    n = rec.dexrep.num_keypoints
    groups = spec.obs_presets[obs]
    sizes = {g: 4 * n + cfg.dexrep.num_voxels if g.startswith("dexrep") else 64 * n for g in groups if g != "prop"}
    sizes["prop"] = PROP[task]
    for _ in range(3):
        actions = torch.tensor(rng.uniform(-1, 1, size=(2, env.num_actions)), dtype=torch.float32)
        obs_td, reward, done, extras = env.step(actions)
        assert {k: v.shape[1] for k, v in obs_td.items()} == {g: sizes[g] for g in groups}
        assert all(torch.isfinite(v).all() for v in obs_td.values())
        assert torch.isfinite(reward).all() and reward.abs().max() < 300  # distance, rotation and bonus terms
        assert done.dtype == torch.bool and set(extras) >= {"time_outs", "log"}
    assert set(env.last_episode) == set(spec.metrics)
    assert set(env.observation_slices()) <= set(spec.feature_sets)
    # every preset's agent builds on this env's observations (rsl-rl resolves its classes from class_name)
    for preset in spec.presets:
        agent = spec.agent(preset, cfg)
        assert isinstance(agent, RunnerCfg)
        runner = OnPolicyRunner(env, agent.to_rsl_rl(seed=0), log_dir=None, device="cpu")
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

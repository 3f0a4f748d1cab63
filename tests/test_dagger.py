"""The partial-cloud student: the dexrep_partial observation preset (a depth camera per env) and its distillation
from a full-cloud PPO teacher (run.py --teacher), evaluated by eval.py (Warp's CPU device, tiny configurations)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SEED
from helpers import one_line_error

import dexrep_warp as dw
from dexrep_warp.rl import DistillationCfg, RunnerCfg
from dexrep_warp.tasks import agents, get_task

TRAIN = Path(__file__).resolve().parents[1] / "train"
sys.path.insert(0, str(TRAIN))

import eval as eval_script  # noqa: E402
import run  # noqa: E402

OBJECTS = ("009_gelatin_box", "013_apple")
SMALL_CAMERA = ["env.camera.width=16", "env.camera.height=16", "env.camera.fovy=30.0"]


@pytest.fixture(scope="module")
def env():
    spec = get_task("reorient")
    cfg = spec.env_cfg()
    cfg.device, cfg.num_envs, cfg.obs, cfg.objects = "cpu", 2, "dexrep_partial", OBJECTS
    cfg.camera.width = cfg.camera.height = 16
    cfg.camera.fovy = 30.0
    return spec.env(cfg, verbose=False)


def test_student_and_teacher_groups_of_the_presets():
    reorient, handover = get_task("reorient").obs_presets, get_task("handover").obs_presets
    assert agents.student_teacher_groups(reorient["dexrep_partial"]) == (
        ["prop", "dexrep_partial", "localgeo_partial"], ["prop", "dexrep", "localgeo"])  # fmt: skip
    student, teacher = agents.student_teacher_groups(handover["dual_partial"])
    assert teacher == list(handover["dual"])
    assert student == ["prop", "dexrep_partial_throw", "localgeo_partial_throw", "dexrep_partial_catch",
                       "localgeo_partial_catch"]  # fmt: skip
    assert agents.student_teacher_groups(reorient["dexrep"]) == (list(reorient["dexrep"]),) * 2
    # the student: the teacher's MLP, its own encoders (the partial groups normalised as their full-cloud kinds)
    cfg = agents.for_groups("tuned", reorient["dexrep_partial"])
    ppo = agents.for_groups("tuned", reorient["dexrep"])
    assert isinstance(cfg, DistillationCfg) and isinstance(ppo, RunnerCfg)
    assert cfg.obs_groups == {"student": ["prop", "dexrep_partial", "localgeo_partial"],
                              "teacher": ["prop", "dexrep", "localgeo"]}  # fmt: skip
    assert cfg.teacher == ppo.actor and cfg.student.hidden_dims == ppo.actor.hidden_dims
    assert cfg.student.encoders == {"dexrep_partial": ppo.actor.encoders["dexrep"],
                                    "localgeo_partial": ppo.actor.encoders["localgeo"]}  # fmt: skip
    assert cfg.student.distribution.init_std == 0.1


def test_partial_groups_are_dexrep_of_the_camera_cloud(env):
    """The student's groups are the numpy reference's DexRep of the env camera's partial cloud (segmented object
    pixels, noisy): Surface and Occupancy exact, Local-Geo the cached rows; the teacher's groups are the full cloud's.
    A seen point lies on the object, so no keypoint is nearer to the partial cloud than to the full one (up to the
    depth noise and the convex collision parts the camera sees against the visual-mesh cloud)."""
    from test_features import check_against_reference

    sc = env.scene
    cam = env.cameras[sc.hands[0].name]
    assert cam.cameras.noise_sigma == env.cfg.camera.noise_sigma == 0.002
    n, cfg = cam.extractor.num_keypoints, env.cfg.dexrep
    rng = np.random.default_rng(SEED)
    first = env.get_observations()["dexrep_partial"].clone()
    changed = False
    for step in range(3):
        actions = torch.tensor(rng.uniform(-1, 1, size=(2, env.num_actions)), dtype=torch.float32)
        obs = env.step(actions)[0] if step else env.get_observations()
        where = f"seed {SEED} step {step}"
        counts = cam.cameras.counts.numpy()
        assert (counts > 0).all(), where
        pts, nrm = cam.cameras.points.numpy(), cam.cameras.normals.numpy()
        partial = dw.ObjectClouds([p[:c] for p, c in zip(pts, counts)], [q[:c] for q, c in zip(nrm, counts)], None)
        check_against_reference(cam.extractor, partial, np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)), np.arange(2),
                                sc.body_q.numpy().astype(np.float64), context=where)  # fmt: skip
        want = np.concatenate([cam.surface.numpy(), cam.occupancy.numpy()], 1).clip(-5, 5)
        np.testing.assert_array_equal(obs["dexrep_partial"].numpy(), want, err_msg=where)
        np.testing.assert_array_equal(obs["localgeo_partial"].numpy(), cam.local_geo.numpy(), err_msg=where)
        full = np.concatenate([env.dexrep[sc.hands[0].name].surface.numpy(),
                               env.dexrep[sc.hands[0].name].occupancy.numpy()], 1)  # fmt: skip
        np.testing.assert_array_equal(obs["dexrep"].numpy(), full, err_msg=where)
        d_full, d_part = obs["dexrep"][:, 3 * n : 4 * n].numpy(), obs["dexrep_partial"][:, 3 * n : 4 * n].numpy()
        assert ((d_part >= 0) & (d_part <= 1)).all(), where
        tol = (3 * 0.002 + 0.005) / cfg.sigma_max
        assert (d_part >= d_full - tol).all(), (where, (d_full - d_part).max())
        occ = obs["dexrep_partial"][:, 4 * n :].numpy()
        assert set(np.unique(occ)) <= {0.0, 1.0} and occ.sum() <= counts.sum(), where
        assert (obs["dexrep_partial"] != obs["dexrep"]).any(), where  # a partial view, not the full cloud
        changed |= bool((obs["dexrep_partial"] != first).any())
    assert changed, "the partial features never changed while the hand and object moved"
    assert set(env.observation_slices()) >= {"surface_partial", "occupancy_partial", "localgeo_partial"}


def test_a_reset_makes_the_cameras_forget_their_encoder_pass(env, monkeypatch):
    """With camera.localgeo_every > 1 an env's Local-Geo comes from the encoder's last pass over its partial cloud
    (CameraDexRep.forget; its numbers are tested in test_camera.py): the envs that reset are forgotten, the others
    kept."""
    cam = env.cameras[env.scene.hands[0].name]
    calls = []
    monkeypatch.setattr(cam, "forget", lambda mask: calls.append(mask.clone()))
    mask = torch.tensor([False, True])
    env._reset_envs(mask)
    assert len(calls) == 1 and torch.equal(calls[0], mask)


@pytest.mark.parametrize(
    "sets,match",
    [
        (["env.camera.localgeo=dense"], "camera.localgeo='dense'; use one of ('cached', 'partial')"),
        (["env.localgeo_mode=per_step"], "set env.localgeo_mode=cached or env.camera.localgeo=partial"),
        (["env.camera.fovy=200.0"], "fovy_deg must lie in (0, 180)"),
        (["env.camera.localgeo_every=0"], "camera.localgeo_every=0; use a whole number >= 1"),
        (["env.camera.localgeo_every=4"], "set env.camera.localgeo=partial too"),
        (
            ["env.camera.localgeo=partial", "env.camera.localgeo_every=4", "env.step_graph=True"],
            "set env.step_graph=False",
        ),
    ],
)
def test_bad_camera_settings_are_one_line_errors_before_the_scene(sets, match):
    spec = get_task("reorient")
    cfg = spec.env_cfg()
    cfg.device, cfg.num_envs, cfg.obs, cfg.objects = "cpu", 2, "dexrep_partial", OBJECTS
    cfg = run.apply_overrides(run.RunCfg(env=cfg, agent=None), sets).env
    with pytest.raises(ValueError) as e:
        spec.env(cfg, verbose=False)
    assert match in str(e.value) and "\n" not in str(e.value)


@pytest.fixture(scope="module")
def distilled(tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    common = ["--task", "reorient", "--device", "cpu", "--num_envs", "2", "--max_iterations", "1", "--set",
              f"env.objects={OBJECTS!r}", "agent.num_steps_per_env=4"]  # fmt: skip
    run.main([*common, "--obs", "dexrep", "--log_dir", str(root / "teacher")])
    teacher = root / "teacher" / "model_0.pt"
    run.main([*common, *SMALL_CAMERA, "agent.algorithm.gradient_length=2", "--obs", "dexrep_partial",
              "--teacher", str(teacher), "--log_dir", str(root / "student")])  # fmt: skip
    return root, common, teacher, root / "student" / "model_0.pt"


def test_distillation_writes_a_student_checkpoint_with_the_teacher_unchanged(distilled):
    root, _, teacher, student = distilled
    saved, taught = torch.load(student, weights_only=False), torch.load(teacher, weights_only=False)
    assert set(saved) >= {"student_state_dict", "teacher_state_dict", "optimizer_state_dict"}
    # the teacher's weights and observation normaliser as trained, never updated by the distillation
    assert saved["teacher_state_dict"].keys() == taught["actor_state_dict"].keys()
    for k, v in taught["actor_state_dict"].items():
        torch.testing.assert_close(saved["teacher_state_dict"][k], v, rtol=0, atol=0, msg=k)
    assert "encoders.dexrep_partial.linear.weight" in saved["student_state_dict"]
    assert saved["student_state_dict"]["obs_normalizer.count"] == 2 * 4  # its rollout: 2 envs x 4 steps
    cfg = json.loads((root / "student" / "run_config.json").read_text())
    assert cfg["obs"] == "dexrep_partial" and cfg["teacher"]["checkpoint"] == str(teacher.resolve())
    assert cfg["agent"]["class_name"] == "DistillationRunner"
    assert cfg["agent"]["teacher"] == json.loads((root / "teacher" / "run_config.json").read_text())["agent"]["actor"]
    assert (root / "student" / "exported" / "policy.pt").is_file()  # checked against the live student


def test_the_student_is_what_eval_loads_and_evaluates(distilled, env, tmp_path):
    root, _, _, student = distilled
    run_config = json.loads((root / "student" / "run_config.json").read_text())
    policy = eval_script.load_policy(env, run_config, str(student), "cpu")
    saved = torch.load(student, weights_only=False)["student_state_dict"]
    assert policy.obs_groups == ["prop", "dexrep_partial", "localgeo_partial"]
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(v, saved[k], rtol=0, atol=0, msg=k)
    eval_script.main(["--checkpoint", str(student), "--episodes_per_object", "1", "--splits", "test", "--device",
                      "cpu", "--out", str(tmp_path), "--set", "env.episode_length=3"])  # fmt: skip
    results = json.loads((tmp_path / "eval.json").read_text())
    summary = results["splits"]["test"]["summary"]
    assert results["obs"] == "dexrep_partial" and summary["episodes"] == summary["objects"] > 0
    assert np.isfinite(summary["mean_return"]) and summary["mean_episode_steps"] <= 3


def test_bad_teachers_are_one_line_errors(distilled, tmp_path, capsys):
    root, common, teacher, student = distilled
    partial = [*common, *SMALL_CAMERA, "--obs", "dexrep_partial"]
    one_line_error(capsys, run.main, partial, "trains a student by distillation; pass --teacher RUN/model_N.pt")
    one_line_error(
        capsys,
        run.main,
        [*common, "--obs", "dexrep", "--teacher", str(teacher)],
        "--teacher: --obs dexrep trains no student; task 'reorient' distils into ['dexrep_partial']",
    )
    one_line_error(capsys, run.main, [*partial, "--teacher", str(student)], "not a PPO run")
    one_line_error(
        capsys,
        run.main,
        [*common, "env.dexrep.sigma_max=0.2", *partial[len(common) :], "--teacher", str(teacher)],
        "trained with env.dexrep=",
    )
    # a teacher of other groups (a Base policy's run config beside the same weights)
    other = tmp_path / "base"
    other.mkdir()
    (other / "model_0.pt").write_bytes(teacher.read_bytes())
    cfg = json.loads((teacher.parent / "run_config.json").read_text())
    cfg["obs"], cfg["agent"]["obs_groups"] = "base", {"actor": ["prop"], "critic": ["prop"]}
    (other / "run_config.json").write_text(json.dumps(cfg))
    one_line_error(
        capsys,
        run.main,
        [*partial, "--teacher", str(other / "model_0.pt")],
        "its actor saw ['prop'] (--obs base); --obs dexrep_partial distils a teacher of ['prop', 'dexrep'",
    )

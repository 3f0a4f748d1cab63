"""train/run.py, train/eval.py and train/plot_curves.py end to end on the CPU (the CI smoke run)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from dexrep_warp import localgeo as lg
from dexrep_warp.assets import manifest as mf

TRAIN = Path(__file__).resolve().parents[1] / "train"
sys.path.insert(0, str(TRAIN))

import eval as eval_script  # noqa: E402
import plot_curves  # noqa: E402
import run  # noqa: E402

OBJECTS = "objects=('009_gelatin_box', '013_apple')"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    torch.manual_seed(0)
    encoder = root / "encoder.pt"
    lg.save_encoder(encoder, lg.PointNetEncoder())
    log_dir = root / "run"
    # the CPU smoke command: fewer envs than train objects, so the first four objects
    run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--max_iterations", "2", "--log_dir",
              str(log_dir), "--set", f"localgeo_encoder='{encoder}'", "--video", "--video_interval", "8",
              "--video_length", "5"])  # fmt: skip
    return log_dir, encoder


def test_run_writes_checkpoints_logs_and_checked_exports(trained):
    log_dir, _ = trained
    assert (log_dir / "model_1.pt").is_file()
    assert list(log_dir.glob("events.out.tfevents.*"))
    assert (log_dir / "exported" / "policy.pt").is_file()
    assert (log_dir / "exported" / "policy.onnx").is_file()  # and checked against the live policy (run.check_onnx)
    cfg = json.loads((log_dir / "run_config.json").read_text())
    assert cfg["obs"] == "dexrep" and cfg["env"]["num_envs"] == 4
    assert cfg["env"]["objects"] == mf.split_objects("reorient", "train")[:4]
    # --video: 2 iterations x 8 steps, a video started every 8 steps, 5 steps each, a frame every other step
    videos = sorted(p.name for p in (log_dir / "videos").iterdir())
    assert videos == ["iteration_0.gif", "iteration_1.gif"]
    with Image.open(log_dir / "videos" / "iteration_1.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (400, 400)


def test_resume_continues_and_refuses_another_configuration(trained):
    log_dir, encoder = trained
    common = ["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--set", OBJECTS,
              f"localgeo_encoder='{encoder}'"]  # fmt: skip
    with pytest.raises(SystemExit, match="trained with obs='dexrep'"):
        run.main([*common, "--obs", "base", "--resume", str(log_dir / "model_1.pt"), "--log_dir", str(log_dir)])
    with pytest.raises(SystemExit, match="trained with env.localgeo_mode='cached'"):
        run.main([*common, "--localgeo_mode", "per_step", "--resume", str(log_dir / "model_1.pt")])
    run.main([*common, "--max_iterations", "3", "--resume", str(log_dir / "model_1.pt"), "--log_dir", str(log_dir)])
    assert (log_dir / "model_2.pt").is_file()  # iteration 2 follows the resumed iteration 1


def test_resume_from_a_slim_copy(trained, tmp_path, capsys):
    """A copy without the optimizer state (the form runs are kept in the repo) resumes with the same weights."""
    import slim_checkpoint

    log_dir, encoder = trained
    slim_checkpoint.main([str(log_dir / "model_1.pt"), str(tmp_path / "slim")])
    full = torch.load(log_dir / "model_1.pt", weights_only=False)
    slim = torch.load(tmp_path / "slim" / "model_1.pt", weights_only=False)
    assert "optimizer_state_dict" in full and "optimizer_state_dict" not in slim
    for key in ("actor_state_dict", "critic_state_dict"):
        assert all(torch.equal(full[key][k], slim[key][k]) for k in full[key])
    assert (tmp_path / "slim" / "run_config.json").is_file() and list((tmp_path / "slim").glob("events.out.*"))
    _, resumes_before = plot_curves.read_run(tmp_path / "slim")
    resume = str(tmp_path / "slim" / "model_1.pt")
    run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--set", OBJECTS,
              f"localgeo_encoder='{encoder}'", "--max_iterations", "3", "--resume", resume,
              "--log_dir", str(tmp_path / "slim")])  # fmt: skip
    assert "Adam starts afresh" in capsys.readouterr().out
    assert (tmp_path / "slim" / "model_2.pt").is_file()
    # the continued curve, one point per iteration, and one more resume, marked at iteration 2 (after model_1)
    cfg = json.loads((tmp_path / "slim" / "run_config.json").read_text())
    per_iteration = cfg["env"]["num_envs"] * cfg["train"]["num_steps_per_env"]
    curves, resumes = plot_curves.read_run(tmp_path / "slim")
    steps = curves["mean rotation distance to goal (rad)"][0]  # logged every iteration (no episode need end)
    assert steps == [per_iteration * (i + 1) for i in range(3)]
    assert resumes[:-1] == resumes_before and resumes[-1] == 3 * per_iteration
    # keeping the continued run again replaces the earlier copy
    slim_checkpoint.main([str(tmp_path / "slim" / "model_2.pt"), str(tmp_path / "kept")])
    slim_checkpoint.main([str(log_dir / "model_1.pt"), str(tmp_path / "kept")])
    assert [p.name for p in (tmp_path / "kept").glob("model_*.pt")] == ["model_1.pt"]


def test_other_localgeo_weights_are_refused(trained, tmp_path):
    """The same weights path with other contents (e.g. a re-trained shipped encoder) changes the observations."""
    log_dir, encoder = trained
    cfg = json.loads((log_dir / "run_config.json").read_text())
    assert cfg["localgeo_encoder_sha256"] == lg.encoder_digest(encoder)
    other = tmp_path / "run"
    other.mkdir()
    (other / "model_1.pt").write_bytes((log_dir / "model_1.pt").read_bytes())
    (other / "run_config.json").write_text(json.dumps({**cfg, "localgeo_encoder_sha256": "0" * 16}))
    with pytest.raises(SystemExit, match="trained with localgeo_encoder_sha256='0000000000000000'"):
        run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--set", OBJECTS,
                  f"localgeo_encoder='{encoder}'", "--resume", str(other / "model_1.pt")])  # fmt: skip
    with pytest.raises(SystemExit, match="trained with Local-Geo weights sha256 0000000000000000"):
        eval_script.main(["--checkpoint", str(other / "model_1.pt"), "--device", "cpu", "--splits", "test"])


def test_onnx_check_catches_a_different_policy(trained):
    """run.check_onnx against the TorchScript export (an independent path to the same policy), then a perturbed one."""
    log_dir, _ = trained
    x = torch.randn(3, 2571)
    with torch.no_grad():
        live = torch.jit.load(str(log_dir / "exported" / "policy.pt"))(x)
    onnx = log_dir / "exported" / "policy.onnx"
    assert "max |onnx - live|" in run.check_onnx(onnx, x, live)
    with pytest.raises(RuntimeError, match="exported ONNX policy differs"):
        run.check_onnx(onnx, x, live + 1e-3)


def test_isaaclab_preset_trains_with_its_settings(tmp_path):
    """The second PPO preset runs end to end: 16 steps per iteration, running observation normalisation fed by
    the rollouts, a four-layer MLP; an unknown preset is a clear error."""
    log_dir = tmp_path / "run"
    run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--obs", "base", "--preset", "isaaclab",
              "--max_iterations", "1", "--log_dir", str(log_dir), "--set", OBJECTS])  # fmt: skip
    cfg = json.loads((log_dir / "run_config.json").read_text())
    assert cfg["preset"] == "isaaclab" and cfg["train"]["num_steps_per_env"] == 16
    actor = torch.load(log_dir / "model_0.pt", weights_only=False)["actor_state_dict"]
    assert actor["obs_normalizer.count"].item() == 16 * 4  # one iteration's rollout
    assert actor["mlp.6.weight"].shape == (128, 256)  # [512, 512, 256, 128]
    with pytest.raises(ValueError, match="unknown PPO preset 'fast'"):
        run.main(["--task", "reorient", "--device", "cpu", "--preset", "fast"])


def test_unknown_task_and_override_are_clear_errors():
    with pytest.raises(ValueError, match="unknown task 'juggle'"):
        run.main(["--task", "juggle", "--device", "cpu"])
    with pytest.raises(SystemExit, match="unknown field 'nconmx'"):
        run.main(["--task", "reorient", "--device", "cpu", "--set", "scene.solver.nconmx=5"])
    with pytest.raises(SystemExit, match="--video needs --video_envs >= 1 and 1 <= --video_length <= --video_interval"):
        run.main(["--task", "reorient", "--device", "cpu", "--video", "--video_length", "3000"])
    with pytest.raises(SystemExit, match="--video_envs 0: the video needs at least one env"):
        eval_script.main(["--checkpoint", "none.pt", "--video", "--video_envs", "0"])
    with pytest.raises(SystemExit, match="--shuffle localgoe: unknown; use some of prop,surface,occupancy,localgeo"):
        eval_script.main(["--checkpoint", "none.pt", "--shuffle", "surface,localgoe"])


def test_shuffle_gives_each_env_the_previous_envs_features_and_nothing_else(rng):
    from tensordict import TensorDict

    groups = {"prop": rng.normal(size=(5, 7)), "dexrep": rng.normal(size=(5, 9))}
    obs = TensorDict({k: torch.tensor(v, dtype=torch.float32) for k, v in groups.items()}, batch_size=[5])
    before = obs.clone()
    slices = {"prop": ("prop", slice(None)), "surface": ("dexrep", slice(0, 4)),
              "occupancy": ("dexrep", slice(4, None))}  # fmt: skip
    out = eval_script.shuffle_features(obs, eval_script.feature_cuts(slices, ["occupancy"]))
    e = np.arange(5)
    np.testing.assert_array_equal(out["dexrep"][:, 4:].numpy(), before["dexrep"][e - 1, 4:].numpy())
    np.testing.assert_array_equal(out["dexrep"][:, :4].numpy(), before["dexrep"][:, :4].numpy())
    np.testing.assert_array_equal(out["prop"].numpy(), before["prop"].numpy())
    with pytest.raises(SystemExit, match="--shuffle localgeo: not in this policy's observation; use some of prop,"):
        eval_script.feature_cuts(slices, ["surface", "localgeo"])


def test_eval_and_curves(trained, tmp_path, capsys):
    log_dir, _ = trained
    eval_script.main(["--checkpoint", str(log_dir / "model_1.pt"), "--episodes_per_object", "1", "--splits", "test",
                      "--device", "cpu", "--out", str(tmp_path), "--video", "--video_envs", "2",
                      "--set", "episode_length=20"])  # fmt: skip
    result = json.loads((tmp_path / "eval.json").read_text())
    summary = result["splits"]["test"]["summary"]
    assert summary["objects"] == 12 and summary["episodes"] == 12
    assert 0.0 <= summary["success_rate"] <= 1.0
    # a final-pose success counts as a goal reached; reaching one is at most the goals per episode
    assert summary["success_rate"] <= summary["goal_reached_rate"] <= summary["successes_per_episode"]
    # 20-step episodes: one that did not fall ran to the timeout (a fall or an unstable reset ends it sooner)
    rows = result["splits"]["test"]["objects"]
    assert all(1 <= o["mean_episode_steps"] <= 20 for o in rows)
    assert all(o["mean_episode_steps"] == 20 for o in rows if o["fall_rate"] == 0)
    assert result["shuffled"] == [] and result["seed"] == 1000
    assert result["host"]["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    # observation digests after reset and after steps 1 and 10 (the 20-step episodes end before step 100), per group
    digests = result["splits"]["test"]["summary"]["obs_sha256"]
    assert list(digests) == ["0", "1", "10"] and all(set(d) == {"prop", "dexrep", "localgeo"} for d in digests.values())
    assert digests["0"]["prop"] != digests["1"]["prop"] != digests["10"]["prop"]  # the state moves
    # the env is the training one (its encoder, from run_config.json), one episode per object of the split
    assert [o["episodes"] for o in result["splits"]["test"]["objects"]] == [1] * 12
    assert "| test | 12 | 12 |" in (tmp_path / "eval.md").read_text()
    # the video: envs 0 and 1 rendered by MuJoCo side by side (280 px each) every other control step (21 steps ->
    # 11 frames), objects (orange) and goal ghosts (translucent green over the grey floor) in view
    with Image.open(tmp_path / "rollout_test.gif") as gif:
        assert gif.n_frames == 11 and gif.size == (560, 280)
        rgb = np.asarray(gif.convert("RGB"), dtype=np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert ((r > 180) & (g > 90) & (g < 170) & (b < 90)).sum() > 500  # the object
    assert ((g > r + 40) & (g > b + 40)).sum() > 200  # the goal
    plot_curves.main([str(log_dir), "--out", str(tmp_path / "curves.png")])
    assert (tmp_path / "curves.png").stat().st_size > 1000
    with pytest.raises(SystemExit, match="--max_x 0: give a positive number of env steps or minutes"):
        plot_curves.main([str(log_dir), "--max_x", "0"])
    with pytest.raises(SystemExit, match="--at '50,0': give comma-separated positive numbers"):
        plot_curves.main([str(log_dir), "--at", "50,0"])
    # the table at budgets: the mean of the points up to each, "–" past the run's end
    cfg = json.loads((log_dir / "run_config.json").read_text())
    per_iteration = cfg["env"]["num_envs"] * cfg["train"]["num_steps_per_env"]
    curves, _ = plot_curves.read_run(log_dir)
    steps, theta = curves["mean rotation distance to goal (rad)"]
    assert steps[0] == per_iteration  # (the resume test may have added iterations to this run)
    capsys.readouterr()
    plot_curves.main([str(log_dir), "--out", str(tmp_path / "c.png"), "--at", f"{per_iteration / 1e6},1e6"])
    table = [r for r in capsys.readouterr().out.splitlines() if r.startswith("|")]
    rows = [r.strip("| ").split(" | ") for r in table[2:]]  # after the header and its rule
    column = 2 + list(plot_curves.TAGS).index("mean rotation distance to goal (rad)")
    assert [r[1] for r in rows] == [f"{per_iteration / 1e6:g}", "1e+06"]
    assert float(rows[0][column]) == pytest.approx(theta[0], abs=5e-4)  # one point up to the first budget
    assert rows[1][2:] == ["–"] * len(plot_curves.TAGS)  # the run never got that far
    # minutes: training wall-clock from the first logged iteration, so it starts at 0 and grows
    minutes, _ = plot_curves.read_run(log_dir, "minutes")
    xs = minutes["mean rotation distance to goal (rad)"][0]
    assert xs[0] == 0.0 and xs[1] > 0.0

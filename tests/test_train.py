"""train/run.py, train/eval.py, train/plot_curves.py and train/slim_checkpoint.py end to end on the CPU."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import one_line_error
from PIL import Image

from dexrep_warp import localgeo as lg
from dexrep_warp.assets import manifest as mf
from dexrep_warp.runs import RunError, read_checkpoint
from dexrep_warp.tasks import agents

TRAIN = Path(__file__).resolve().parents[1] / "train"
sys.path.insert(0, str(TRAIN))

import eval as eval_script  # noqa: E402
import plot_curves  # noqa: E402
import run  # noqa: E402
import slim_checkpoint  # noqa: E402

OBJECTS = "env.objects=('009_gelatin_box', '013_apple')"


def run_dirs(root: Path, task: str = "reorient") -> list[Path]:
    return sorted(p for p in (root / task).iterdir() if p.is_dir() and p.name != "eval")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    torch.manual_seed(0)
    encoder = root / "encoder.pt"
    lg.save_encoder(encoder, lg.PointNetEncoder())
    logs = root / "logs"
    # the CPU smoke command: fewer envs than train objects, so the first four objects
    run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--max_iterations", "2", "--log_root",
              str(logs), "--set", f"env.localgeo_encoder='{encoder}'", "--video", "--video_interval", "16",
              "--video_length", "5"])  # fmt: skip
    (log_dir,) = run_dirs(logs)
    return log_dir, encoder, logs


def common(encoder, *more):
    return ["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--set", OBJECTS,
            f"env.localgeo_encoder='{encoder}'", *more]  # fmt: skip


def test_run_writes_its_own_folder_checkpoints_logs_videos_and_checked_exports(trained):
    log_dir, encoder, _ = trained
    assert log_dir.name.endswith("_dexrep_seed0") and log_dir.name[:4].isdigit()  # <date>_<time>_<obs>_seed<seed>
    assert (log_dir / "model_1.pt").is_file() and not list(log_dir.glob("*.tmp"))
    assert list(log_dir.glob("events.out.tfevents.*"))
    assert (log_dir / "exported" / "policy.pt").is_file()
    assert (log_dir / "exported" / "policy.onnx").is_file()  # and checked against the live policy (run.check_onnx)
    cfg = json.loads((log_dir / "run_config.json").read_text())
    assert (cfg["task"], cfg["hand"], cfg["obs"], cfg["preset"]) == ("reorient", "shadow", "dexrep", "tuned")
    assert cfg["env"]["num_envs"] == 4 and cfg["env"]["objects"] == mf.split_objects("reorient", "train")[:4]
    assert cfg["agent"]["num_steps_per_env"] == 16 and cfg["resumed_from"] is None
    assert cfg["agent"]["algorithm"]["use_clipped_value_loss"] is False  # the default preset, tuned
    assert cfg["localgeo_encoder_sha256"] == lg.encoder_digest(encoder)
    # --video: 2 iterations x 16 steps, a video started every 16 steps, 5 steps each, a frame every other step
    videos = sorted(p.name for p in (log_dir / "videos").iterdir())
    assert videos == ["iteration_0.gif", "iteration_0.mp4", "iteration_1.gif", "iteration_1.mp4"]
    with Image.open(log_dir / "videos" / "iteration_1.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (400, 400)
    import imageio.v3 as iio

    frames = iio.imread(log_dir / "videos" / "iteration_1.mp4")
    assert frames.shape == (3, 400, 400, 3) and frames.std() > 1.0


def test_resume_continues_in_a_new_folder_and_refuses_another_configuration(trained, capsys):
    log_dir, encoder, logs = trained
    ckpt = str(log_dir / "model_1.pt")
    before = sorted(p.name for p in log_dir.iterdir())
    one_line_error(capsys, run.main, common(encoder, "--obs", "base", "--resume", ckpt), "trained with obs='dexrep'")
    one_line_error(capsys, run.main, common(encoder, "--localgeo_mode", "per_step", "--resume", ckpt),
                   "trained with env.localgeo_mode='cached'")  # fmt: skip
    one_line_error(capsys, run.main, common(encoder, "--preset", "paper", "--resume", ckpt), "trained with preset=")
    run.main(common(encoder, "--max_iterations", "1", "--resume", ckpt, "--log_root", str(logs), "--run_name", "more"))
    resumed = [d for d in run_dirs(logs) if d.name.endswith("_more")]
    assert len(resumed) == 1 and (resumed[0] / "model_2.pt").is_file()  # iteration 2 follows the resumed 1
    cfg = json.loads((resumed[0] / "run_config.json").read_text())
    assert cfg["resumed_from"] == {"checkpoint": str(Path(ckpt).resolve()), "iteration": 1}
    assert sorted(p.name for p in log_dir.iterdir()) == before  # the resumed run's folder is untouched


def test_resume_from_a_slim_copy_and_the_joined_curve(trained, tmp_path, capsys):
    """A copy without the optimizer state resumes with the same weights; the curves of the two folders join."""
    log_dir, encoder, _ = trained
    slim_checkpoint.main([str(log_dir / "model_1.pt"), str(tmp_path / "slim")])
    full = torch.load(log_dir / "model_1.pt", weights_only=False)
    slim = torch.load(tmp_path / "slim" / "model_1.pt", weights_only=False)
    assert "optimizer_state_dict" in full and "optimizer_state_dict" not in slim
    for key in ("actor_state_dict", "critic_state_dict"):
        assert all(torch.equal(full[key][k], slim[key][k]) for k in full[key])
    assert (tmp_path / "slim" / "run_config.json").is_file() and list((tmp_path / "slim").glob("events.out.*"))
    capsys.readouterr()
    run.main(common(encoder, "--max_iterations", "1", "--resume", str(tmp_path / "slim" / "model_1.pt"),
                    "--log_dir", str(tmp_path / "next")))  # fmt: skip
    assert "Adam starts afresh" in capsys.readouterr().out
    assert (tmp_path / "next" / "model_2.pt").is_file()
    # the joined curve: the slim copy's two iterations and the resumed one, a resume marked before iteration 2
    cfg = json.loads((tmp_path / "next" / "run_config.json").read_text())
    per_iteration = cfg["env"]["num_envs"] * cfg["agent"]["num_steps_per_env"]
    assert plot_curves.run_segments(tmp_path / "next") == [tmp_path / "slim", tmp_path / "next"]
    curves, resumes = plot_curves.read_run(tmp_path / "next")
    steps = curves["mean rotation distance to goal (rad)"][0]  # logged every iteration (no episode need end)
    assert steps == [per_iteration * (i + 1) for i in range(3)]
    assert resumes[-1] == 3 * per_iteration
    # a copy of the same run joins the folder; another run's folder is refused
    slim_checkpoint.main([str(log_dir / "model_0.pt"), str(tmp_path / "slim")])
    assert sorted(p.name for p in (tmp_path / "slim").glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    one_line_error(capsys, slim_checkpoint.main, [str(tmp_path / "next" / "model_2.pt"), str(tmp_path / "slim")],
                   "holds another run")  # fmt: skip


def test_other_localgeo_weights_are_refused(trained, tmp_path, capsys):
    """The same weights path with other contents (e.g. a re-trained shipped encoder) changes the observations."""
    log_dir, encoder, _ = trained
    cfg = json.loads((log_dir / "run_config.json").read_text())
    other = tmp_path / "run"
    other.mkdir()
    (other / "model_1.pt").write_bytes((log_dir / "model_1.pt").read_bytes())
    (other / "run_config.json").write_text(json.dumps({**cfg, "localgeo_encoder_sha256": "0" * 16}))
    one_line_error(capsys, run.main, common(encoder, "--resume", str(other / "model_1.pt")),
                   "trained with localgeo_encoder_sha256='0000000000000000'")  # fmt: skip


def test_onnx_check_catches_a_different_policy(trained):
    """run.check_onnx against the TorchScript export (an independent path to the same policy), then a perturbed one."""
    log_dir, _, _ = trained
    x = torch.randn(3, 2571)
    with torch.no_grad():
        live = torch.jit.load(str(log_dir / "exported" / "policy.pt"))(x)
    onnx = log_dir / "exported" / "policy.onnx"
    assert "max |onnx - live|" in run.check_onnx(onnx, x, live)
    with pytest.raises(RuntimeError, match="exported ONNX policy differs"):
        run.check_onnx(onnx, x, live + 1e-3)


def test_tuned_preset_is_isaaclab_with_the_authors_value_loss():
    groups = ("prop", "dexrep", "localgeo")
    tuned, isaaclab = (dataclasses.asdict(agents.ppo(p, groups)) for p in ("tuned", "isaaclab"))
    assert (tuned["algorithm"].pop("use_clipped_value_loss"), tuned["algorithm"].pop("value_loss_coef")) == (False, 2.0)
    isaaclab_value = (isaaclab["algorithm"].pop("use_clipped_value_loss"), isaaclab["algorithm"].pop("value_loss_coef"))
    assert isaaclab_value == (True, 1.0)
    assert tuned == isaaclab


def test_paper_preset_and_agent_overrides_train_with_their_settings(tmp_path, capsys):
    """The authors' preset end to end (8 steps per iteration, no observation normalisation, MLP [512, 512, 128]), with
    --set agent.<field> reaching the algorithm and the models, and env.time_parts printing where the time went."""
    run.main(["--task", "reorient", "--device", "cpu", "--num_envs", "4", "--obs", "base", "--preset", "paper",
              "--max_iterations", "1", "--log_dir", str(tmp_path / "run"), "--set", OBJECTS, "env.time_parts=True",
              "agent.algorithm.entropy_coef=0.01", "agent.actor.hidden_dims=(64,32)"])  # fmt: skip
    parts = [line for line in capsys.readouterr().out.splitlines() if line.startswith("parts ")]
    assert len(parts) == 1 and "| ms per step: actions " in parts[0] and "between steps" in parts[0], parts
    cfg = json.loads((tmp_path / "run" / "run_config.json").read_text())
    assert cfg["preset"] == "paper" and cfg["agent"]["num_steps_per_env"] == 8
    assert cfg["agent"]["algorithm"]["entropy_coef"] == 0.01 and cfg["agent"]["algorithm"]["gamma"] == 0.96
    actor = torch.load(tmp_path / "run" / "model_0.pt", weights_only=False)["actor_state_dict"]
    assert actor["mlp.0.weight"].shape == (64, 128) and actor["mlp.2.weight"].shape == (32, 64)
    critic = torch.load(tmp_path / "run" / "model_0.pt", weights_only=False)["critic_state_dict"]
    assert critic["mlp.4.weight"].shape == (128, 512)  # [512, 512, 128]
    assert not any(k.startswith("obs_normalizer") for k in actor)  # isaaclab's has obs_normalizer._mean, ...


def test_two_runs_of_one_name_are_both_kept(tmp_path):
    argv = ["--task", "reorient", "--device", "cpu", "--num_envs", "2", "--obs", "base", "--max_iterations", "1",
            "--log_root", str(tmp_path), "--run_name", "same", "--set", OBJECTS]  # fmt: skip
    run.main(argv)
    run.main(argv)
    dirs = run_dirs(tmp_path)
    assert len(dirs) == 2 and all(d.name.endswith("_base_seed0_same") or d.name.endswith("_same_2") for d in dirs)
    for d in dirs:
        assert (d / "run_config.json").is_file() and (d / "model_0.pt").is_file()
        assert len(list(d.glob("events.out.tfevents.*"))) == 1


_SAVER = """
import sys, torch
from dexrep_warp.runs import AtomicSaves
class Logger:
    def save_model(self, path, it): pass
class Alg:
    def save(self): return {"actor_state_dict": {"w": torch.randn(4_000_000)}}
class Runner(AtomicSaves):
    alg, logger, current_learning_iteration = Alg(), Logger(), 0
r = Runner()
print("saving", flush=True)
for k in range(1000):
    r.save(f"{sys.argv[1]}/model_{k % 3}.pt")
"""


def test_a_killed_save_never_leaves_a_truncated_checkpoint(tmp_path):
    """kill -9 during AtomicSaves.save (16 MB checkpoints back to back): every model_*.pt left is whole."""
    child = subprocess.Popen([sys.executable, "-c", _SAVER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "saving"
    deadline = time.time() + 60
    while len(list(tmp_path.glob("model_*.pt"))) < 2 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.13)  # somewhere inside a save
    child.kill()
    child.wait()
    kept = list(tmp_path.glob("model_*.pt"))
    assert len(kept) >= 2
    for p in kept:
        assert read_checkpoint(p, "--resume")["actor_state_dict"]["w"].numel() == 4_000_000
    truncated = tmp_path / "model_9.pt"
    truncated.write_bytes(kept[0].read_bytes()[:1000])
    with pytest.raises(RunError, match=r"--resume .*model_9.pt: not a readable checkpoint"):
        read_checkpoint(truncated, "--resume")


def test_bad_input_is_a_one_line_error_before_anything_is_built(trained, tmp_path, capsys):
    log_dir, encoder, _ = trained
    ckpt = str(log_dir / "model_1.pt")
    junk = tmp_path / "model_7.pt"
    junk.write_bytes(b"\0" * 10)
    (tmp_path / "run_config.json").write_text((log_dir / "run_config.json").read_text())
    cpu = ["--device", "cpu"]
    table = [
        (run.main, ["--task", "juggle", *cpu], "unknown task 'juggle'"),
        (run.main, ["--preset", "fast", *cpu], "--preset fast: task 'reorient' has ['tuned', 'isaaclab', 'paper']"),
        (
            run.main,
            ["--obs", "everything", *cpu],
            "--obs everything: task 'reorient' has ['dexrep', 'base', 'dexrep_partial']",
        ),
        (run.main, ["--hand", "robotiq", *cpu], "--hand robotiq: task 'reorient' has ['shadow', 'allegro']"),
        (run.main, ["--num_envs", "-5", *cpu], "--num_envs -5: give at least 1 env"),
        (run.main, ["--num_envs", "0", *cpu], "--num_envs 0: give at least 1 env"),
        (run.main, ["--max_iterations", "0", *cpu], "--max_iterations 0: give at least 1"),
        (run.main, ["--minutes", "-1", *cpu], "--minutes -1.0: give a positive number"),
        (run.main, ["--device", "tpu"], "--device tpu: use cpu or cuda:N"),
        (run.main, ["--set", "scene.solver.nconmax=5", *cpu], "keys start with env. or agent."),
        (run.main, ["--set", "env.scene.solver.nconmx=5", *cpu], "SolverCfg (env.scene.solver) has no field 'nconmx'"),
        (run.main, ["--set", "env.reward.dist_scale=far", *cpu], "env.reward.dist_scale: 'far' is not a number"),
        (run.main, ["--set", "env.scene.solver.nconmax=1.5", *cpu], "env.scene.solver.nconmax: 1.5 is not an int"),
        (run.main, ["--set", "env.scene.spawn_offset=(0,1)", *cpu], "has 2 items, the field takes 3"),
        (run.main, ["--set", "env.scene=3", *cpu], "env.scene is a group of settings"),
        (run.main, ["--set", "agent.algorithm.gamma=high", *cpu], "agent.algorithm.gamma: 'high' is not a number"),
        (run.main, ["--set", "env.obs=all", *cpu], "env.obs='all': task 'reorient' has"),
        (run.main, ["--video", "--video_length", "3000", *cpu], "--video needs --video_envs >= 1"),
        (run.main, ["--resume", str(tmp_path / "none.pt"), *cpu], "no such checkpoint"),
        (run.main, ["--resume", str(junk), *cpu], "not a readable checkpoint"),
        (run.main, ["--log_dir", str(log_dir), *cpu], "holds another run"),
        (eval_script.main, ["--checkpoint", str(tmp_path / "none.pt")], "no such checkpoint"),
        (eval_script.main, ["--checkpoint", str(junk)], "not a readable checkpoint"),
        (eval_script.main, ["--checkpoint", ckpt, "--splits", "val"], "--splits val: task 'reorient' has the splits"),
        (eval_script.main, ["--checkpoint", ckpt, "--episodes_per_object", "0"], "--episodes_per_object 0"),
        (eval_script.main, ["--checkpoint", ckpt, "--video", "--video_envs", "0"], "--video_envs 0"),
        (eval_script.main, ["--checkpoint", ckpt, "--shuffle", "surface,localgoe"], "--shuffle localgoe: unknown"),
        (eval_script.main, ["--checkpoint", ckpt, "--set", "agent.x=1"], "eval.py changes the env only"),
        (plot_curves.main, [str(tmp_path / "missing")], "not a run folder"),
        (plot_curves.main, [str(log_dir), "--max_x", "0"], "--max_x 0: give a positive number"),
        (plot_curves.main, [str(log_dir), "--at", "50,0"], "--at '50,0': give comma-separated positive numbers"),
        (slim_checkpoint.main, [str(junk), str(tmp_path / "x")], "not a readable checkpoint"),
    ]
    if not torch.cuda.is_available():
        table += [
            (run.main, ["--device", "cuda:0"], "--device cuda:0: torch finds no CUDA device here"),
            (eval_script.main, ["--checkpoint", ckpt, "--device", "cuda:0"], "torch finds no CUDA device"),
        ]
    for fn, argv, match in table:
        one_line_error(capsys, fn, argv, match)
    assert not (tmp_path / "x").exists()


def test_bad_input_from_the_command_line_is_one_line_without_a_traceback(tmp_path):
    """The real entry points: exit code 2, one line on stderr."""
    for script, argv in [("run.py", ["--task", "juggle"]), ("eval.py", ["--checkpoint", str(tmp_path / "x.pt")]),
                         ("plot_curves.py", [str(tmp_path)])]:  # fmt: skip
        out = subprocess.run([sys.executable, str(TRAIN / script), *argv], capture_output=True, text=True)
        err = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(err) == 1 and "Traceback" not in out.stderr, (script, out.stderr)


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
    with pytest.raises(ValueError, match="--shuffle localgeo: not in this policy's observation; use some of prop,"):
        eval_script.feature_cuts(slices, ["surface", "localgeo"])


def test_eval_and_curves(trained, tmp_path, capsys):
    log_dir, _, logs = trained
    eval_script.main(["--checkpoint", str(log_dir / "model_1.pt"), "--episodes_per_object", "1", "--splits", "test",
                      "--device", "cpu", "--log_root", str(logs), "--video", "--video_envs", "2",
                      "--set", "env.episode_length=20"])  # fmt: skip
    (out,) = list((logs / "reorient" / "eval").iterdir())  # next to the user's logs, never into the repo
    assert out.name.endswith(f"_{log_dir.name}_model_1")
    result = json.loads((out / "eval.json").read_text())
    summary = result["splits"]["test"]["summary"]
    assert summary["objects"] == 12 and summary["episodes"] == 12
    for m in ("goal_reached_rate", "final_pose_rate", "fall_rate"):
        assert 0.0 <= summary[m] <= 1.0
    # a final-pose success counts as a goal reached; reaching one is at most the goals per episode
    assert summary["final_pose_rate"] <= summary["goal_reached_rate"] <= summary["goals_per_episode"]
    # 20-step episodes: one that did not fall ran to the timeout (a fall or an unstable reset ends it sooner)
    rows = result["splits"]["test"]["objects"]
    assert all(1 <= o["mean_episode_steps"] <= 20 for o in rows)
    assert all(o["mean_episode_steps"] == 20 for o in rows if o["fall_rate"] == 0)
    assert result["shuffled"] == [] and result["seed"] == 1000
    assert result["host"]["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    # observation digests after reset and after steps 1 and 10 (the 20-step episodes end before step 100), per group
    digests = summary["obs_sha256"]
    assert list(digests) == ["0", "1", "10"] and all(set(d) == {"prop", "dexrep", "localgeo"} for d in digests.values())
    assert digests["0"]["prop"] != digests["1"]["prop"] != digests["10"]["prop"]  # the state moves
    assert [o["episodes"] for o in rows] == [1] * 12
    assert "| test | 12 | 12 |" in (out / "eval.md").read_text()
    # the video: envs 0 and 1 rendered by MuJoCo side by side (280 px each) every other control step (21 steps ->
    # 11 frames), objects (orange) and goal ghosts (translucent green over the grey floor) in view
    assert (out / "rollout_test.mp4").stat().st_size > 1000
    with Image.open(out / "rollout_test.gif") as gif:
        assert gif.n_frames == 11 and gif.size == (560, 280)
        rgb = np.asarray(gif.convert("RGB"), dtype=np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert ((r > 180) & (g > 90) & (g < 170) & (b < 90)).sum() > 300  # the object
    assert ((g > r + 40) & (g > b + 40)).sum() > 100  # the goal
    plot_curves.main([str(log_dir), "--out", str(tmp_path / "curves.png")])
    assert (tmp_path / "curves.png").stat().st_size > 1000
    # the table at budgets: the mean of the points up to each, "–" past the run's end
    cfg = json.loads((log_dir / "run_config.json").read_text())
    per_iteration = cfg["env"]["num_envs"] * cfg["agent"]["num_steps_per_env"]
    curves, _ = plot_curves.read_run(log_dir)
    steps, theta = curves["mean rotation distance to goal (rad)"]
    assert steps[0] == per_iteration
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


def test_a_checkpoint_of_another_network_is_a_one_line_error(trained, tmp_path, capsys):
    log_dir, _, _ = trained
    cfg = json.loads((log_dir / "run_config.json").read_text())
    cfg["agent"]["actor"]["hidden_dims"] = [64, 32]  # run_config.json describes another actor than the checkpoint's
    (tmp_path / "run_config.json").write_text(json.dumps(cfg))
    (tmp_path / "model_1.pt").write_bytes((log_dir / "model_1.pt").read_bytes())
    one_line_error(capsys, eval_script.main, ["--checkpoint", str(tmp_path / "model_1.pt"), "--device", "cpu",
                                              "--splits", "test", "--episodes_per_object", "1", "--out",
                                              str(tmp_path / "eval")], "does not fit the policy")  # fmt: skip


def test_a_run_that_fails_to_build_leaves_no_folder(tmp_path, capsys):
    one_line_error(capsys, run.main, ["--task", "reorient", "--device", "cpu", "--num_envs", "2", "--log_root",
                                      str(tmp_path), "--set", OBJECTS, "env.scene.object_scale=huge"],
                   "object_scale='huge'")  # fmt: skip
    assert not any((tmp_path / "reorient").iterdir())


def test_a_published_reference_curve_beside_a_run(tmp_path, capsys):
    """--reference bidexhands_handover: the published points (error bars where a spread is published) on the return
    panel, up to --max_x, and their row in the --at table; bad names and a minutes axis are one-line errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = TRAIN.parent / "docs" / "curves" / "ppo_ab_2026-12-22" / "P0_isaaclab"  # a shipped curves folder
    points = plot_curves.REFERENCES["bidexhands_handover"]["points"]
    _, ax = plt.subplots()
    bars = plot_curves.draw_reference(ax, "bidexhands_handover")
    assert bars.lines[0].get_xdata().tolist() == [p[0] for p in points] == [1e6, 8e6, 32e6, 106e6]
    assert bars.lines[0].get_ydata().tolist() == [p[1] for p in points] == [2.6, 16.1, 27.1, 30.8]
    spans = [seg[:, 1] for seg in bars.lines[2][0].get_segments()]  # each point's bar: value -+ its spread
    assert np.allclose(spans, [[2.6, 2.6], [16.1, 16.1], [27.1, 27.1], [30.8 - 6.4, 30.8 + 6.4]])
    assert plot_curves.draw_reference(ax, "bidexhands_handover", max_x=10e6).lines[0].get_xdata().tolist() == [1e6, 8e6]
    assert plot_curves.draw_reference(ax, "bidexhands_handover", max_x=0.5e6) is None
    plt.close("all")
    capsys.readouterr()
    plot_curves.main([str(run_dir), "--reference", "bidexhands_handover", "--at", "1,8,106", "--out",
                      str(tmp_path / "egg.png")])  # fmt: skip
    assert (tmp_path / "egg.png").stat().st_size > 1000
    rows = [r.strip("| ").split(" | ") for r in capsys.readouterr().out.splitlines() if r.startswith("| Bi-DexHands")]
    column = 2 + list(plot_curves.TAGS).index("mean episode return")
    assert [(r[1], r[column]) for r in rows] == [("1", "2.600"), ("8", "16.100"), ("106", "30.800 ± 6.400")]
    assert all(v == "–" for r in rows for k, v in enumerate(r[2:], 2) if k != column)
    for argv, match in (([str(run_dir), "--reference", "bidexhands"], "known references: bidexhands_handover"),
                        ([str(run_dir), "--reference", "bidexhands_handover", "--x", "minutes"],
                         "its points are at env steps; drop --x minutes")):  # fmt: skip
        one_line_error(capsys, plot_curves.main, argv, match)


def test_arms_sh_gives_an_arm_its_own_task_with_that_tasks_defaults():
    """tools/device/arms.sh print: an arm that names its --task gets that task's defaults (handover_egg: 2048 envs),
    one that does not the reorientation at 8192 envs; the arm's own flags win (run.py's argparse keeps the last)."""
    from dexrep_warp.tasks import get_task

    script = TRAIN.parent / "tools" / "device" / "arms.sh"
    arms = ["egg", "--task handover_egg", "reo", "--obs base --num_envs 64", "h", "--task=handover --minutes 3"]
    lines = subprocess.run(["bash", str(script), "print", "9", *arms], capture_output=True, text=True,
                           check=True).stdout.splitlines()  # fmt: skip
    assert all(line.startswith("python3 train/run.py ") for line in lines) and len(lines) == 3
    parsed = [run.parse_args(line.split()[2:]) for line in lines]
    assert [(a.task, a.num_envs, a.minutes, a.log_dir) for a in parsed] == [
        ("handover_egg", None, 9.0, "/tmp/arms/egg"),  # None: the task's own count
        ("reorient", 64, 9.0, "/tmp/arms/reo"),
        ("handover", None, 3.0, "/tmp/arms/h"),
    ]
    assert get_task("handover_egg").env_cfg().num_envs == 2048

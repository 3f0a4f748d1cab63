"""Train a dexrep-warp task with rsl-rl PPO.

    python train/run.py --task reorient --num_envs 8000                     # DexRep policy on the GPU
    python train/run.py --task reorient --num_envs 8000 --obs base          # the paper's Base policy
    python train/run.py --task reorient --resume logs/reorient/RUN/model_400.pt --minutes 9
    python train/run.py --task reorient --set scene.solver.nconmax=150 reward.fall_penalty=-50

Without a GPU it falls back to a small CPU configuration (4 envs, 2 iterations) and says so. Logs go to
--log_dir (TensorBoard curves, checkpoints every save_interval iterations, run_config.json); at the end
the policy is exported to TorchScript and ONNX with its encoders, and both exports are checked against the
live policy. --minutes stops cleanly (checkpoint written) after that much wall-clock time, for short jobs.
--video adds rollout GIFs of the training envs every --video_interval env steps (<log_dir>/videos/).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def apply_overrides(cfg, assignments: list[str]):
    """``a.b.c=value`` overrides on nested dataclasses; values are Python literals (or bare strings)."""
    for item in assignments:
        if "=" not in item:
            raise SystemExit(f"--set {item!r}: use key=value, e.g. scene.solver.nconmax=150")
        key, raw = item.split("=", 1)
        *path, leaf = key.split(".")
        node = cfg
        for p in path:
            if not hasattr(node, p):
                raise SystemExit(f"--set {key}: {type(node).__name__} has no field {p!r}")
            node = getattr(node, p)
        if not dataclasses.is_dataclass(node) or leaf not in {f.name for f in dataclasses.fields(node)}:
            fields = [f.name for f in dataclasses.fields(node)] if dataclasses.is_dataclass(node) else []
            raise SystemExit(f"--set {key}: unknown field {leaf!r}; fields here: {fields}")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        setattr(node, leaf, value)
    return cfg


def config_from_dict(cfg, saved: dict, where: str = "run_config.json"):
    """Fill the dataclass ``cfg`` (nested) from ``dataclasses.asdict`` output saved as JSON (lists -> tuples)."""
    fields = {f.name for f in dataclasses.fields(cfg)}
    for key, value in saved.items():
        if key not in fields:
            raise SystemExit(f"{where}: unknown field {key!r} for {type(cfg).__name__} (a run of another version?)")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current):
            config_from_dict(current, value, where)
        else:
            setattr(cfg, key, tuple(value) if isinstance(value, list) else value)
    return cfg


# a resumed run must feed the network what it was trained on
RESUME_MUST_MATCH = ("task", "obs", "preset", "env.localgeo_mode", "env.localgeo_encoder", "localgeo_encoder_sha256",
                     "env.scene.hand", "env.obs_clip", "env.vel_obs_scale", "env.force_obs_scale")  # fmt: skip


def localgeo_digest(env_cfg) -> str | None:
    """The digest of the Local-Geo weights the env's observations use (None when they use none)."""
    from dexrep_warp import localgeo as lg
    from dexrep_warp.tasks.reorient import OBS_PRESETS

    if "localgeo" not in OBS_PRESETS.get(env_cfg.obs, ()):
        return None
    return lg.encoder_digest(env_cfg.localgeo_encoder or lg.SHIPPED_ENCODER)


class _TimeBudgetReached(Exception):
    pass


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="reorient")
    ap.add_argument("--num_envs", type=int, default=None, help="default: the task's (8192)")
    ap.add_argument("--obs", default="dexrep", help="observation preset: dexrep | base")
    ap.add_argument("--preset", default="paper", help="PPO preset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max_iterations", type=int, default=5000)
    ap.add_argument("--minutes", type=float, default=None, help="stop and checkpoint after this much wall time")
    ap.add_argument("--resume", default=None, help="checkpoint (model_N.pt) to continue from")
    ap.add_argument("--device", default=None, help="cuda:0 (default when available) or cpu")
    ap.add_argument("--log_dir", default=None, help="default: logs/<task>/<obs>_seed<seed>")
    ap.add_argument("--localgeo_mode", default=None, help="cached | per_step")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="env config overrides")
    ap.add_argument("--video", action="store_true", help="rollout GIFs of the training envs in <log_dir>/videos/")
    ap.add_argument("--video_interval", type=int, default=2000, help="env steps between video starts")
    ap.add_argument("--video_length", type=int, default=300, help="env steps per video")
    ap.add_argument("--video_envs", type=int, default=1, help="envs per video, tiled")
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.video and not (args.video_envs >= 1 and 1 <= args.video_length <= args.video_interval):
        raise SystemExit(f"--video needs --video_envs >= 1 and 1 <= --video_length <= --video_interval, got "
                         f"{args.video_envs}, {args.video_length}, {args.video_interval}")  # fmt: skip
    from dexrep_warp.tasks import get_task

    task = get_task(args.task)
    if args.device is None:
        args.device = "cuda:0" if torch.cuda.is_available() else "cpu"
        if args.device == "cpu":
            print("run.py: no GPU found -- running a small CPU configuration (4 envs, 4 objects, 2 iterations) "
                  "instead; pass --device cpu --num_envs N to choose yourself")  # fmt: skip
            args.num_envs = 4
            args.max_iterations = min(args.max_iterations, 2)
    env_cfg = task.env_cfg()
    env_cfg.device, env_cfg.seed, env_cfg.obs = args.device, args.seed, args.obs
    if args.num_envs:
        env_cfg.num_envs = args.num_envs
    if args.localgeo_mode:
        env_cfg.localgeo_mode = args.localgeo_mode
    apply_overrides(env_cfg, args.set)
    if getattr(env_cfg, "objects", "") is None:  # every env count runs: fewer envs than objects take the first ones
        from dexrep_warp.assets import manifest as mf

        split = mf.split_objects(args.task, env_cfg.split)
        if env_cfg.num_envs < len(split):
            env_cfg.objects = tuple(split[: env_cfg.num_envs])
            print(f"run.py: {env_cfg.num_envs} envs hold {env_cfg.num_envs} of the {len(split)} {env_cfg.split}-split "
                  f"objects ({', '.join(env_cfg.objects)}); pass --set objects=(...) to choose")  # fmt: skip
    train_cfg = task.agent(args.preset, args.obs)
    train_cfg["seed"] = args.seed
    log_dir = Path(args.log_dir or REPO / "logs" / args.task / f"{args.obs}_seed{args.seed}")
    run_config = {"task": args.task, "obs": args.obs, "preset": args.preset, "env": dataclasses.asdict(env_cfg),
                  "localgeo_encoder_sha256": localgeo_digest(env_cfg), "train": train_cfg}  # fmt: skip
    if args.resume:
        check_resume(args.resume, run_config)
    log_dir.mkdir(parents=True, exist_ok=True)
    (log_dir / "run_config.json").write_text(json.dumps(run_config, indent=1, default=str))

    torch.manual_seed(args.seed)
    env = task.env(env_cfg)
    # TF32 matmuls for the PPO update, as Isaac Lab's rsl-rl training script; only after the env is built, so
    # that its cached Local-Geo table is the full-fp32 one eval.py builds
    if args.device.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    from rsl_rl.runners import OnPolicyRunner

    runner = OnPolicyRunner(env, train_cfg, log_dir=str(log_dir), device=args.device)
    if args.resume:
        saved = torch.load(args.resume, map_location="cpu", weights_only=False)
        with_optimizer = "optimizer_state_dict" in saved  # train/slim_checkpoint.py copies leave it out
        load_cfg = {"actor": True, "critic": True, "optimizer": with_optimizer, "iteration": True}
        runner.load(args.resume, load_cfg=load_cfg, map_location=args.device)
        note = "" if with_optimizer else "; no optimizer state in it: Adam starts afresh"
        print(f"resumed from {args.resume} (iteration {runner.current_learning_iteration}){note}")
    video = None
    if args.video:
        video = TrainingVideo(runner, env, log_dir / "videos", args.video_interval, args.video_length, args.video_envs)
    progress = ProgressLine(env, train_cfg["num_steps_per_env"], args.minutes)
    runner.iteration_callbacks.append(progress)
    remaining = args.max_iterations
    if runner.current_learning_iteration is not None:
        remaining = max(0, args.max_iterations - runner.current_learning_iteration - 1)
    try:
        # random episode lengths also on resume: the env is new, its episodes would otherwise end in lockstep
        runner.learn(num_learning_iterations=remaining, init_at_random_ep_len=True)
    except _TimeBudgetReached:
        it = runner.current_learning_iteration
        runner.save(str(log_dir / f"model_{it}.pt"))
        print(f"run.py: --minutes {args.minutes} reached at iteration {it}; saved {log_dir / f'model_{it}.pt'}")
    finally:
        if video is not None:
            video.finish()
    export_and_check(runner, env, log_dir)


def check_resume(path: str, run_config: dict) -> None:
    if not Path(path).is_file():
        raise SystemExit(f"--resume {path}: no such checkpoint")
    saved = Path(path).parent / "run_config.json"
    if not saved.is_file():
        raise SystemExit(f"--resume {path}: no run_config.json beside it; cannot check what it was trained with")
    old = json.loads(saved.read_text())

    def get(cfg, key):
        for part in key.split("."):
            cfg = cfg.get(part) if isinstance(cfg, dict) else None
        return tuple(cfg) if isinstance(cfg, list) else cfg

    for key in RESUME_MUST_MATCH:
        was, now = get(old, key), get(run_config, key)
        if was != now:
            flag = f"--{key}" if "." not in key else f"--set {key.removeprefix('env.')}=..."
            if key == "localgeo_encoder_sha256":  # same path, other contents
                flag = "--set localgeo_encoder=<the weights it was trained with>"
            raise SystemExit(f"--resume {path}: the checkpoint was trained with {key}={was!r}, this run has "
                             f"{key}={now!r}; pass {flag} to match or start a new run")  # fmt: skip


class ProgressLine:
    """One line per iteration: iteration, env-steps/s, mean step reward, success (the goal-reached rate, as the
    authors' code counts it) and goals per episode; stops at --minutes."""

    def __init__(self, env, steps_per_env: int, minutes: float | None):
        self.env, self.steps, self.minutes = env, steps_per_env, minutes
        self.t0 = self.t_last = time.time()

    def __call__(self, runner, it, loss_dict, stats_dict):
        now = time.time()
        rate = self.env.num_envs * self.steps / max(now - self.t_last, 1e-9)
        self.t_last = now
        log = getattr(self.env, "last_log", {})
        rew = float(getattr(self.env, "last_reward_mean", float("nan")))
        succ = float(log.get("goal_reached_rate", float("nan")))
        goals = float(log.get("successes_per_episode", float("nan")))
        print(f"it {it:5d} | {rate:9.0f} env-steps/s | step reward {rew:8.3f} | success {succ:5.3f} | "
              f"goals/episode {goals:5.3f} | {(now - self.t0) / 60:6.1f} min", flush=True)  # fmt: skip
        if self.minutes is not None and now - self.t0 > 60 * self.minutes:
            raise _TimeBudgetReached


class TrainingVideo:
    """--video: every --video_interval env steps (from the run's first step), the next --video_length steps of the
    training rollouts (the stochastic policy, as it learns) as <log_dir>/videos/iteration_N.gif, N the PPO iteration
    it starts in. It renders on the host, so the env-steps/s of the iterations it records drop."""

    def __init__(self, runner, env, out: Path, interval: int, length: int, worlds: int):
        self.runner, self.env, self.out = runner, env, out
        self.interval, self.length, self.worlds = interval, length, worlds
        self.recorder, self.iteration, self.step_count, self.recorded = None, 0, 0, 0
        self._env_step = env.step
        env.step = self._step  # the runner's env.step calls pass through here

    def _step(self, actions):
        if self.recorder is None and self.step_count % self.interval == 0:
            from dexrep_warp.tasks.render import RolloutRecorder

            last = self.runner.current_learning_iteration
            self.recorder, self.recorded = RolloutRecorder(self.env, self.worlds), 0
            self.iteration = 0 if last is None else last + 1
        out = self._env_step(actions)
        self.step_count += 1
        if self.recorder is not None:
            self.recorder.capture()
            self.recorded += 1
            if self.recorded == self.length:
                self.finish()
        return out

    def finish(self) -> None:
        """Write the video being recorded, if any (a shorter one when training stops first)."""
        if self.recorder is None:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / f"iteration_{self.iteration}.gif"
        frames = self.recorder.save(path)
        self.recorder.close()
        self.recorder = None
        print(f"run.py: wrote {path} ({frames} frames)")


def export_and_check(runner, env, log_dir: Path) -> None:
    """TorchScript + ONNX exports (with the encoders); the TorchScript output must match the live policy."""
    out = log_dir / "exported"
    runner.export_policy_to_jit(str(out))
    policy = runner.alg.get_policy()
    policy.eval()
    obs = env.get_observations()
    groups = runner.cfg["obs_groups"]["actor"]
    x = torch.cat([obs[g] for g in groups], dim=-1)
    tf32, torch.backends.cuda.matmul.allow_tf32 = torch.backends.cuda.matmul.allow_tf32, False  # full fp32 here
    try:
        with torch.no_grad():
            live = policy(obs).cpu()
            jit = torch.jit.load(str(out / "policy.pt"))(x.cpu())
    finally:
        torch.backends.cuda.matmul.allow_tf32 = tf32
    err = float((live - jit).abs().max())
    if err > 1e-4:
        raise RuntimeError(f"exported TorchScript policy differs from the live one by {err:.2e}")
    try:
        runner.export_policy_to_onnx(str(out))
    except Exception as e:  # the exporter needs onnx + onnxscript (pinned; the GPU bundle leaves them out)
        onnx_note = f"(ONNX export skipped: {type(e).__name__}: {str(e).splitlines()[0][:120]})"
    else:
        onnx_note = f"and {out / 'policy.onnx'}{check_onnx(out / 'policy.onnx', x.cpu(), live)}"
    print(f"exported {out / 'policy.pt'} (max |jit - live| = {err:.1e}) {onnx_note}")


def check_onnx(path: Path, x: torch.Tensor, live: torch.Tensor, rows: int = 8) -> str:
    """The ONNX policy (batch 1, as rsl-rl exports it) on the first rows must match the live policy."""
    try:
        import onnxruntime
    except ImportError:
        return " (not checked: onnxruntime is not installed)"
    session = onnxruntime.InferenceSession(str(path))
    name, rows = session.get_inputs()[0].name, min(rows, len(x))
    out = torch.cat([torch.from_numpy(session.run(None, {name: x[i : i + 1].numpy()})[0]) for i in range(rows)])
    err = float((out - live[:rows]).abs().max())
    if err > 1e-4:
        raise RuntimeError(f"exported ONNX policy differs from the live one by {err:.2e}")
    return f" (max |onnx - live| = {err:.1e})"


if __name__ == "__main__":
    sys.exit(main())

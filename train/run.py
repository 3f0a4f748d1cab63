"""Train a registered dexrep-warp task with rsl-rl.

    python train/run.py --task reorient --num_envs 8000                     # DexRep policy on the GPU
    python train/run.py --task reorient --num_envs 8000 --obs base          # the paper's Base policy
    python train/run.py --task reorient --resume logs/reorient/RUN/model_400.pt --minutes 9
    python train/run.py --task reorient --set env.scene.solver.nconmax=200 agent.algorithm.entropy_coef=0.01
    python train/run.py --task TASK --preset dapg --demos DIR               # BC on demo pairs, then DAPG
    python train/run.py --task reorient --obs dexrep_partial --teacher RUN/model_N.pt   # a partial-cloud student
    torchrun --nproc_per_node=4 train/run.py --task reorient --num_envs 8192 --distributed   # one policy, 4 GPUs

Every run gets its own folder, logs/<task>/<date>_<time>_<obs>_seed<seed>[_<run_name>]/ (or --log_dir, which must not
hold another run): TensorBoard curves, checkpoints every save_interval iterations (written atomically),
run_config.json (written once the env is built) and, at the end, the policy exported to TorchScript and ONNX with its
encoders, both checked against the live policy. --resume continues a checkpoint in a new folder (its run_config.json
names the checkpoint); --max_iterations counts the iterations of this run, resumed or not. --minutes stops cleanly
(checkpoint written) after that much training time. --video adds rollout videos (MP4 and GIF) every --video_interval
env steps. Without a GPU (and without --device) it runs a small CPU configuration (4 envs, 2 iterations) and says so.

An observation preset with partial-cloud groups (dexrep_partial: what a depth camera sees) trains a student by
rsl-rl's distillation (dexrep_warp.rl.DistillationCfg) from --teacher, a PPO checkpoint of the same task trained on the
teacher's groups (--obs dexrep): its actor config comes from the teacher's run_config.json, its weights and observation
normaliser from the checkpoint; groups, hand, DexRep parameters and Local-Geo weights must match (a one-line error
otherwise). --resume of a student takes --teacher again (the teacher's weights then come from the resumed checkpoint).

--distributed, under torchrun: one rank per GPU trains the same policy, each on its own --num_envs envs on
cuda:LOCAL_RANK seeded seed + RANK, gradients averaged by rsl-rl (dexrep_warp.distributed). Rank 0 alone writes the run
folder and prints the progress line, whose env-steps/s is the sum over the ranks; --minutes follows rank 0's clock, so
every rank stops after the same iteration; --resume loads the checkpoint on every rank. --dist_backend gloo with
--device cpu runs CPU ranks (for tests).

A preset that learns from demonstrations (dexrep_warp.dapg; tasks/agents.py: dapg) takes --demos DIR, a folder of
demo pairs (dexrep_warp.dapg.save_demo_pairs), read and checked before the env is built; a new run behaviour-clones
the actor on them (--bc_epochs, the preset's 150) before its first iteration; --resume does not (the checkpoint holds
the trained actor, and the DAPG schedule continues from it).

--num_envs, --obs, --seed, --device and --localgeo_mode are the documented short forms of --set env.<field>=...;
--preset picks the agent preset, and --set agent.<field>=... changes any field of it (dexrep_warp.rl). Bad input is a
one-line error (exit code 2; dexrep_warp/cli.py); DEXREP_TRACEBACK=1 shows the traceback instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

from dexrep_warp import cli, distributed
from dexrep_warp.cli import checked_main
from dexrep_warp.configs import apply_overrides, from_dict
from dexrep_warp.rl import DistillationCfg, ModelCfg
from dexrep_warp.runs import (
    RUN_CONFIG,
    RunError,
    claim_run_dir,
    new_run_dir,
    read_checkpoint,
    read_run_config,
    runner_class,
    write_json_atomic,
)

# a resumed run must feed the network what it was trained on
RESUME_MUST_MATCH = ("task", "hand", "obs", "preset", "localgeo_encoder_sha256", "env.localgeo_mode", "env.obs_clip",
                     "env.dexrep", "agent.actor", "agent.critic", "agent.student", "agent.teacher")  # fmt: skip
# a teacher must see what it was trained on
TEACHER_MUST_MATCH = ("task", "hand", "localgeo_encoder_sha256", "env.localgeo_mode", "env.obs_clip", "env.dexrep")


@dataclasses.dataclass
class RunCfg:
    """The one config tree --set walks: ``env.<field>`` (the task's env config) and ``agent.<field>`` (RunnerCfg)."""

    env: object
    agent: object


def localgeo_digest(env_cfg, obs_groups) -> str | None:
    """The digest of the Local-Geo weights the env's observations use (None when they use none)."""
    from dexrep_warp import localgeo as lg

    if not any(g.startswith("localgeo") for g in obs_groups):
        return None
    return lg.encoder_digest(env_cfg.localgeo_encoder or lg.SHIPPED_ENCODER)


class _TimeBudgetReached(Exception):
    pass


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="reorient", help="a registered task (dexrep_warp.tasks)")
    ap.add_argument("--hand", default=None, help="the task's hand (default: the task's first)")
    ap.add_argument("--num_envs", type=int, default=None, help="default: the task's (8192)")
    ap.add_argument("--obs", default=None, help="observation preset (default: the task's first, dexrep)")
    ap.add_argument("--preset", default=None, help="agent preset (default: the task's first)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max_iterations", type=int, default=5000, help="iterations of this run (also when resumed)")
    ap.add_argument("--minutes", type=float, default=None, help="stop and checkpoint after this much training time")
    ap.add_argument("--resume", default=None, help="checkpoint (model_N.pt) to continue, in a new run folder")
    ap.add_argument("--device", default=None, help="cuda:0 (default when available) or cpu")
    ap.add_argument("--log_root", default="logs", help="runs go to LOG_ROOT/<task>/<date>_<time>_<name>/")
    ap.add_argument("--run_name", default=None, help="appended to the run folder's name")
    ap.add_argument("--log_dir", default=None, help="this folder instead (it must not hold another run)")
    ap.add_argument("--localgeo_mode", default=None, help="cached | per_step")
    ap.add_argument("--demos", default=None, help="folder of demo pairs, for a preset that learns from demos (dapg)")
    ap.add_argument("--teacher", default=None, help="PPO checkpoint (model_N.pt) a partial-cloud student distils")
    ap.add_argument("--bc_epochs", type=int, default=None, help="BC pre-training epochs (the preset's: 150; 0: none)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="env.<field>=... / agent.<field>=...")
    ap.add_argument("--video", action="store_true", help="rollout videos of the training envs in <run>/videos/")
    ap.add_argument("--video_interval", type=int, default=2000, help="env steps between video starts")
    ap.add_argument("--video_length", type=int, default=300, help="env steps per video")
    ap.add_argument("--video_envs", type=int, default=1, help="envs per video, tiled")
    ap.add_argument("--distributed", action="store_true", help="under torchrun: one rank per GPU, one policy")
    ap.add_argument("--dist_backend", default=None, help="nccl (default) or gloo (CPU ranks with --device cpu; tests)")
    return ap.parse_args(argv)


def main(argv=None):
    return checked_main("run.py", lambda a: train(parse_args(a)), argv)


def check_args(args, spec) -> None:
    """Every flag checked before anything is built (the env takes minutes)."""
    if args.hand is not None and args.hand not in spec.hands:
        raise ValueError(f"--hand {args.hand}: task {spec.name!r} has {list(spec.hands)}")
    if args.obs is not None and args.obs not in spec.obs_presets:
        raise ValueError(f"--obs {args.obs}: task {spec.name!r} has {list(spec.obs_presets)}")
    if args.preset is not None and args.preset not in spec.presets:
        raise ValueError(f"--preset {args.preset}: task {spec.name!r} has {list(spec.presets)}")
    if args.num_envs is not None and args.num_envs < 1:
        raise ValueError(f"--num_envs {args.num_envs}: give at least 1 env")
    if args.max_iterations < 1:
        raise ValueError(f"--max_iterations {args.max_iterations}: give at least 1 iteration")
    if args.minutes is not None and not args.minutes > 0:
        raise ValueError(f"--minutes {args.minutes}: give a positive number of minutes")
    if args.bc_epochs is not None and args.bc_epochs < 0:
        raise ValueError(f"--bc_epochs {args.bc_epochs}: give 0 or more epochs")
    cli.device("--device", args.device)
    if args.video and not (args.video_envs >= 1 and 1 <= args.video_length <= args.video_interval):
        raise ValueError(f"--video needs --video_envs >= 1 and 1 <= --video_length <= --video_interval, got "
                         f"{args.video_envs}, {args.video_length}, {args.video_interval}")  # fmt: skip
    for item in args.set:
        if not item.startswith(("env.", "agent.")):
            raise ValueError(f"--set {item}: keys start with env. or agent. (e.g. env.scene.solver.nconmax=200)")


def build_config(args, spec):
    """(RunCfg, obs, preset) from the flags: the task's defaults, the short flags, then --set (env before agent, since
    the agent's observation groups follow the env's preset)."""
    env_cfg = spec.env_cfg(hand=args.hand or spec.hands[0])
    obs = args.obs or next(iter(spec.obs_presets))
    preset = args.preset or spec.presets[0]
    env_cfg.device, env_cfg.seed, env_cfg.obs = args.device, args.seed, obs
    if args.num_envs is not None:
        env_cfg.num_envs = args.num_envs
    if args.localgeo_mode is not None:
        env_cfg.localgeo_mode = args.localgeo_mode
    cfg = RunCfg(env=env_cfg, agent=None)
    apply_overrides(cfg, [a for a in args.set if a.startswith("env.")])
    if cfg.env.obs not in spec.obs_presets:
        raise ValueError(f"env.obs={cfg.env.obs!r}: task {spec.name!r} has {list(spec.obs_presets)}")
    cfg.agent = spec.agent(preset, cfg.env)
    extra = cfg.agent.algorithm.extra
    for flag, key, value in (("--demos", "demos", args.demos), ("--bc_epochs", "bc_epochs", args.bc_epochs)):
        if value is not None:
            if key not in extra:
                raise ValueError(f"{flag}: preset {preset!r} learns from no demos; task {spec.name!r} has the presets "
                                 f"{list(spec.presets)}")  # fmt: skip
            extra[key] = value
    if isinstance(cfg.agent, DistillationCfg):
        if args.teacher is None:
            raise ValueError(f"--obs {cfg.env.obs}: trains a student by distillation; pass --teacher RUN/model_N.pt, "
                             f"a PPO checkpoint trained on {cfg.agent.obs_groups['teacher']}")  # fmt: skip
        teacher = read_run_config(args.teacher, "--teacher")
        if "actor" not in teacher["agent"]:
            raise RunError(f"--teacher {args.teacher}: not a PPO run (runner {teacher['agent'].get('class_name')}); "
                           "pass a checkpoint trained with PPO")  # fmt: skip
        read_checkpoint(args.teacher, "--teacher")
        cfg.agent.teacher = from_dict(ModelCfg, teacher["agent"]["actor"], f"--teacher {args.teacher}: agent.actor")
    elif args.teacher is not None:
        from dexrep_warp.tasks.agents import student_teacher_groups

        partial = [o for o, g in spec.obs_presets.items() if student_teacher_groups(g)[0] != list(g)]
        raise ValueError(f"--teacher: --obs {cfg.env.obs} trains no student; task {spec.name!r} distils into "
                         f"{partial or 'none of its presets'}")  # fmt: skip
    apply_overrides(cfg, [a for a in args.set if a.startswith("agent.")])
    return cfg, cfg.env.obs, preset


def check_teacher(path: str, run_config: dict, teacher_groups: list[str]) -> None:
    """The teacher's run against the student's: the teacher's actor saw ``teacher_groups``, and the features were
    computed as in this run (TEACHER_MUST_MATCH). A one-line RunError otherwise."""
    old = read_run_config(path, "--teacher")
    was = list(old["agent"].get("obs_groups", {}).get("actor", []))
    if was != list(teacher_groups):
        raise RunError(f"--teacher {path}: its actor saw {was} (--obs {old['obs']}); --obs {run_config['obs']} "
                       f"distils a teacher of {list(teacher_groups)}: pass one trained on those groups")  # fmt: skip
    check_same(path, "--teacher", old, run_config, TEACHER_MUST_MATCH, "train a teacher with these settings")


def check_demo_folder(agent_cfg, preset: str) -> None:
    """The demo pairs of a preset that learns from demos, read and checked before the env is built (the algorithm
    reads them again and checks them against the env's observation groups); their folder goes into the config as an
    absolute path."""
    extra = agent_cfg.algorithm.extra
    if "demos" not in extra:
        return
    if extra["demos"] is None:
        raise ValueError(f"--preset {preset}: learns from demos; pass --demos DIR (a folder of demo pairs, "
                         f"dexrep_warp.dapg.save_demo_pairs)")  # fmt: skip
    from dexrep_warp.dapg import load_demo_pairs

    extra["demos"] = str(Path(extra["demos"]).resolve())
    pairs = load_demo_pairs(extra["demos"])
    print(f"run.py: {len(pairs)} demo pairs from {len(pairs.sources)} file(s) in {extra['demos']}")


def train(args):
    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.tasks import get_task

    spec = get_task(args.task)
    check_args(args, spec)
    ranks = distributed.from_environ(args.distributed, args.device, args.dist_backend)
    if ranks.distributed:
        args.device = ranks.device
    elif args.device is None:
        args.device = "cuda:0" if torch.cuda.is_available() else "cpu"
        if args.device == "cpu":
            print("run.py: no GPU found -- running a small CPU configuration (4 envs, 2 iterations) instead; pass "
                  "--device cpu --num_envs N --max_iterations M to choose yourself")  # fmt: skip
            args.num_envs = 4 if args.num_envs is None else args.num_envs
            args.max_iterations = min(args.max_iterations, 2)
    cfg, obs, preset = build_config(args, spec)
    check_demo_folder(cfg.agent, preset)
    env_cfg = cfg.env
    seed = args.seed + ranks.rank  # the env's and torch's: every rank collects its own experience
    env_cfg.seed += ranks.rank
    if env_cfg.objects is None:  # every env count runs: fewer envs than objects take the first ones
        split = mf.split_objects(spec.env.split_task, env_cfg.split)
        if env_cfg.num_envs < len(split):
            env_cfg.objects = tuple(split[: env_cfg.num_envs])
            print(f"run.py: {env_cfg.num_envs} envs hold {env_cfg.num_envs} of the {len(split)} {env_cfg.split}-split "
                  f"objects ({', '.join(env_cfg.objects)}); pass --set env.objects=(...) to choose")  # fmt: skip
    groups = spec.obs_presets[obs]
    run_config = {"task": args.task, "hand": args.hand or spec.hands[0], "obs": obs, "preset": preset,
                  "seed": args.seed, "env": dataclasses.asdict(env_cfg), "agent": dataclasses.asdict(cfg.agent),
                  "localgeo_encoder_sha256": localgeo_digest(env_cfg, groups), "resumed_from": None,
                  "distributed": {"world_size": ranks.world_size, "backend": ranks.backend} if ranks.distributed
                  else None}  # fmt: skip
    distill = isinstance(cfg.agent, DistillationCfg)
    if distill:
        check_teacher(args.teacher, run_config, cfg.agent.obs_groups["teacher"])
        teacher_iter = read_checkpoint(args.teacher, "--teacher").get("iter")
        run_config["teacher"] = {"checkpoint": str(Path(args.teacher).resolve()), "iteration": teacher_iter}
    saved = None
    if args.resume:
        saved = read_checkpoint(args.resume, "--resume")
        check_resume(args.resume, run_config)
        run_config["resumed_from"] = {"checkpoint": str(Path(args.resume).resolve()), "iteration": saved.get("iter")}
    ranks.start()  # the process group of a torchrun launch (closed at exit)
    log_dir = None  # rank 0 alone has a run folder
    if ranks.main:
        name = f"{obs}_seed{args.seed}" + (f"_{args.run_name}" if args.run_name else "")
        log_dir = claim_run_dir(Path(args.log_dir)) if args.log_dir else new_run_dir(Path(args.log_root), args.task,
                                                                                     name)  # fmt: skip
        print(f"run.py: run folder {log_dir}")
        if ranks.distributed:
            print(f"run.py: {ranks.world_size} rank(s) ({ranks.backend}), {env_cfg.num_envs} envs each; the progress "
                  f"line's env-steps/s is the sum over the ranks")  # fmt: skip

    torch.manual_seed(seed)
    train_cfg = cfg.agent.to_rsl_rl(seed=seed)
    try:
        env = spec.env(env_cfg)
        # TF32 matmuls for the PPO update, as Isaac Lab's rsl-rl training script; only after the env is built, so
        # that its cached Local-Geo table is the full-fp32 one eval.py builds
        if args.device.startswith("cuda"):
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        runner = runner_class(cfg.agent.class_name)(env, train_cfg, log_dir=None if log_dir is None else str(log_dir),
                                                    device=args.device)  # fmt: skip
        if distill and saved is None:  # the teacher's actor weights and observation normaliser
            try:
                runner.load(args.teacher, load_cfg={"teacher": True, "iteration": False}, map_location=args.device)
            except RuntimeError as e:  # a state dict of another network
                raise RunError(f"--teacher {args.teacher}: does not fit the actor its run_config.json describes "
                               f"({str(e).splitlines()[0][:100]})") from None  # fmt: skip
            print(f"run.py: teacher {args.teacher} (iteration {run_config['teacher']['iteration']})")
        prepare_demos = getattr(runner.alg, "prepare_demos", None)  # an algorithm that learns from demos (DAPG)
        if prepare_demos is not None:
            # checks the demos against the env's observation groups; a new run behaviour-clones the actor on them
            bc = prepare_demos(pretrain=saved is None)
            if bc and ranks.main:
                print(f"run.py: BC pre-training, {len(bc)} epochs on {len(runner.alg.demos)} demo pairs: MSE "
                      f"{bc[0]:.4g} (first epoch) -> {bc[-1]:.4g} (last)")  # fmt: skip
    except BaseException:
        if log_dir is not None and not any(log_dir.iterdir()):  # a run that fails to build leaves nothing behind
            log_dir.rmdir()
        raise
    if log_dir is not None:
        write_json_atomic(log_dir / RUN_CONFIG, run_config)  # only now, once the env and the runner are built
    if saved is not None:
        with_optimizer = "optimizer_state_dict" in saved  # slim copies (train/slim_checkpoint.py) leave it out
        load_cfg = {**type(cfg.agent).resume_load, "optimizer": with_optimizer}
        runner.load(args.resume, load_cfg=load_cfg, map_location=args.device)
        note = "" if with_optimizer else "; no optimizer state in it: Adam starts afresh"
        print(f"run.py: resumed from {args.resume} (iteration {runner.current_learning_iteration}){note}")
    video = None
    if args.video and log_dir is not None:
        video = TrainingVideo(runner, env, log_dir / "videos", args.video_interval, args.video_length, args.video_envs)
    progress = ProgressLine(env, train_cfg["num_steps_per_env"], args.minutes, spec.metrics, ranks=ranks)
    runner.iteration_callbacks.append(progress)
    try:
        # random episode lengths also on resume: the env is new, its episodes would otherwise end in lockstep
        runner.learn(num_learning_iterations=args.max_iterations, init_at_random_ep_len=True)
    except _TimeBudgetReached:  # raised by every rank after the same iteration; rank 0 saves
        it = runner.current_learning_iteration
        if log_dir is not None:
            runner.save(str(log_dir / f"model_{it}.pt"))
            print(f"run.py: --minutes {args.minutes} reached at iteration {it}; saved {log_dir / f'model_{it}.pt'}")
    finally:
        if video is not None:
            video.finish()
    if log_dir is not None:
        export_and_check(runner, env, log_dir)


def check_resume(path: str, run_config: dict) -> None:
    check_same(path, "--resume", read_run_config(path, "--resume"), run_config, RESUME_MUST_MATCH, "start a new run")


def check_same(path: str, what: str, old: dict, run_config: dict, keys, otherwise: str) -> None:
    """Each of ``keys`` the same in the checkpoint's run config ``old`` and this run's, or a one-line RunError."""

    def get(cfg, key):
        for part in key.split("."):
            cfg = cfg.get(part) if isinstance(cfg, dict) else None
        return cfg

    for key in keys:
        was, now = get(old, key), get(run_config, key)
        if _plain(was) != _plain(now):
            flag = {"task": "--task", "hand": "--hand", "obs": "--obs", "preset": "--preset",
                    "localgeo_encoder_sha256": "--set env.localgeo_encoder=<the weights it was trained with>"}.get(
                        key, f"--set {key}=...")  # fmt: skip
            shown = lambda v: repr(v) if len(repr(v)) < 80 else repr(v)[:77] + "..."  # noqa: E731
            raise RunError(f"{what} {path}: trained with {key}={shown(was)}, this run has {key}={shown(now)}; pass "
                           f"{flag} to match, or {otherwise}")  # fmt: skip


def _plain(v):
    """JSON-comparable: tuples as lists."""
    import json

    return json.loads(json.dumps(v, default=str))


class ProgressLine:
    """One line per iteration: iteration, env-steps/s, mean step reward, the task's headline metrics; stops at
    --minutes. With env.time_parts, every ``parts_every`` iterations a line of where an iteration's time went (the
    env step's parts and the time between steps, per step; the rest of the iteration is the PPO update), also
    logged to TensorBoard as Perf/step_<part>_ms."""

    def __init__(self, env, steps_per_env: int, minutes: float | None, metrics: tuple[str, ...],
                 parts_every: int = 10, ranks: distributed.Ranks | None = None):  # fmt: skip
        self.env, self.steps, self.minutes, self.metrics = env, steps_per_env, minutes, metrics[:2]
        self.parts_every = parts_every
        self.ranks = ranks or distributed.Ranks()
        self.t0 = self.t_last = time.time()

    def __call__(self, runner, it, loss_dict, stats_dict):
        now = time.time()
        iteration_s = max(now - self.t_last, 1e-9)
        rate = self.env.num_envs * self.steps / iteration_s
        self.t_last = now
        stop = self.minutes is not None and now - self.t0 > 60 * self.minutes
        rate, stop = self.ranks.progress(rate, stop)  # the sum over the ranks; rank 0's clock stops them all
        log = getattr(self.env, "last_log", {})
        cells = " | ".join(f"{m} {float(log.get(m, float('nan'))):6.3f}" for m in self.metrics)
        rew = float(getattr(self.env, "last_reward_mean", float("nan")))
        if self.ranks.main:  # rank 0 alone prints (and logs: the other ranks' rsl-rl logger has no writer)
            print(f"it {it:5d} | {rate:9.0f} env-steps/s | step reward {rew:8.3f} | {cells} | "
                  f"{(now - self.t0) / 60:6.1f} min", flush=True)  # fmt: skip
        parts = self.env.step_times() if getattr(self.env.cfg, "time_parts", False) else {}
        if parts:
            writer = getattr(runner.logger, "writer", None)
            for part, ms in parts.items():
                if writer is not None:
                    writer.add_scalar(f"Perf/step_{part.replace(' ', '_')}_ms", ms, it)
            if it % self.parts_every == 0 and self.ranks.main:
                rollout_s = self.steps * sum(parts.values()) / 1e3
                cells = " | ".join(f"{part} {ms:.2f}" for part, ms in parts.items())
                print(f"parts {it:5d} | ms per step: {cells} | per iteration: rollout {rollout_s:.3f} s, "
                      f"update and the rest {iteration_s - rollout_s:.3f} s", flush=True)  # fmt: skip
        if stop:
            raise _TimeBudgetReached


class TrainingVideo:
    """--video: every --video_interval env steps (from the run's first step), the next --video_length steps of the
    training rollouts (the stochastic policy, as it learns) as <run>/videos/iteration_N.mp4 (and .gif), N the PPO
    iteration it starts in. It renders on the host, so the env-steps/s of the iterations it records drop."""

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
        paths = self.recorder.save(self.out / f"iteration_{self.iteration}")
        self.recorder.close()
        self.recorder = None
        print(f"run.py: wrote {', '.join(str(p) for p in paths)}")


def export_and_check(runner, env, log_dir: Path) -> None:
    """TorchScript + ONNX exports (with the encoders); both must match the live policy."""
    out = log_dir / "exported"
    runner.export_policy_to_jit(str(out))
    policy = runner.alg.get_policy()
    policy.eval()
    obs = env.get_observations()
    groups = policy.obs_groups  # the actor's, or a student's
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
    print(f"run.py: exported {out / 'policy.pt'} (max |jit - live| = {err:.1e}) {onnx_note}")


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

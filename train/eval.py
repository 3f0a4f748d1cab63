"""Evaluate a trained policy on the seen (train) and unseen (test) objects.

    python train/eval.py --checkpoint logs/reorient/dexrep_seed0/model_4999.pt --episodes_per_object 10

Deterministic policy (the mean action), one episode per env, ``--episodes_per_object`` envs per object (objects
assigned round-robin and kept: no re-draw at reset), the env configured as in training (its run_config.json, then
--set). Per object and per split: success rate (final rotation distance < 0.1 rad, the paper's text), goal-reached
rate (episodes that reached at least one goal: the success rate the authors' code computes, and so the one behind
the paper's numbers), successes per episode (goals reached, each re-drawn in place), mean episode reward, fall rate
(the object dropped past the fall distance) and mean episode length. Prints the table and writes eval.json and
eval.md next to the checkpoint (or to --out); --video adds rollout_<split>.gif: the first 300 steps of the first
--video_envs envs (one object each), tiled, drawn by MuJoCo's renderer (headless EGL) at real time, the goal shown
as a translucent green copy of the object. --shuffle FEATURES (some of prop, surface, occupancy, localgeo) is a
test-time ablation: each env's policy sees those features of the env before it (another object, another episode; the
same distribution), so the drop in return and the rise in falls show how much the policy relies on them. eval.json
also keeps the host (the card, or the CPU model and the instruction set torch dispatches to; library versions) and,
per split, a digest of each observation group after reset and after steps 1, 10 and 100 (obs_sha256): where two
evaluations that should agree part ways.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import apply_overrides, config_from_dict, localgeo_digest  # noqa: E402


def feature_cuts(slices: dict[str, tuple[str, slice]], names: list[str]) -> list[tuple[str, slice]]:
    unknown = [n for n in names if n not in slices]
    if unknown:
        raise SystemExit(f"--shuffle {','.join(unknown)}: not in this policy's observation; use some of "
                         f"{','.join(slices)}")  # fmt: skip
    return [slices[n] for n in names]


def shuffle_features(obs, cuts: list[tuple[str, slice]]):
    """Env e gets env e-1's values in the cut columns. Objects are assigned round-robin, so that is always another
    object; a fixed shift (not a fresh permutation per step) keeps what the policy sees a coherent episode."""
    for group, cols in cuts:
        g = obs[group]
        g[:, cols] = g[:, cols].roll(1, 0)
    return obs


def observation_digest(obs) -> dict[str, str]:
    """SHA-256 (16 hex digits) of each observation group's values: where two evaluations that should agree part ways
    (a group that differs after reset points at the features, one that agrees at reset and differs later at the
    rollout)."""
    return {k: hashlib.sha256(v.detach().cpu().contiguous().numpy().tobytes()).hexdigest()[:16] for k, v in obs.items()}


def host_info(device: str) -> dict:
    """What an evaluation's floating-point results may depend on besides the code: the card or CPU (torch picks CPU
    kernels by instruction set) and the library versions."""
    import platform

    import warp as wp

    if device.startswith("cuda"):
        where = {"gpu": torch.cuda.get_device_name(device)}
    else:
        cpuinfo = Path("/proc/cpuinfo")  # Linux; elsewhere platform's (often empty) name
        models = [ln.split(":", 1)[1].strip() for ln in cpuinfo.read_text().splitlines()
                  if ln.startswith("model name")] if cpuinfo.is_file() else []  # fmt: skip
        where = {"cpu": models[0] if models else platform.processor(),
                 "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
                 "torch_threads": torch.get_num_threads()}  # fmt: skip
    return {**where, "torch": torch.__version__, "warp": wp.config.version}


def evaluate_split(run_config: dict, checkpoint: str, split: str, per_object: int, device: str, seed: int,
                   overrides: list[str] = (), video: Path | None = None, video_envs: int = 1,
                   video_steps: int = 300, shuffle: list[str] = ()):  # fmt: skip
    from rsl_rl.runners import OnPolicyRunner

    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.tasks import get_task
    from dexrep_warp.tasks.render import RolloutRecorder

    task = get_task(run_config["task"])
    names = mf.split_objects(run_config["task"], split)
    env_cfg = apply_overrides(config_from_dict(task.env_cfg(), run_config["env"]), list(overrides))
    env_cfg.device, env_cfg.seed, env_cfg.obs, env_cfg.split = device, seed, run_config["obs"], split
    env_cfg.num_envs, env_cfg.objects = per_object * len(names), None
    env_cfg.scene.redraw_objects = False  # env e keeps object e % len(names) for the whole evaluation
    trained_with, now = run_config.get("localgeo_encoder_sha256"), localgeo_digest(env_cfg)
    if trained_with is not None and trained_with != now:  # runs before this check was added record none
        raise SystemExit(f"--checkpoint {checkpoint}: trained with Local-Geo weights sha256 {trained_with}, these are "
                         f"{now}; pass --set localgeo_encoder=<the weights it was trained with>")  # fmt: skip
    env = task.env(env_cfg)
    train_cfg = run_config["train"]
    runner = OnPolicyRunner(env, train_cfg, log_dir=None, device=device)
    runner.load(
        checkpoint,
        load_cfg={"actor": True, "critic": False, "optimizer": False, "iteration": False},
        map_location=device,
    )  # a GPU-trained checkpoint evaluates on the CPU too
    policy = runner.get_inference_policy(device)
    cuts = feature_cuts(env.observation_slices(), list(shuffle))
    E = env.num_envs
    finished = torch.zeros(E, dtype=torch.bool, device=env.device)
    success = torch.zeros(E, device=env.device)
    goals = torch.zeros(E, device=env.device)
    ep_reward = torch.zeros(E, device=env.device)
    fell = torch.zeros(E, dtype=torch.bool, device=env.device)
    ep_steps = torch.zeros(E, device=env.device)
    obs = env.get_observations()
    digests = {"0": observation_digest(obs)}  # after reset, then after steps 1, 10 and 100
    tol = env.cfg.reward.success_tolerance
    recorder = RolloutRecorder(env, video_envs) if video is not None else None
    with torch.inference_mode():
        for step in range(env.max_episode_length + 1):
            actions = policy(shuffle_features(obs, cuts))
            obs, reward, done, extras = env.step(actions)
            if step + 1 in (1, 10, 100):
                digests[str(step + 1)] = observation_digest(obs)
            live = ~finished
            ep_reward += reward * live
            now = done & live  # this env's (first) episode ends here: the env reports its outcome
            success = torch.where(now, env.last_episode_success.float(), success)
            goals = torch.where(now, env.last_episode_goals, goals)
            fell = torch.where(now, env.last_episode_fell, fell)
            ep_steps = torch.where(now, float(step + 1), ep_steps)
            finished |= done
            if recorder is not None and step < video_steps:
                recorder.capture()
            if step % 100 == 0:  # one host read per 100 steps
                print(f"  [{split}] step {step}: {int(finished.sum())}/{E} episodes finished", flush=True)
                if bool(finished.all()):
                    break
    if recorder is not None:
        recorder.close()
        print(f"  wrote {video} ({recorder.save(video)} frames)")
    ids = env.scene.object_id.long()
    rows = []
    for k, name in enumerate(names):
        m = ids == k
        rows.append(
            {
                "object": name,
                "episodes": int(m.sum()),
                "success_rate": float(success[m].mean()),
                "goal_reached_rate": float((goals[m] > 0).float().mean()),
                "successes_per_episode": float(goals[m].mean()),
                "mean_reward": float(ep_reward[m].mean()),
                "fall_rate": float(fell[m].float().mean()),
                "mean_episode_steps": float(ep_steps[m].mean()),
            }
        )
    summary = {"split": split, "objects": len(names), "episodes": E, "success_rate": float(success.mean()),
               "goal_reached_rate": float((goals > 0).float().mean()), "successes_per_episode": float(goals.mean()),
               "mean_reward": float(ep_reward.mean()), "fall_rate": float(fell.float().mean()),
               "mean_episode_steps": float(ep_steps.mean()), "success_tolerance": tol,
               "obs_sha256": digests}  # fmt: skip
    return summary, rows


def main(argv=None):
    from dexrep_warp.tasks.reorient import FEATURE_SETS  # what --shuffle may name

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--episodes_per_object", type=int, default=10)
    ap.add_argument("--splits", default="train,test")
    ap.add_argument("--device", default=None)
    ap.add_argument("--seed", type=int, default=1000, help="eval seed (spawn poses and goals)")
    ap.add_argument("--out", default=None, help="folder for eval.json / eval.md (default: the checkpoint's)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="env config overrides")
    ap.add_argument("--video", action="store_true", help="also write rollout_<split>.gif (300 steps)")
    ap.add_argument("--video_envs", type=int, default=1, help="envs in the video, tiled (one object each)")
    ap.add_argument("--shuffle", default="", help="features each env takes from the env before it (ablation): "
                    f"some of {','.join(FEATURE_SETS)}")  # fmt: skip
    args = ap.parse_args(argv)
    shuffle = [n for n in args.shuffle.split(",") if n]
    unknown = [n for n in shuffle if n not in FEATURE_SETS]
    if unknown:  # before the env is built (minutes); whether this policy's observation has them is checked there
        raise SystemExit(f"--shuffle {','.join(unknown)}: unknown; use some of {','.join(FEATURE_SETS)}")
    if args.video_envs < 1:
        raise SystemExit(f"--video_envs {args.video_envs}: the video needs at least one env")
    ckpt = Path(args.checkpoint)
    cfg_path = ckpt.parent / "run_config.json"
    if not ckpt.is_file() or not cfg_path.is_file():
        raise SystemExit(f"--checkpoint {ckpt}: need the checkpoint and its run_config.json beside it")
    run_config = json.loads(cfg_path.read_text())
    device = args.device or ("cuda:0" if torch.cuda.is_available() else "cpu")
    results = {"checkpoint": str(ckpt), "obs": run_config["obs"], "task": run_config["task"], "seed": args.seed,
               "overrides": args.set, "shuffled": shuffle, "host": host_info(device), "splits": {}}  # fmt: skip
    out = Path(args.out or ckpt.parent)
    out.mkdir(parents=True, exist_ok=True)
    for split in args.splits.split(","):
        video = out / f"rollout_{split}.gif" if args.video else None
        summary, rows = evaluate_split(run_config, str(ckpt), split, args.episodes_per_object, device, args.seed,
                                       args.set, video, args.video_envs, shuffle=shuffle)  # fmt: skip
        results["splits"][split] = {"summary": summary, "objects": rows}
    (out / "eval.json").write_text(json.dumps(results, indent=1))
    ablation = f" (shuffled: {', '.join(shuffle)})" if shuffle else ""
    lines = [f"# {run_config['task']} / {run_config['obs']}: {ckpt.name}{ablation}", "",
             "| split | objects | episodes | success % (final pose) | goal reached % (authors' success) | "
             "successes / episode | mean reward | fell % | episode steps |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for split, r in results["splits"].items():
        s = r["summary"]
        lines.append(f"| {split} | {s['objects']} | {s['episodes']} | {100 * s['success_rate']:.1f} | "
                     f"{100 * s['goal_reached_rate']:.1f} | {s['successes_per_episode']:.2f} | "
                     f"{s['mean_reward']:.1f} | {100 * s['fall_rate']:.1f} | "
                     f"{s['mean_episode_steps']:.0f} |")  # fmt: skip
    for split, r in results["splits"].items():
        lines += ["", f"## {split}", "", "| object | success % (final pose) | goal reached % | successes / episode | "
                  "mean reward | fell % | episode steps |", "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        lines += [f"| {o['object']} | {100 * o['success_rate']:.1f} | {100 * o['goal_reached_rate']:.1f} | "
                  f"{o['successes_per_episode']:.2f} | {o['mean_reward']:.1f} | {100 * o['fall_rate']:.1f} | "
                  f"{o['mean_episode_steps']:.0f} |" for o in r["objects"]]  # fmt: skip
    (out / "eval.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[: 4 + len(results["splits"])]))
    print(f"wrote {out / 'eval.json'} and {out / 'eval.md'}")


if __name__ == "__main__":
    main()

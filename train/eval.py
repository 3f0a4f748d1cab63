"""Evaluate a trained policy on the seen (train) and unseen (test) objects of its task.

    python train/eval.py --checkpoint logs/reorient/RUN/model_4999.pt --episodes_per_object 100

Deterministic policy (the mean action), one episode per env, ``--episodes_per_object`` envs per object (objects
assigned round-robin and kept: no re-draw at reset), the env configured as in training (its run_config.json, then
--set env.<field>=...). Per object and per split: the task's per-episode metrics (reorientation: goal_reached_rate --
the episode reached at least one goal, the success rate of the authors' code and so of the paper's tables --,
goals_per_episode, final_pose_rate -- within tolerance at the last step, the paper's text --, fall_rate), with the
mean episode return and length. Prints the table and writes eval.json and eval.md to --out (default
logs/<task>/eval/<date>_<time>_<run>_<checkpoint>/). --video adds rollout_<split>.mp4 / .gif: the first 300 steps of
the first --video_envs envs (one object each), tiled. --shuffle FEATURES (of the task's feature sets) is a test-time
ablation: each env's policy sees those features of the env before it (another object, another episode; the same
distribution), so the drop in return and the rise in falls show how much the policy relies on them. eval.json also
keeps the host (the card, or the CPU model and the instruction set torch dispatches to; library versions) and, per
split, a digest of each observation group after reset and after steps 1, 10 and 100 (obs_sha256).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import time
from pathlib import Path

import torch

from dexrep_warp import cli
from dexrep_warp.cli import checked_main
from dexrep_warp.configs import apply_overrides, from_dict
from dexrep_warp.rl import runner_cfg_from_dict
from dexrep_warp.runs import RunError, read_checkpoint, read_run_config, runner_class, write_json_atomic


def feature_cuts(slices: dict[str, tuple[str, slice]], names: list[str]) -> list[tuple[str, slice]]:
    unknown = [n for n in names if n not in slices]
    if unknown:
        raise ValueError(f"--shuffle {','.join(unknown)}: not in this policy's observation; use some of "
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


def evaluate_split(spec, run_config: dict, checkpoint: str, split: str, per_object: int, device: str, seed: int,
                   overrides: list[str] = (), video: Path | None = None, video_envs: int = 1,
                   video_steps: int = 300, shuffle: list[str] = ()):  # fmt: skip
    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.tasks.render import RolloutRecorder

    names = mf.split_objects(spec.env.split_task, split)
    env_cfg = from_dict(type(spec.env_cfg()), run_config["env"], f"{checkpoint}: run_config.json env")
    env_cfg = apply_overrides(_Root(env_cfg), overrides).env
    env_cfg.device, env_cfg.seed, env_cfg.split = device, seed, split
    env_cfg.num_envs, env_cfg.objects = per_object * len(names), None
    env_cfg.scene.redraw_objects = False  # env e keeps object e % len(names) for the whole evaluation
    env = spec.env(env_cfg)
    policy = load_policy(env, run_config, checkpoint, device, seed)
    cuts = feature_cuts(env.observation_slices(), list(shuffle))
    E = env.num_envs
    finished = torch.zeros(E, dtype=torch.bool, device=env.device)
    outcome = {m: torch.zeros(E, device=env.device) for m in spec.metrics}
    ep_return = torch.zeros(E, device=env.device)
    ep_steps = torch.zeros(E, device=env.device)
    obs = env.get_observations()
    digests = {"0": observation_digest(obs)}  # after reset, then after steps 1, 10 and 100
    recorder = RolloutRecorder(env, video_envs) if video is not None else None
    with torch.inference_mode():
        for step in range(env.max_episode_length + 1):
            actions = policy(shuffle_features(obs, cuts))
            obs, reward, done, extras = env.step(actions)
            if step + 1 in (1, 10, 100):
                digests[str(step + 1)] = observation_digest(obs)
            live = ~finished
            ep_return += reward * live
            now = done & live  # this env's (first) episode ends here: the env reports its outcome
            for m in spec.metrics:
                outcome[m] = torch.where(now, env.last_episode[m], outcome[m])
            ep_steps = torch.where(now, float(step + 1), ep_steps)
            finished |= done
            if recorder is not None and step < video_steps:
                recorder.capture()
            if step % 100 == 0:  # one host read per 100 steps
                print(f"  [{split}] step {step}: {int(finished.sum())}/{E} episodes finished", flush=True)
                if bool(finished.all()):
                    break
    if recorder is not None:
        paths = recorder.save(video)
        recorder.close()
        print(f"  wrote {', '.join(str(p) for p in paths)}")
    ids = env.scene.object_id.long()

    def stats(m):
        return {"episodes": int(m.sum()), **{k: float(v[m].mean()) for k, v in outcome.items()},
                "mean_return": float(ep_return[m].mean()), "mean_episode_steps": float(ep_steps[m].mean())}  # fmt: skip

    rows = [{"object": name, **stats(ids == k)} for k, name in enumerate(names)]
    summary = {"split": split, "objects": len(names), **stats(torch.ones_like(finished)), "obs_sha256": digests}
    return summary, rows


def load_policy(env, run_config: dict, checkpoint: str, device: str, seed: int = 0):
    """The checkpoint's deterministic policy on ``env``: the PPO actor, or a distilled student (the runner its
    run_config.json names; a GPU-trained checkpoint loads on the CPU too)."""
    agent = runner_cfg_from_dict(run_config["agent"], f"{checkpoint}: run_config.json agent")
    runner = runner_class(agent.class_name)(env, agent.to_rsl_rl(seed=seed), log_dir=None, device=device)
    try:
        runner.load(checkpoint, load_cfg=dict(agent.policy_load), map_location=device)
    except RuntimeError as e:  # a state dict of another network
        raise RunError(f"--checkpoint {checkpoint}: does not fit the policy its run_config.json describes "
                       f"({str(e).splitlines()[0][:100]})") from None  # fmt: skip
    return runner.get_inference_policy(device)


@dataclasses.dataclass
class _Root:
    """--set env.<field>=... on an env config alone."""

    env: object


def main(argv=None):
    return checked_main("eval.py", evaluate, argv)


def evaluate(argv=None):
    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.tasks import get_task

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--episodes_per_object", type=int, default=10)
    ap.add_argument("--splits", default="train,test", help="comma-separated splits of the task's objects")
    ap.add_argument("--device", default=None)
    ap.add_argument("--seed", type=int, default=1000, help="eval seed (spawn poses and goals)")
    ap.add_argument("--out", default=None, help="folder for eval.json / eval.md (default: under logs/<task>/eval/)")
    ap.add_argument("--log_root", default="logs")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="env.<field>=... overrides")
    ap.add_argument("--video", action="store_true", help="also write rollout_<split>.mp4 / .gif (300 steps)")
    ap.add_argument("--video_envs", type=int, default=1, help="envs in the video, tiled (one object each)")
    ap.add_argument("--shuffle", default="", help="features each env takes from the env before it (ablation)")
    args = ap.parse_args(argv)
    # everything checked before an env is built (minutes)
    if args.episodes_per_object < 1:
        raise ValueError(f"--episodes_per_object {args.episodes_per_object}: give at least 1")
    if args.video_envs < 1:
        raise ValueError(f"--video_envs {args.video_envs}: the video needs at least one env")
    for item in args.set:
        if not item.startswith("env."):
            raise ValueError(f"--set {item}: eval.py changes the env only (env.<field>=...)")
    read_checkpoint(args.checkpoint, "--checkpoint")
    run_config = read_run_config(args.checkpoint, "--checkpoint")
    spec = get_task(run_config["task"])
    splits = [s for s in args.splits.split(",") if s]
    known = mf.load_manifest()["splits"][spec.env.split_task]
    unknown = [s for s in splits if s not in known]
    if unknown or not splits:
        raise ValueError(f"--splits {args.splits}: task {spec.name!r} has the splits {sorted(known)}")
    shuffle = [n for n in args.shuffle.split(",") if n]
    unknown = [n for n in shuffle if n not in spec.feature_sets]
    if unknown:
        raise ValueError(f"--shuffle {','.join(unknown)}: unknown; use some of {','.join(spec.feature_sets)}")
    device = cli.device("--device", args.device) or ("cuda:0" if torch.cuda.is_available() else "cpu")
    ckpt = Path(args.checkpoint)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    else:
        stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
        out = Path(args.log_root) / spec.name / "eval" / f"{stamp}_{ckpt.parent.name}_{ckpt.stem}"
        out.mkdir(parents=True, exist_ok=False)
    results = {"checkpoint": str(ckpt), "task": spec.name, "obs": run_config["obs"], "seed": args.seed,
               "overrides": args.set, "shuffled": shuffle, "host": host_info(device), "splits": {}}  # fmt: skip
    try:
        for split in splits:
            video = out / f"rollout_{split}" if args.video else None
            summary, rows = evaluate_split(spec, run_config, str(ckpt), split, args.episodes_per_object, device,
                                           args.seed, args.set, video, args.video_envs, shuffle=shuffle)  # fmt: skip
            results["splits"][split] = {"summary": summary, "objects": rows}
    except BaseException:
        if not args.out and not any(out.iterdir()):  # the folder made for this evaluation, still empty
            out.rmdir()
        raise
    write_json_atomic(out / "eval.json", results)
    lines = report(results, spec.metrics, ckpt)
    (out / "eval.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[: 4 + len(results["splits"])]))
    print(f"wrote {out / 'eval.json'} and {out / 'eval.md'}")


def report(results: dict, metrics: tuple[str, ...], ckpt: Path) -> list[str]:
    """eval.md: the summary per split, then per object; rates in %, counts and returns as they are."""
    ablation = f" (shuffled: {', '.join(results['shuffled'])})" if results["shuffled"] else ""

    def cell(k, v):
        return f"{100 * v:.1f}" if k.endswith("_rate") else f"{v:.2f}"

    cols = [*metrics, "mean_return", "mean_episode_steps"]
    heads = [c.replace("_rate", " %") for c in cols]
    lines = [f"# {results['task']} / {results['obs']}: {ckpt.name}{ablation}", "",
             "| split | objects | episodes | " + " | ".join(heads) + " |",
             "|---|---:|---:|" + "---:|" * len(cols)]  # fmt: skip
    for split, r in results["splits"].items():
        s = r["summary"]
        cells = " | ".join(cell(c, s[c]) for c in cols)
        lines.append(f"| {split} | {s['objects']} | {s['episodes']} | {cells} |")
    for split, r in results["splits"].items():
        lines += ["", f"## {split}", "", "| object | episodes | " + " | ".join(heads) + " |",
                  "|---|---:|" + "---:|" * len(cols)]  # fmt: skip
        lines += [f"| {o['object']} | {o['episodes']} | " + " | ".join(cell(c, o[c]) for c in cols) + " |"
                  for o in r["objects"]]  # fmt: skip
    return lines


if __name__ == "__main__":
    main()

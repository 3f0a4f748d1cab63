"""Human grasp demonstrations for the Adroit: MyoDM's GRAB clips retargeted, one .npz per grasp train object.

    python train/make_demos.py                                  # every grasp train object with a clip -> logs/demos/
    python train/make_demos.py --objects mug,apple --out demos/
    python train/make_demos.py --objects mug --clip mug_pass1   # one clip instead of the best of the object's clips
    python train/make_demos.py --replay                         # + replay them in the grasp env, keep those that lift
    python train/make_demos.py --replay_only --out logs/demos   # replay the demos already in OUT
    python train/make_demos.py --objects apple --pictures       # + OUT/pictures/apple.png: human and Adroit grasp
    python train/make_demos.py --replay_only --copies 20        # + 20 noisy copies of each demo replayed

Per object: its MyoDM clips (envpool-assets-mujoco-large 0.4.0) cropped from the hand within --approach of the object
to the lift (the object --lift_height above its rest), the MyoHand's keypoints in the object frame, each clip placed
where the Adroit's arm follows it best, the best one retargeted frame by frame (dexrep_warp/demos/, docs/demos.md).
Writes OUT/<object>.npz and OUT/summary.json, and prints the per-frame error statistics. ``--replay`` then plays
every demo in the grasp env (dexrep_warp/demos/replay.py) and writes OUT/replay.json (per demo: kept, the object's
rise) and, per kept demo, OUT/pairs/<object>.npz (its observation groups of --obs and actions: what run.py --demos
OUT/pairs reads, dexrep_warp.dapg). Grasp test objects are refused: demonstrations never see the test split. Bad input
is one line and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dexrep_warp.cli import checked_main, positive
from dexrep_warp.demos.split import NO_CLIP, check_train_object

PROG = "make_demos.py"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's usage errors are bad input too: one line, exit code 2
        raise ValueError(message)


def parse(argv):
    p = _Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--objects", default="all", help="comma-separated grasp train objects, or all (default)")
    p.add_argument("--clip", default=None, help="one clip, e.g. mug_pass1 (with a single --objects)")
    p.add_argument("--out", default="logs/demos", help="output folder (default logs/demos)")
    p.add_argument("--lift_height", type=float, default=0.05, help="m above the rest height that ends a demo")
    p.add_argument("--approach", type=float, default=0.10, help="m from the object at which a demo starts")
    p.add_argument("--max_frames", type=int, default=None, help="keep the last N frames of each crop")
    p.add_argument("--smooth", type=float, default=None, help="weight of ||q_t - q_{t-1}||^2 (default 0.03)")
    p.add_argument(
        "--press", type=float, default=0.0, help="m the fingertip targets sit inside the surface (default 0)"
    )
    p.add_argument("--replay", action="store_true", help="replay the demos in the grasp env and keep those that lift")
    p.add_argument("--replay_only", action="store_true", help="replay the demos already in --out; make none")
    p.add_argument(
        "--copies",
        type=int,
        default=0,
        help="replay this many noisy copies of each demo too (correlated joint noise), keep those that lift",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.05,
        help="the copies' noise: std as a fraction of each joint's half range (default 0.05)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the copies' noise (default 0)")
    p.add_argument("--pictures", action="store_true",
                   help="also draw each demo's lift frame, the MyoHand beside the Adroit, as OUT/pictures/<object>.png "
                        "(MuJoCo's renderer: EGL, or MUJOCO_GL=osmesa)")  # fmt: skip
    p.add_argument("--device", default="cpu", help="the replay env's device (default cpu)")
    p.add_argument("--obs", default="dexrep", help="observation preset recorded by the replay (grasp --obs presets)")
    args = p.parse_args(argv)
    positive("--lift_height", args.lift_height)
    positive("--approach", args.approach)
    if args.max_frames is not None and args.max_frames < 2:
        raise ValueError(f"--max_frames {args.max_frames}: give a whole number >= 2")
    if args.smooth is not None and not (np.isfinite(args.smooth) and args.smooth >= 0):
        raise ValueError(f"--smooth {args.smooth}: give a number >= 0")
    if args.copies < 0:
        raise ValueError(f"--copies {args.copies}: give a whole number >= 0")
    if not (np.isfinite(args.noise) and args.noise >= 0):
        raise ValueError(f"--noise {args.noise}: give a number >= 0")
    if args.copies and not (args.replay or args.replay_only):
        raise ValueError("--copies are replayed copies: add --replay (or --replay_only)")
    return args


def objects(text: str) -> list[str]:
    from dexrep_warp.assets.manifest import split_objects

    if text == "all":
        return [n for n in split_objects("grasp", "train") if n not in NO_CLIP]
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError(f"--objects {text!r}: give comma-separated grasp train objects, or all")
    for n in names:  # every name checked before any work: a test object is refused up front
        check_train_object(n)
        if n in NO_CLIP:
            raise ValueError(f"--objects {n}: {NO_CLIP[n]}")
    return names


def write_pairs(folder: Path, demos: list[dict], result) -> list[Path]:
    """The kept demos' (observation, action) pairs of a ReplayResult, one file per object (all its kept demos: the
    demo and its noisy copies; what run.py --demos reads, dexrep_warp.dapg), with the demo's clip, licence and
    attribution."""
    from dexrep_warp.dapg import save_demo_pairs

    paths = []
    for name in dict.fromkeys(d["object"] for d in demos):  # in the demos' order
        ids = [i for i, d in enumerate(demos) if d["object"] == name]
        rows = np.isin(result.demo, ids)
        if rows.any():
            demo = demos[ids[0]]
            obs = {g: v[rows] for g, v in result.pairs.items()}
            paths.append(save_demo_pairs(folder / f"{name}.npz", obs, result.actions[rows], object=name,
                                         clip=str(demo["clip"]), licence=str(demo["licence"]),
                                         attribution=str(demo["attribution"])))  # fmt: skip
    return paths


def replay(out: Path, names: list[str], device: str, obs: str, copies: int = 0, noise: float = 0.05,
           seed: int = 0) -> dict:  # fmt: skip
    """Replay OUT/<name>.npz and ``copies`` noisy copies of each (replay.noisy_copy, ``noise``) in one grasp env (one
    env per demo) -> OUT/replay.json, OUT/pairs/<name>.npz."""
    from dexrep_warp.demos.io import load_demo
    from dexrep_warp.demos.replay import ReplayCfg, noisy_copy, replay_demos, replay_steps
    from dexrep_warp.tasks import get_task

    rng = np.random.default_rng(seed)
    originals = [load_demo(out / f"{n}.npz") for n in names]
    demos = [d | {"copy": 0} for d in originals]
    demos += [noisy_copy(d, noise, rng) | {"copy": k} for k in range(1, copies + 1) for d in originals]
    spec = get_task("grasp")
    if obs not in spec.obs_presets:
        raise ValueError(f"--obs {obs}: use one of {sorted(spec.obs_presets)}")
    cfg = spec.env_cfg()
    cfg.device, cfg.obs, cfg.num_envs, cfg.objects = device, obs, len(demos), tuple(d["object"] for d in demos)
    # the replay's episodes outlast the longest demo (its pause before lift-off and hold included): the time-out
    # resets an env at its episode's last step
    control_dt = cfg.scene.control_dt
    cfg.episode_length = max(cfg.episode_length, 1 + max(replay_steps(d, ReplayCfg(), control_dt) for d in demos))
    t0 = time.time()
    result = replay_demos(spec.env(cfg, verbose=False), demos, ReplayCfg())
    outcome = zip(result.objects, [d["copy"] for d in demos], result.kept, result.lift, result.max_lift, result.steps)
    rows = [{"object": o, "copy": c, "kept": bool(k), "lift_m": float(lift), "max_lift_m": float(m), "steps": int(s)}
            for o, c, k, lift, m, s in outcome]  # fmt: skip
    kept = {n: sum(r["kept"] for r in rows if r["object"] == n) for n in names}
    report = {"demos": rows, "kept": int(result.kept.sum()), "replayed": len(rows), "kept_per_object": kept,
              "settings": vars(ReplayCfg()) | {"copies": copies, "noise": noise, "seed": seed}, "obs": obs,
              "seconds": time.time() - t0}  # fmt: skip
    (out / "replay.json").write_text(json.dumps(report, indent=1) + "\n")
    write_pairs(out / "pairs", demos, result)
    for r in rows:
        copy = f" copy {r['copy']:2d}" if copies else ""
        print(f"replay {r['object']:14s}{copy} {'kept' if r['kept'] else 'dropped':7s} rise {100 * r['lift_m']:5.1f} "
              f"cm (highest {100 * r['max_lift_m']:5.1f} cm, {r['steps']} steps)")  # fmt: skip
    if copies:
        print("replay: kept per object " + ", ".join(f"{n} {k}" for n, k in kept.items()))
    pairs = len(result.actions)
    print(f"replay: {report['kept']} of {len(rows)} demos kept ({pairs} pairs), {report['seconds']:.0f} s")
    return report


def pictures(out: Path, names: list[str]) -> list[Path]:
    """OUT/pictures/<object>.png of each demo in OUT: its lift frame, the human grasp beside the retargeted one."""
    import imageio.v3 as iio

    from dexrep_warp.demos.io import load_demo
    from dexrep_warp.demos.picture import grasp_picture

    (out / "pictures").mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        path = out / "pictures" / f"{name}.png"
        iio.imwrite(path, grasp_picture(load_demo(out / f"{name}.npz")))
        paths.append(path)
    print(f"pictures: {len(paths)} in {out / 'pictures'}")
    return paths


def run(argv=None):
    args = parse(sys.argv[1:] if argv is None else argv)
    names = objects(args.objects)
    if args.clip is not None and len(names) != 1:
        raise ValueError("--clip takes a single --objects name")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file; give a folder")
    if args.replay_only:
        missing = [n for n in names if not (out / f"{n}.npz").is_file()]
        if missing:
            raise ValueError(f"--replay_only: no demo file for {missing} in {out}; make them first (without it)")
        report = {"replay": replay(out, names, args.device, args.obs, args.copies, args.noise, args.seed)}
        if args.pictures:
            report["pictures"] = [str(p) for p in pictures(out, names)]
        return report

    from dexrep_warp.demos.io import save_demo
    from dexrep_warp.demos.myodm import MyoHandKinematics
    from dexrep_warp.demos.pipeline import make_object_demo, summary
    from dexrep_warp.demos.retarget import AdroitRetargeter

    retargeter = AdroitRetargeter(press=args.press, **({} if args.smooth is None else {"smooth": args.smooth}))
    kinematics = MyoHandKinematics()
    rows, frames = [], {"keypoint": [], "wrist": [], "finger": [], "object": [], "penetration": [], "step": []}
    print(f"{len(names)} object(s) -> {out}/ (hand scale k = {retargeter.scale:.3f})")
    for name in names:
        t0 = time.time()
        demo, result, info = make_object_demo(
            name,
            clip=args.clip,
            lift_height=args.lift_height,
            approach_distance=args.approach,
            max_frames=args.max_frames,
            retargeter=retargeter,
            kinematics=kinematics,
        )
        path = save_demo(out / f"{name}.npz", demo, result, info)
        row = summary(demo, result) | {"file": path.name, "seconds": time.time() - t0}
        rows.append(row)
        for key, values in (
            ("keypoint", result.keypoint_error),
            ("wrist", result.vector_error[:, 0]),
            ("finger", result.vector_error[:, 1]),
            ("object", result.vector_error[:, 2]),
            ("penetration", result.penetration.max(axis=1)),
        ):
            frames[key].extend((1e3 * values).tolist())
        frames["step"].extend(np.abs(np.diff(result.q, axis=0)).max(axis=1).tolist())
        print(
            f"{name:14s} {demo.clip:22s} {len(demo.frames):3d} frames, medians: keypoints"
            f" {row['keypoint_error_mm_median']:5.1f}, vectors wrist {row['wrist_vector_error_mm_median']:5.1f}"
            f" finger {row['finger_vector_error_mm_median']:5.1f}"
            f" object {row['object_vector_error_mm_median']:5.1f} mm;"
            f" penetration max {row['penetration_mm_max']:4.1f} mm, step max {row['max_joint_step']:.3f}"
            f" (yaw {row['placement']['yaw_deg']:+.0f} deg, {row['seconds']:.0f} s)",
            flush=True,
        )
    stats = {
        key: {
            "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)),
            "max": float(np.max(v)),
        }
        for key, v in frames.items()
    }
    report = {"objects": rows, "per_frame": stats, "frames": len(frames["keypoint"]), "settings": vars(args)}
    (out / "summary.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"{len(rows)} demo(s), {len(frames['keypoint'])} frames; per frame (median / p90 / max):")
    for key, unit in (
        ("keypoint", "mm"),
        ("wrist", "mm"),
        ("finger", "mm"),
        ("object", "mm"),
        ("penetration", "mm"),
        ("step", "rad or m"),
    ):
        s = stats[key]
        print(f"  {key:12s} {s['median']:7.3f} / {s['p90']:7.3f} / {s['max']:7.3f} {unit}")
    if args.replay:
        report["replay"] = replay(out, names, args.device, args.obs, args.copies, args.noise, args.seed)
    if args.pictures:
        report["pictures"] = [str(p) for p in pictures(out, names)]
    return report


def main(argv=None):
    return checked_main(PROG, run, argv)


if __name__ == "__main__":
    main()

"""Throughput of the reorientation env, stage by stage, on one GPU.

    python train/bench_env.py --num_envs 1024,4096,8192 --out $OUT

Per env count, in one process on one card (CUDA events, median of --reps control steps after warm-up):
  mjwarp     raw mujoco_warp.step on the scene's own Model/Data, `substeps` per control step (the floor)
  physics    Newton SolverMuJoCo, the env's CUDA graph (targets -> substeps)
  env        the full env step: physics + rewards + resets (objects re-drawn) + DexRep (cached Local-Geo) + obs
  env[objects fixed]  the same with each env's object kept for the run (no re-draw at reset)
  env+policy the env step plus DexRep actor inference on its observations
  env[per_step] the full env step with the authors' per-step Local-Geo encoder (bf16)
and the peak GPU memory. Writes bench_env.json (records: name, card, commit, envs, value, unit) and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
import warp as wp

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "train"))
from bench_dexrep import time_cuda  # noqa: E402


def time_steps(fn, reps: int) -> float:
    """Median ms per call (CUDA events on the current stream, after 5 warm-up calls)."""
    return statistics.median(time_cuda(fn, reps, warmup=5))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num_envs", default="1024,4096,8192")
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--encoder", default=None, help="Local-Geo weights (default: shipped, else random init)")
    ap.add_argument("--out", default=os.environ.get("OUT", "."))
    ap.add_argument("--commit", default=os.environ.get("GIT_COMMIT", "unknown"))
    args = ap.parse_args(argv)
    if not torch.cuda.is_available():
        sys.exit("bench_env: needs a CUDA device")
    import mujoco_warp as mjw

    from dexrep_warp import localgeo as lg
    from dexrep_warp.policy import DexRepModel
    from dexrep_warp.tasks.agents import reorient_ppo
    from dexrep_warp.tasks.reorient import ReorientEnv, ReorientEnvCfg

    wp.config.quiet = True
    card = torch.cuda.get_device_name(0)
    encoder = args.encoder
    if encoder is None and not lg.SHIPPED_ENCODER.is_file():
        encoder = "/tmp/random_encoder.pt"
        lg.save_encoder(encoder, lg.PointNetEncoder())
        print("bench_env: no shipped encoder yet; a random-init encoder has the same cost")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records, rows = [], []

    def record(name, envs, value, unit, **extra):
        records.append({"name": name, "card": card, "commit": args.commit, "envs": envs, "value": round(value, 4),
                        "unit": unit, **extra})  # fmt: skip

    def bench_one(E: int) -> None:
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
        t0 = time.time()
        env = ReorientEnv(ReorientEnvCfg(num_envs=E, device="cuda:0", localgeo_encoder=encoder))
        build_s = time.time() - t0
        sc = env.scene
        torch.cuda.set_stream(env._stream)  # time on the stream Warp launches on (the env's own)
        substeps = sc.cfg.substeps
        print(f"[{E} envs] built in {build_s:.0f} s; {len(sc.object_names)} objects", flush=True)
        actions = torch.zeros(E, env.num_actions, device=env.device)
        gen = torch.Generator(device=env.device).manual_seed(0)

        def random_actions():
            actions.uniform_(-1.0, 1.0, generator=gen)

        # raw mujoco_warp on the same Model/Data, captured like the env's physics
        m, d = sc.solver.mjw_model, sc.solver.mjw_data

        def raw():
            for _ in range(substeps):
                mjw.step(m, d)

        raw()
        with wp.ScopedCapture() as cap:
            raw()
        raw_graph = cap.graph
        ms_raw = time_steps(lambda: wp.capture_launch(raw_graph), args.reps)

        def physics():
            random_actions()
            sc.set_targets(sc.actuator_lower + 0.5 * (actions + 1) * (sc.actuator_upper - sc.actuator_lower))
            sc.simulate()

        ms_phys = time_steps(physics, args.reps)
        env.reset()

        def env_step():
            random_actions()
            env.step(actions)

        ms_env = time_steps(env_step, args.reps)
        redraw = env.cfg.scene.redraw_objects
        env.cfg.scene.redraw_objects = not redraw  # the other object assignment, same env
        ms_env_other = time_steps(env_step, args.reps)
        env.cfg.scene.redraw_objects = redraw
        cfg = reorient_ppo("paper", "dexrep")
        obs = env.get_observations()
        actor_cfg = {k: v for k, v in cfg["actor"].items() if k != "class_name"}
        actor = DexRepModel(obs, cfg["obs_groups"], "actor", env.num_actions, **actor_cfg).to(env.device).eval()

        @torch.inference_mode()
        def env_policy():
            a = actor(env.get_observations(), stochastic_output=True)
            env.step(a)

        ms_pol = time_steps(env_policy, args.reps)
        per_step = lg.LocalGeoFeatures(env.localgeo.encoder, env.clouds, mode="per_step", chunk=2048,
                                       dtype=torch.bfloat16)  # fmt: skip
        cached, env.localgeo = env.localgeo, per_step
        ms_env_ps = time_steps(env_step, max(10, args.reps // 5))
        env.localgeo = cached
        peak = torch.cuda.max_memory_allocated() / 2**30
        unstable = int(env._unstable_total)
        other = "env[objects fixed]" if redraw else "env[objects re-drawn]"
        stages = [("mjwarp", ms_raw), ("physics", ms_phys), ("env", ms_env), (other, ms_env_other),
                  ("env+policy", ms_pol), ("env[per_step bf16]", ms_env_ps)]  # fmt: skip
        for name, ms in stages:
            rate = E / (ms * 1e-3)
            rows.append((E, name, ms, rate))
            print(f"[{E} envs] {name:20s} {ms:8.3f} ms/step  {rate:12,.0f} env-steps/s", flush=True)
            record(f"env_step_ms[{name}]", E, ms, "ms")
            record(f"env_steps_per_s[{name}]", E, rate, "env-steps/s")
        ratio = ms_phys / ms_env
        print(f"[{E} envs] env/physics throughput ratio {ratio:.3f}; peak torch memory {peak:.1f} GiB; "
              f"unstable resets {unstable}", flush=True)  # fmt: skip
        record("env_vs_physics_throughput", E, ratio, "ratio")
        record("peak_torch_memory", E, peak, "GiB")
        record("build_time", E, build_s, "s")
        torch.cuda.set_stream(torch.cuda.default_stream())

    for E in [int(x) for x in args.num_envs.split(",")]:
        try:
            bench_one(E)
        except RuntimeError as e:  # e.g. contact capacity: record it and go on with the next size
            print(f"[{E} envs] FAILED: {e}", flush=True)
            records.append({"name": "failed", "card": card, "commit": args.commit, "envs": E, "error": str(e)})
            torch.cuda.set_stream(torch.cuda.default_stream())
        (out / "bench_env.json").write_text(json.dumps(records, indent=1))

    lines = [f"Reorientation env throughput, card {card}, commit {args.commit}", "",
             "| envs | stage | ms / control step | env-steps/s |", "|---:|---|---:|---:|"]  # fmt: skip
    lines += [f"| {E} | {n} | {ms:.3f} | {rate:,.0f} |" for E, n, ms, rate in rows]
    (out / "bench_env.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_env.json'} and .md")


if __name__ == "__main__":
    main()

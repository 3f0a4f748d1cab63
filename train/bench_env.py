"""Throughput of the reorientation env, stage by stage, on one GPU.

    python train/bench_env.py --num_envs 1024,4096,8192 --out $OUT

Per env count, in one process on one card (CUDA events, median of --reps control steps after warm-up). Every stage
runs in the state that --settle_steps env steps with random actions (resets included) leave, since the physics' cost
depends on it (6.0 contacts per world after env steps against 4.1 on the freshly built scene: +20 % physics time,
docs/benchmarks.md):
  mjwarp     raw mujoco_warp.step on the scene's own Model/Data, `substeps` per control step, the post-constraint
             RNE (fingertip forces) on the last one as in the env (the floor); mjwarp[no rne] without it
  physics    Newton SolverMuJoCo, the env's CUDA graph (targets -> substeps)
  env        the full env step: physics + rewards + resets (objects re-drawn) + DexRep (cached Local-Geo) + obs
  env[objects fixed]  the same with each env's object kept for the run (no re-draw at reset)
  env+policy the env step plus DexRep actor inference on its observations
  redraw_objects[row copy]  the reset's object re-draw alone; notify_model_changed[set_const] what it replaced
  env[per_step bf16]  the full env step with the authors' per-step Local-Geo encoder (bf16 autocast)
  env[step graph], env+policy[step graph] (GPU) the same with the whole control step as one CUDA graph
             (HandEnvCfg.step_graph)
  physics[in torch graph] (GPU) the physics alone, captured into a torch CUDA graph as the step graph captures it
  physics[last]  Newton's graph again at the end: how far the state drifted over the stages
After each stage the mean solver iterations and contacts per world; then the per-part breakdown of the env step
(breakdown_env_step) and the peak GPU memory. Writes bench_env.json
(records: name, card, commit, envs, value, unit) and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import traceback
from pathlib import Path

import torch
import warp as wp

from dexrep_warp import cli
from dexrep_warp.cli import checked_main

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "train"))
from bench_dexrep import time_cpu, time_cuda  # noqa: E402

ON_GPU = torch.cuda.is_available()


def time_steps(fn, reps: int) -> float:
    """Median ms per call (CUDA events on the current stream, after 5 warm-up calls; wall clock on the CPU)."""
    return statistics.median(time_cuda(fn, reps, warmup=5) if ON_GPU else time_cpu(fn, reps))


ENV_STEP_PARTS = ("scene.simulate", "_unstable", "_log", "_reset_envs", "_compute_features", "_observations")


def _wrap_parts(env, wrap) -> list:
    """Replace each part of HandEnv._step (an env or scene method) by wrap(label, method); returns the owners."""
    owners = []
    for name in ENV_STEP_PARTS:
        owner = env.scene if name.startswith("scene.") else env
        attr = name.split(".")[-1]
        setattr(owner, attr, wrap(name, getattr(owner, attr)))
        owners.append((owner, attr))
    return owners


def _unwrap_parts(owners) -> None:
    for owner, attr in owners:
        delattr(owner, attr)  # back to the class's method


def breakdown_env_step(env, env_step, path: Path, steps: int = 20) -> dict[str, float]:
    """Where an env step's time goes: ms per step in each part of HandEnv._step, and the rest ("other":
    clamping and scaling actions, the reward, goal refresh).

    On the GPU, CUDA events around each part on the env's stream: a part's time is its span on the GPU
    timeline, so it includes any wait for the CPU to issue its kernels (a launch-bound part shows here as
    long as its CPU time). Then a torch-profiler pass over a few steps, written to ``path``: per part the CPU
    time to issue it and the GPU time of its kernels (Warp's too, as CUPTI sees every kernel), and the
    kernel table.
    """
    from torch.profiler import ProfilerActivity, profile, record_function

    spans: dict[str, list] = {name: [] for name in ENV_STEP_PARTS}

    def timed(label, fn):
        def wrapped(*a, **k):
            if ON_GPU:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                out = fn(*a, **k)
                end.record()
                spans[label].append((start, end))
            else:
                t0 = time.perf_counter()
                out = fn(*a, **k)
                wp.synchronize()
                spans[label].append(1e3 * (time.perf_counter() - t0))
            return out

        return wrapped

    parts: dict[str, float] = {}
    owners = _wrap_parts(env, timed)
    try:
        env_step()
        for v in spans.values():
            v.clear()
        total = statistics.fmean(time_cuda(env_step, steps, warmup=0) if ON_GPU else time_cpu(env_step, steps, 0))
        for name, v in spans.items():
            ms = [a.elapsed_time(b) for a, b in v] if ON_GPU else v
            parts[name] = sum(ms) / steps
        parts["other"] = total - sum(parts.values())
        parts["total"] = total
    finally:
        _unwrap_parts(owners)

    def named(label, fn):
        def wrapped(*a, **k):
            with record_function(f"step.{label}"):
                return fn(*a, **k)

        return wrapped

    owners = _wrap_parts(env, named)
    try:
        activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if ON_GPU else [])
        prof_steps = 5
        with profile(activities=activities) as prof:
            for _ in range(prof_steps):
                with record_function("step.total"):
                    env_step()
            if ON_GPU:
                torch.cuda.synchronize()
        how = "on the GPU timeline (CUDA events" if ON_GPU else "(wall clock, a sync after each part"
        lines = [f"{env.num_envs} envs. Time of each part of the env step {how}, mean of {steps} steps):"]
        lines += [f"  {name:20s} {ms:8.3f} ms" for name, ms in parts.items()]
        lines.append(f"torch profiler, {prof_steps} steps: CPU ms to issue each part, GPU ms of its kernels, per step")
        ranges = [e for e in prof.key_averages() if e.key.startswith("step.")]
        for e in sorted(ranges, key=lambda e: -e.cpu_time_total):
            lines.append(f"  {e.key:26s} cpu {e.cpu_time_total / 1e3 / prof_steps:8.3f} ms  "
                         f"gpu {e.device_time_total / 1e3 / prof_steps:8.3f} ms")  # fmt: skip
        table = prof.key_averages().table(sort_by="device_time_total" if ON_GPU else "cpu_time_total", row_limit=40)
        path.write_text("\n".join(lines) + "\n\n" + table)
        print("\n".join(lines), flush=True)
    except Exception as e:  # a profiler failure must not cost the figures
        traceback.print_exc()
        print(f"breakdown_env_step: profiler FAILED: {type(e).__name__}: {e}", flush=True)
    finally:
        _unwrap_parts(owners)
    return parts


# the depth-camera stages: (camera.localgeo, camera.localgeo_every)
CAMERA_STAGES = (("cached", 1), ("partial", 1), ("partial", 4))


def camera_labels() -> list[str]:
    return [f"localgeo {g}" + (f" every {n}" if n > 1 else "") for g, n in CAMERA_STAGES]


def main(argv=None):
    return checked_main("bench_env.py", bench, argv)


def bench(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num_envs", default="1024,4096,8192")
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--settle_steps", type=int, default=300, help="env steps before the first stage (the state)")
    ap.add_argument("--encoder", default=None, help="Local-Geo weights (default: shipped, else random init)")
    ap.add_argument("--out", default=os.environ.get("OUT", "."))
    ap.add_argument("--commit", default=os.environ.get("GIT_COMMIT", "unknown"))
    args = ap.parse_args(argv)
    cli.number_list("--num_envs", args.num_envs, int)
    cli.at_least("--reps", args.reps, 1)
    cli.at_least("--settle_steps", args.settle_steps, 0)
    if args.encoder is not None and not Path(args.encoder).is_file():
        raise ValueError(f"--encoder {args.encoder}: no such file")
    if not ON_GPU:  # a dry run of every stage, so that the GPU call does not find the bugs
        print("bench_env: no GPU -- a small CPU dry run (4 envs, 4 objects, 3 reps); not the benchmark.")
        args.num_envs, args.reps, args.settle_steps = "4", 3, 5
    import mujoco_warp as mjw
    import newton

    import dexrep_warp as dw
    from dexrep_warp import localgeo as lg
    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.policy import DexRepModel
    from dexrep_warp.tasks.agents import PRESETS, ppo
    from dexrep_warp.tasks.reorient import OBS_PRESETS, ReorientEnv, ReorientEnvCfg

    wp.config.quiet = True
    card = torch.cuda.get_device_name(0) if ON_GPU else "cpu"
    device = "cuda:0" if ON_GPU else "cpu"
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
        cfg = ReorientEnvCfg(num_envs=E, device=device, localgeo_encoder=encoder)
        if ON_GPU:
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats()
        else:
            cfg.objects = tuple(mf.split_objects("reorient", cfg.split)[:E])
        t0 = time.time()
        env = ReorientEnv(cfg)
        build_s = time.time() - t0
        sc = env.scene
        if ON_GPU:
            torch.cuda.set_stream(env._stream)  # time on the stream Warp launches on (the env's own)
        substeps = sc.cfg.substeps
        print(f"[{E} envs] built in {build_s:.0f} s; {len(sc.object_names)} objects", flush=True)
        actions = torch.zeros(E, env.num_actions, device=env.device)
        gen = torch.Generator(device=env.device).manual_seed(0)

        def random_actions():
            actions.uniform_(-1.0, 1.0, generator=gen)

        def env_step():
            random_actions()
            env.step(actions)

        # raw mujoco_warp on the same Model/Data, captured like the env's physics
        m, d = sc.solver.mjw_model, sc.solver.mjw_data

        def raw(rne_on_last: bool):
            # the env's MuJoCo work: the post-constraint RNE (fingertip forces) on the last substep, or none
            for k in range(substeps):
                m.opt.run_rne_postconstraint = rne_on_last and k == substeps - 1
                mjw.step(m, d)

        results = {}

        def solver_state() -> tuple[float, float]:
            """Mean solver iterations over worlds (last substep) and contacts per world, now."""
            return float(sc.solver.mjw_data.solver_niter.numpy().mean()), float(sc.solver.mjw_data.nacon.numpy()[0]) / E

        env.reset()
        t0 = time.time()
        for _ in range(args.settle_steps):
            env_step()
        wp.synchronize()
        niter, contacts = solver_state()
        print(f"[{E} envs] settled: {args.settle_steps} env steps with random actions in {time.time() - t0:.0f} s "
              f"(then {niter:.1f} solver iterations, {contacts:.1f} contacts per world)", flush=True)  # fmt: skip
        record("solver_iterations[settled]", E, niter, "iterations (mean over worlds, last substep)")
        record("contacts_per_world[settled]", E, contacts, "contacts")

        def stage(name, fn, reps=args.reps):
            """Time one stage and report it at once, so that a later stage's failure keeps the earlier figures."""
            try:
                ms = time_steps(fn, reps)
            except Exception as e:  # record it and go on with the next stage
                traceback.print_exc()
                print(f"[{E} envs] {name}: FAILED: {type(e).__name__}: {e}", flush=True)
                records.append({"name": f"failed[{name}]", "card": card, "commit": args.commit, "envs": E,
                                "error": f"{type(e).__name__}: {e}"})  # fmt: skip
                return
            rate = E / (ms * 1e-3)
            results[name] = ms
            rows.append((E, name, ms, rate))
            # the physics' cost depends on the state (contacts, solver iterations to converge): what it was at the
            # end of the stage, so that stages timed in different states are not mistaken for different code
            niter, contacts = solver_state()
            print(f"[{E} envs] {name:20s} {ms:8.3f} ms/step  {rate:12,.0f} env-steps/s  "
                  f"(then {niter:.1f} solver iterations, {contacts:.1f} contacts per world)", flush=True)  # fmt: skip
            record(f"env_step_ms[{name}]", E, ms, "ms")
            record(f"env_steps_per_s[{name}]", E, rate, "env-steps/s")
            record(f"solver_iterations[{name}]", E, niter, "iterations (mean over worlds, last substep)")
            record(f"contacts_per_world[{name}]", E, contacts, "contacts")
            (out / "bench_env.json").write_text(json.dumps(records, indent=1))

        raw_graphs = {}  # captured on the first (warm-up) call, inside the timed stage's error handling

        def raw_captured(rne_on_last: bool):
            if not ON_GPU:
                return raw(rne_on_last)
            if rne_on_last not in raw_graphs:
                raw(rne_on_last)
                with wp.ScopedCapture() as cap:
                    raw(rne_on_last)
                raw_graphs[rne_on_last] = cap.graph
            wp.capture_launch(raw_graphs[rne_on_last])

        stage("mjwarp", lambda: raw_captured(True))
        stage("mjwarp[no rne]", lambda: raw_captured(False))

        def random_targets():
            random_actions()
            sc.set_targets(sc.actuator_lower + 0.5 * (actions + 1) * (sc.actuator_upper - sc.actuator_lower))

        def physics():
            random_targets()
            sc.simulate()

        stage("physics", physics)
        stage("env", env_step)
        # the same step with the plain scan instead of the default search (same features, other kernel)
        default_dexrep = env.dexrep["shadow"]
        hand = default_dexrep.hand
        other = "scan" if default_dexrep.nearest_search != "scan" else "chunks_block"
        other_hand = hand.with_config(nearest_search=other)
        names = sc.hands[0].world_body_names(sc.bodies_per_world)
        env.dexrep["shadow"] = dw.DexRepExtractor(other_hand, names, env.clouds, E)
        stage(f"env[{other} search]", env_step)
        env.dexrep["shadow"] = default_dexrep
        redraw = env.cfg.scene.redraw_objects
        env.cfg.scene.redraw_objects = not redraw  # the other object assignment, same env
        stage("env[objects fixed]" if redraw else "env[objects re-drawn]", env_step)
        env.cfg.scene.redraw_objects = redraw
        if redraw:  # the reset's object re-draw alone (half the envs), and the set_const it replaced
            pick = torch.empty(E, dtype=torch.long, device=env.device)

            def redraw_half():
                pick.random_(0, 2 * len(sc.object_names), generator=gen)
                sc.redraw_objects(torch.where(pick < len(sc.object_names), pick, -1))

            stage("redraw_objects[row copy]", redraw_half)
            flags = newton.ModelFlags.BODY_INERTIAL_PROPERTIES
            stage("notify_model_changed[set_const]", lambda: sc.solver.notify_model_changed(flags), 10)
        cfg = ppo(PRESETS[0], OBS_PRESETS["dexrep"]).to_rsl_rl(seed=0)  # the default preset's actor
        obs = env.get_observations()
        actor_cfg = {k: v for k, v in cfg["actor"].items() if k != "class_name"}
        actor = DexRepModel(obs, cfg["obs_groups"], "actor", env.num_actions, **actor_cfg).to(env.device).eval()

        @torch.inference_mode()
        def env_policy():
            a = actor(env.get_observations(), stochastic_output=True)
            env.step(a)

        stage("env+policy", env_policy)
        try:
            for part, ms in breakdown_env_step(env, env_step, out / f"profile_env_{E}.txt").items():
                record(f"env_step_part_ms[{part}]", E, ms, "ms")
        except Exception as e:
            traceback.print_exc()
            print(f"[{E} envs] breakdown: FAILED: {type(e).__name__}: {e}", flush=True)
        per_step = lg.LocalGeoFeatures(env.localgeo.encoder, env.clouds, mode="per_step", chunk=2048,
                                       dtype=torch.bfloat16)  # fmt: skip
        cached, env.localgeo = env.localgeo, per_step
        stage("env[per_step bf16]", env_step, max(10, args.reps // 5))
        env.localgeo = cached
        # the partial-cloud presets' depth camera (env.camera: 64 x 64 pixels per env), its capture and DexRep alone
        # and in the env step, for each way of computing Local-Geo (the encoder's passes: fewer reps)
        for (localgeo, every), label in zip(CAMERA_STAGES, camera_labels()):
            env.cfg.camera.localgeo_every = every
            reps = args.reps if localgeo == "cached" else max(10, args.reps // 5)
            try:
                cam = env.camera_features(sc.hands[0], localgeo)
            except Exception as e:
                traceback.print_exc()
                records.append({"name": f"failed[camera, {label}]", "card": card, "commit": args.commit, "envs": E,
                                "error": f"{type(e).__name__}: {e}"})  # fmt: skip
                continue
            env.cameras = {sc.hands[0].name: cam}  # computed by every env step from here on
            stage(f"camera+dexrep[{label}]", cam.compute_env, reps)
            stage(f"env[camera, {label}]", env_step, reps)
            env.cameras = {}
            del cam
        env.cfg.camera.localgeo_every = 1
        if ON_GPU:  # the whole control step as one CUDA graph (HandEnvCfg.step_graph); last: it is captured once
            env.cfg.step_graph = True
            stage("env[step graph]", env_step)
            stage("env+policy[step graph]", env_policy)
            env.cfg.step_graph = False
            # the physics alone inside a torch CUDA graph, as env[step graph] runs it: is that where its extra time is?
            outer = {}

            def physics_in_torch_graph():
                if "graph" not in outer:
                    graph = torch.cuda.CUDAGraph()
                    graph.register_generator_state(gen)
                    with torch.cuda.graph(graph, stream=env._stream, capture_error_mode="thread_local"):
                        with wp.ScopedCapture(device=device, stream=wp.get_stream(device), external=True):
                            random_targets()
                            sc.simulate(in_capture=True)
                    outer["graph"] = graph
                outer["graph"].replay()

            stage("physics[in torch graph]", physics_in_torch_graph)
        # Newton's graph again: against the first "physics", how far the state drifted over the stages (the physics
        # alone and the raw stages do not reset what falls)
        stage("physics[last]", physics)
        peak = torch.cuda.max_memory_allocated() / 2**30 if ON_GPU else 0.0
        unstable = int(env._unstable_total)
        for name, suffix in [("env", "")] + [(f"env[camera, {s}]", f"[camera, {s}]") for s in camera_labels()]:
            if "physics" in results and name in results:
                ratio = results["physics"] / results[name]
                print(f"[{E} envs] {name}/physics throughput ratio {ratio:.3f}", flush=True)
                record(f"env_vs_physics_throughput{suffix}", E, ratio, "ratio")
        print(f"[{E} envs] peak torch memory {peak:.1f} GiB; unstable resets {unstable}", flush=True)
        record("peak_torch_memory", E, peak, "GiB")
        record("build_time", E, build_s, "s")
        record("unstable_resets", E, unstable, "count")
        if ON_GPU:
            torch.cuda.set_stream(torch.cuda.default_stream())

    for E in [int(x) for x in args.num_envs.split(",")]:
        try:
            bench_one(E)
        except Exception as e:  # e.g. contact capacity: record it and go on with the next size
            traceback.print_exc()
            print(f"[{E} envs] FAILED: {type(e).__name__}: {e}", flush=True)
            records.append({"name": "failed", "card": card, "commit": args.commit, "envs": E,
                            "error": f"{type(e).__name__}: {e}"})  # fmt: skip
            if ON_GPU:
                torch.cuda.set_stream(torch.cuda.default_stream())
        (out / "bench_env.json").write_text(json.dumps(records, indent=1))

    lines = [f"Reorientation env throughput, card {card}, commit {args.commit}", "",
             "| envs | stage | ms / control step | env-steps/s |", "|---:|---|---:|---:|"]  # fmt: skip
    lines += [f"| {E} | {n} | {ms:.3f} | {rate:,.0f} |" for E, n, ms, rate in rows]
    (out / "bench_env.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_env.json'} and .md")


if __name__ == "__main__":
    main()

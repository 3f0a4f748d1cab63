"""Benchmark: Local-Geo features per env step, cached (per object) vs per-step (the authors' rotated clouds).

    python train/bench_localgeo.py                      # 8192 envs, 512 and 2048 points, fp32 and bf16
    python train/bench_localgeo.py --encoder dexrep_warp/weights/localgeo_encoder.pt

Per configuration it times, with CUDA events after warm-up (median of --reps): the encoder pass a step
needs (none in cached mode; every env's cloud rotated, normalised and encoded in per-step mode) plus the
Warp gather of each keypoint's nearest-point row into f_l (E, 64 n). It also records peak GPU memory and
checks that the two modes agree where they must (identity rotations). Writes bench_localgeo.json/.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import numpy as np
import torch
import warp as wp

import dexrep_warp as dw
from dexrep_warp import cli
from dexrep_warp.cli import checked_main
from dexrep_warp.localgeo import LocalGeoFeatures, PointNetEncoder, load_encoder

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_dexrep import SHADOW_BODIES, make_objects, make_scene, time_cpu, time_cuda  # noqa: E402


def main(argv=None):
    return checked_main("bench_localgeo.py", bench, argv)


def bench(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num_envs", type=int, default=8192)
    ap.add_argument("--num_points", default="512,2048", help="cloud sizes to compare")
    ap.add_argument("--num_objects", type=int, default=25)
    ap.add_argument("--chunks", default="512,2048", help="envs per encoder call in per-step mode")
    ap.add_argument("--encoder", default=None, help="encoder weights (default: random init, same cost)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", default=os.environ.get("OUT", "."))
    ap.add_argument("--commit", default=os.environ.get("GIT_COMMIT", "unknown"))
    args = ap.parse_args(argv)
    for flag in ("num_envs", "num_objects", "reps"):
        cli.at_least(f"--{flag}", getattr(args, flag), 1)
    cli.number_list("--num_points", args.num_points, int)
    cli.number_list("--chunks", args.chunks, int)
    if args.encoder is not None and not Path(args.encoder).is_file():
        raise ValueError(f"--encoder {args.encoder}: no such file")
    wp.config.quiet = True
    wp.init()
    on_gpu = torch.cuda.is_available() and wp.is_cuda_available()
    dev = "cuda:0" if on_gpu else "cpu"
    if not on_gpu:
        print("bench_localgeo: no GPU -- running a small CPU configuration (16 envs, 2 reps); not the benchmark.")
        args.num_envs, args.reps, args.num_objects, args.chunks = 16, 2, 3, "8"
    card = torch.cuda.get_device_name(dev) if on_gpu else "cpu"
    timer = time_cuda if on_gpu else time_cpu
    E = args.num_envs
    torch.manual_seed(0)
    encoder = (load_encoder(args.encoder, dev)[0] if args.encoder else PointNetEncoder().to(dev)).eval()
    torch.backends.cudnn.benchmark = True
    records, rows, failures = [], [], []
    print(f"device {dev} ({card}), {E} envs, commit {args.commit}")

    for P in [int(p) for p in args.num_points.split(",")]:
        rng = np.random.default_rng(P)
        points, normals = make_objects(args.num_objects, P, rng)
        obj_np, ids_np, bodies_np = make_scene(points, normals, E, dw.SHADOW_HAND, rng)
        clouds = dw.ObjectClouds(points, normals, dw.SHADOW_HAND.config.hash_cell_size, device=dev)
        ex = dw.DexRepExtractor(dw.SHADOW_HAND, SHADOW_BODIES, clouds, E)
        body_q, obj = torch.tensor(bodies_np, device=dev), torch.tensor(obj_np, device=dev)
        ids = torch.tensor(ids_np, device=dev)
        ex.compute(body_q, obj, ids)
        configs = [("cached", None, 0)] + [
            ("per_step", dtype, chunk)
            for dtype in (None, torch.bfloat16)
            for chunk in [int(c) for c in args.chunks.split(",")]
        ]
        identity = obj.clone()
        identity[:, 3:] = torch.tensor([0.0, 0.0, 0.0, 1.0], device=dev)
        cached_f_l = None
        for mode, dtype, chunk in configs:
            name = f"{mode}[P={P}" + ("" if mode == "cached" else f",{'bf16' if dtype else 'fp32'},chunk={chunk}") + "]"
            if on_gpu:
                torch.cuda.empty_cache()
                torch.cuda.reset_peak_memory_stats(dev)
            lg = LocalGeoFeatures(encoder, clouds, mode=mode, chunk=max(chunk, 1), dtype=dtype)

            def step(lg=lg, ex=ex, obj=obj, ids=ids):
                ex.gather_local_geo(lg(obj, ids) if lg.mode == "per_step" else lg())

            # agreement: with identity rotations the per-step rows equal the cached ones (fp32 only)
            if mode == "cached":
                cached_f_l = wp.to_torch(ex.gather_local_geo(lg())).clone()
                err = 0.0
            else:
                f_l = wp.to_torch(ex.gather_local_geo(lg(identity, ids)))
                err = float((f_l - cached_f_l).abs().max())
            ms = statistics.median(timer(step, args.reps))
            peak = torch.cuda.max_memory_allocated(dev) / 2**30 if on_gpu else 0.0
            rows.append((name, ms, peak, err))
            print(f"{name:40s} {ms:9.3f} ms   peak {peak:6.2f} GiB   |identity - cached| {err:.2e}", flush=True)
            common = {"card": card, "commit": args.commit, "envs": E, "points": P, "mode": mode}
            common["dtype"] = "bf16" if dtype else "fp32"
            records.append({"name": f"localgeo_step_{name}", "value": round(ms, 4), "unit": "ms", **common})
            records.append({"name": f"localgeo_peak_mem_{name}", "value": round(peak, 3), "unit": "GiB", **common})
            records.append({"name": f"localgeo_identity_vs_cached_{name}", "value": err, "unit": "max abs", **common})
            # fp32 must agree up to float (and on the GPU TF32 convolution) rounding; bf16 is only reported
            scale = float(cached_f_l.abs().max())
            if mode == "per_step" and dtype is None and not err <= 1e-2 * scale:
                failures.append(f"{name}: identity-pose per-step rows differ from the cached ones by {err:.2e}")
            del lg

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_localgeo.json").write_text(json.dumps(records, indent=1))
    lines = [
        f"Local-Geo per step, {E} envs, card {card}, commit {args.commit}",
        "",
        "| configuration | ms / step | peak GiB | max abs diff vs cached (identity pose) |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {n} | {ms:.3f} | {peak:.2f} | {err:.1e} |" for n, ms, peak, err in rows]
    (out / "bench_localgeo.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_localgeo.json'} and .md")
    if failures:
        raise SystemExit("bench_localgeo: CHECK FAILED: " + "; ".join(failures))


if __name__ == "__main__":
    main()

"""Benchmark: DexRep features for thousands of envs, Warp kernels vs a brute-force torch reference.

    python train/bench_dexrep.py                     # 8192 envs x 20 keypoints x 2048 points on cuda:0
    python train/bench_dexrep.py --num_envs 1024 --out /tmp/bench

Times with CUDA events after warm-up (median of --reps runs). The torch reference does what the authors'
code does: move the cloud to the world frame, torch.cdist keypoints x points (surface) and voxel centres x
points (their occupancy test), gather the nearest rows (Local-Geo). Both pipelines are checked against
each other on the same inputs before anything is timed. Without a GPU it runs a small CPU configuration
and says so (CPU timings are not the benchmark).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
import warp as wp
from scipy.spatial.transform import Rotation

import dexrep_warp as dw
from dexrep_warp import cli
from dexrep_warp.cli import checked_main
from dexrep_warp.quat import quat_rotate

# the bodies of a Shadow model that DexRep reads (plus the palm), named as in the OpenAI MJCF
_LINKS = dict.fromkeys([k.link for k in dw.SHADOW_HAND.keypoints] + [dw.SHADOW_HAND.anchor.link])
SHADOW_BODIES = ["robot0:palm"] + [f"robot0:{link}" for link in _LINKS]


# ----------------------------------------------------------------------------------------------- scene
def make_objects(num_objects: int, num_points: int, rng: np.random.Generator):
    """Hand-sized objects (4-12 cm): spheres, boxes, cylinders, capsules and random convex hulls."""
    meshes = []
    for k in range(num_objects):
        kind = k % 5
        if kind == 0:
            m = trimesh.creation.icosphere(subdivisions=3, radius=rng.uniform(0.02, 0.05))
        elif kind == 1:
            m = trimesh.creation.box(extents=rng.uniform(0.04, 0.12, size=3))
        elif kind == 2:
            m = trimesh.creation.cylinder(radius=rng.uniform(0.02, 0.04), height=rng.uniform(0.05, 0.12))
        elif kind == 3:
            m = trimesh.creation.capsule(radius=rng.uniform(0.015, 0.03), height=rng.uniform(0.03, 0.08))
        else:
            m = trimesh.convex.convex_hull(rng.normal(size=(60, 3)) * rng.uniform(0.015, 0.04, size=3))
        meshes.append(m)
    clouds = [dw.sample_surface(m, num_points, seed=k) for k, m in enumerate(meshes)]
    return [c[0] for c in clouds], [c[1] for c in clouds]


def make_scene(points, normals, num_envs: int, hand: dw.HandSpec, rng: np.random.Generator):
    """Object poses, object ids and body poses that look like in-hand manipulation.

    Keypoint bodies: 60 % within 2 cm of the surface, 25 % 2-8 cm away, 15 % 10-20 cm away (beyond
    sigma_max). The anchor sits within ~2 cm of the object centre, so the occupancy grid sees the object.
    """
    K = len(points)
    ids = rng.integers(0, K, num_envs).astype(np.int32)
    obj = np.zeros((num_envs, 7))
    obj[:, :3] = rng.normal(size=(num_envs, 3)) * 0.02
    obj[:, 3:] = Rotation.random(num_envs, random_state=int(rng.integers(1 << 30))).as_quat()
    rot = Rotation.from_quat(obj[:, 3:])
    B = len(SHADOW_BODIES)
    bodies = np.zeros((num_envs, B, 7))
    bodies[..., 3:] = (
        Rotation.random(num_envs * B, random_state=int(rng.integers(1 << 30))).as_quat().reshape(num_envs, B, 4)
    )
    band = rng.choice(3, size=(num_envs, B), p=[0.6, 0.25, 0.15])
    lo = np.array([0.0, 0.02, 0.10])[band]
    hi = np.array([0.02, 0.08, 0.20])[band]
    gap = rng.uniform(lo, hi)
    for e in range(num_envs):
        p, n = points[ids[e]], normals[ids[e]]
        pick = rng.integers(0, len(p), B)
        local = p[pick] + n[pick] * gap[e][:, None]
        bodies[e, :, :3] = rot[e].apply(local) + obj[e, :3]
    # place the anchor link so that its offset point lands near the object centre
    a = SHADOW_BODIES.index(f"robot0:{hand.anchor.link}")
    centers = np.stack([0.5 * (p.min(0) + p.max(0)) for p in points])[ids]
    target = rot.apply(centers) + obj[:, :3] + rng.normal(size=(num_envs, 3)) * 0.02
    bodies[:, a, :3] = target - Rotation.from_quat(bodies[:, a, 3:]).apply(np.array(hand.anchor.offset))
    return obj.astype(np.float32), ids, bodies.astype(np.float32)


# ------------------------------------------------------------------------------------ torch reference
class TorchDexRep:
    """The authors' brute-force pipeline on the GPU (cdist everywhere)."""

    def __init__(self, ex: dw.DexRepExtractor, points, normals, features: torch.Tensor, device):
        cfg = ex.config
        self.cfg = cfg
        self.P = max(len(p) for p in points)
        assert all(len(p) == self.P for p in points), "the torch reference needs equal point counts"
        self.cloud = torch.tensor(np.stack(points), dtype=torch.float32, device=device)
        self.normals = torch.tensor(np.stack(normals), dtype=torch.float32, device=device)
        self.normals = self.normals / self.normals.norm(dim=-1, keepdim=True)
        self.features = features.view(len(points), self.P, -1)
        self.kp_body = torch.tensor(ex.keypoint_body.numpy(), dtype=torch.long, device=device)
        self.kp_off = torch.tensor(ex.keypoint_offset.numpy(), device=device)
        self.anchor_body = ex.anchor_body
        self.anchor_off = torch.tensor(ex.hand.anchor.offset, dtype=torch.float32, device=device)
        R = cfg.resolution
        axis = (torch.arange(R, device=device, dtype=torch.float32) + 0.5 - 0.5 * R) * cfg.voxel_size
        self.centers = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)

    def __call__(self, body_q, obj, ids, occupancy_mode: str, chunk: int = 1024):
        cfg = self.cfg
        E = body_q.shape[0]
        links = body_q[:, self.kp_body]
        kp = links[..., :3] + quat_rotate(links[..., 3:], self.kp_off.expand(E, -1, -1))
        q_obj = obj[:, None, 3:]
        cloud_w = quat_rotate(q_obj, self.cloud[ids]) + obj[:, None, :3]
        d, idx = torch.cdist(kp, cloud_w).min(dim=-1)
        inside = d <= cfg.sigma_max
        nrm = quat_rotate(q_obj, torch.gather(self.normals[ids], 1, idx[..., None].expand(-1, -1, 3)))
        nrm = nrm * inside[..., None]
        dist = torch.clamp(d, max=cfg.sigma_max) / cfg.sigma_max
        surface = torch.cat([nrm.reshape(E, -1), dist], dim=1)
        a = body_q[:, self.anchor_body]
        a_pos = a[:, :3] + quat_rotate(a[:, 3:], self.anchor_off.expand(E, -1))
        a_inv = torch.cat([-a[:, 3:6], a[:, 6:7]], dim=1)[:, None]
        R = cfg.resolution
        if occupancy_mode == "any_point":
            local = quat_rotate(a_inv, cloud_w - a_pos[:, None])
            g = torch.floor(local / cfg.voxel_size + 0.5 * R).long()
            ok = ((g >= 0) & (g < R)).all(-1)
            flat = (g[..., 0] * R + g[..., 1]) * R + g[..., 2]
            occ = torch.zeros(E, R**3 + 1, device=body_q.device)
            occ.scatter_(1, torch.where(ok, flat, R**3), 1.0)
            occ = occ[:, : R**3]
        else:
            occ = torch.empty(E, R**3, device=body_q.device)
            for s in range(0, E, chunk):
                c_w = quat_rotate(a[s : s + chunk, None, 3:], self.centers.expand(min(chunk, E - s), -1, -1))
                c_w = c_w + a_pos[s : s + chunk, None]
                dmin = torch.cdist(c_w, cloud_w[s : s + chunk]).min(dim=-1).values
                occ[s : s + chunk] = (dmin <= 0.5 * cfg.voxel_size).float()
        rows = torch.gather(self.features[ids], 1, idx[..., None].expand(-1, -1, self.features.shape[-1]))
        local_geo = (rows * inside[..., None]).reshape(E, -1)
        return surface, occ, local_geo, torch.where(inside, idx, -1)


# ----------------------------------------------------------------------------------------------- timing
def time_cuda(fn, reps: int, warmup: int = 3) -> list[float]:
    """Per-call milliseconds measured with CUDA events on the current torch stream."""
    for _ in range(warmup):
        fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(reps):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        end.synchronize()
        times.append(start.elapsed_time(end))
    return times


def time_cpu(fn, reps: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(1e3 * (time.perf_counter() - t0))
    return times


def measured_bandwidth(device) -> float:
    """Device-to-device copy bandwidth in GB/s (read + write), the floor's yardstick."""
    n = 256 * 1024 * 1024 // 4
    a = torch.empty(n, device=device)
    b = torch.empty(n, device=device)
    ms = statistics.median(time_cuda(lambda: b.copy_(a), 20))
    return 2 * a.numel() * 4 / (ms * 1e-3) / 1e9


def main(argv=None):
    return checked_main("bench_dexrep.py", bench, argv)


def bench(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num_envs", type=int, default=8192)
    ap.add_argument("--num_points", type=int, default=2048)
    ap.add_argument("--num_objects", type=int, default=25)
    ap.add_argument("--feature_dim", type=int, default=64)
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--device", default=None, help="cuda:0 (default when available) or cpu")
    ap.add_argument("--cell_sizes", default="0.01,0.02,0.04,0.08", help="hash-grid cell widths to compare (m)")
    ap.add_argument("--scan_splits", default="1,4,8,16,32", help="threads per keypoint of the scan to compare")
    ap.add_argument("--chunk_splits", default="1,2,4,8", help="threads per keypoint of the chunked search to compare")
    ap.add_argument("--out", default=os.environ.get("OUT", "."), help="folder for bench_dexrep.json/.md")
    ap.add_argument("--commit", default=os.environ.get("GIT_COMMIT", "unknown"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for flag in ("num_envs", "num_points", "num_objects", "feature_dim", "reps"):
        cli.at_least(f"--{flag}", getattr(args, flag), 1)
    cli.number_list("--cell_sizes", args.cell_sizes)
    cli.number_list("--scan_splits", args.scan_splits, int)
    cli.number_list("--chunk_splits", args.chunk_splits, int)
    cli.device("--device", args.device)

    wp.config.quiet = True
    wp.init()
    if args.device is None:
        args.device = "cuda:0" if wp.is_cuda_available() and torch.cuda.is_available() else "cpu"
    on_gpu = args.device.startswith("cuda")
    if not on_gpu:
        print("bench_dexrep: no GPU -- running a small CPU configuration (64 envs, 3 reps); not the benchmark.")
        args.num_envs, args.reps, args.num_objects = min(args.num_envs, 64), min(args.reps, 3), min(args.num_objects, 5)
    card = torch.cuda.get_device_name(args.device) if on_gpu else "cpu"
    timer = time_cuda if on_gpu else time_cpu
    E, P, D = args.num_envs, args.num_points, args.feature_dim
    print(f"device {args.device} ({card}), {E} envs, {P} points, {args.num_objects} objects, commit {args.commit}")

    rng = np.random.default_rng(args.seed)
    points, normals = make_objects(args.num_objects, P, rng)
    hand = dw.SHADOW_HAND
    obj_np, ids_np, bodies_np = make_scene(points, normals, E, hand, rng)
    dev = args.device
    body_q = torch.tensor(bodies_np, device=dev)
    obj = torch.tensor(obj_np, device=dev)
    ids = torch.tensor(ids_np, device=dev)
    features = torch.randn(args.num_objects * P, D, device=dev)
    n = hand.num_keypoints
    records, rows = [], []

    def record(name, value, unit, **extra):
        records.append(
            {
                "name": name,
                "card": card,
                "commit": args.commit,
                "envs": E,
                "value": round(value, 6),
                "unit": unit,
                **extra,
            }
        )

    # ---- correctness on this device: Warp vs the torch reference, same inputs (a failure exits non-zero, after
    # the figures are written). torch.cdist's matrix-product formula is good to ~1e-5 m in float32 (1e-4 of
    # sigma_max); nearest indices may differ at ties and voxels at points on faces (float rounding).
    t_ref = None
    failures = []
    for mode, search, occupancy in (
        ("any_point", "scan", "scatter"),
        ("near_center", "scan", "scatter"),
        ("any_point", "chunks", "scatter"),
        ("any_point", "chunks_block", "block"),
        ("near_center", "chunks_block", "block"),
        ("any_point", "hashgrid", "scatter"),
    ):
        cfg = dataclasses.replace(hand.config, occupancy_mode=mode, nearest_search=search)
        h = dataclasses.replace(hand, config=cfg)
        clouds = dw.ObjectClouds(points, normals, cfg.hash_cell_size, device=dev)
        ex = dw.DexRepExtractor(h, SHADOW_BODIES, clouds, E, occupancy_kernel=occupancy)
        label = mode if search == "scan" else f"{mode}_{search}"
        label += "_occupancy_block" if occupancy == "block" else ""
        ex.compute(body_q, obj, ids)
        ex.gather_local_geo(features)
        wp.synchronize()
        t_ref = TorchDexRep(ex, points, normals, features, dev)
        s_ref, o_ref, l_ref, i_ref = t_ref(body_q, obj, ids, mode)
        s_wp, o_wp, l_wp = (wp.to_torch(a) for a in (ex.surface, ex.occupancy, ex.local_geo))
        i_wp = wp.to_torch(ex.nearest_index).long()
        d_err = (s_wp[:, 3 * n :] - s_ref[:, 3 * n :]).abs().max().item()
        same_idx = (i_wp == i_ref).float().mean().item()
        occ_diff = (o_wp != o_ref).sum().item()
        lg_same = ((l_wp == l_ref).all(dim=1)).float().mean().item()
        print(
            f"check {label:18s}: max |d_warp - d_torch| {d_err:.2e} (scaled), same nearest index {same_idx:.5f}, "
            f"occupancy voxels that differ {occ_diff} of {o_ref.numel()}, envs with equal f_l {lg_same:.5f}"
        )
        record(f"check_{label}_max_distance_error", d_err, "scaled distance")
        record(f"check_{label}_occupancy_voxels_differing", occ_diff, "voxels", total=o_ref.numel())
        record(f"check_{label}_same_nearest_index", same_idx, "fraction")
        if not d_err <= 1e-3:
            failures.append(f"{label}: surface distances differ from the torch reference by {d_err:.2e}")
        if not occ_diff <= 1e-5 * o_ref.numel():
            failures.append(f"{label}: {occ_diff} occupancy voxels differ from the torch reference")
    near = wp.to_torch(ex.nearest_index)
    record("keypoints_within_sigma", (near >= 0).float().mean().item(), "fraction")

    # ---- timings
    def add_row(name, ms_list, note=""):
        med = statistics.median(ms_list)
        rows.append((name, med, min(ms_list), note))
        record(name, med, "ms", reps=len(ms_list), min_ms=round(min(ms_list), 6))
        print(f"{name:48s} median {med:9.4f} ms  min {min(ms_list):9.4f} ms  {note}")
        return med

    # the nearest-point search variants: the scan and the chunked search with S threads per keypoint, the chunked
    # search with a 32-thread block per keypoint (with either occupancy kernel), hash grids of each cell width
    variants = {f"scan_splits{k}": ("scan", None, "per_object", int(k), "scatter") for k in args.scan_splits.split(",")}
    variants |= {
        f"chunks_splits{k}": ("chunks", None, "per_object", int(k), "scatter") for k in args.chunk_splits.split(",")
    }
    variants["chunks_block"] = ("chunks_block", None, "per_object", None, "scatter")
    variants["chunks_block_occupancy_block"] = ("chunks_block", None, "per_object", None, "block")
    for grids in ("per_object", "grouped"):
        for cell in [float(c) for c in args.cell_sizes.split(",")]:
            variants[f"hashgrid_{grids}_cell{cell}"] = ("hashgrid", cell, grids, 8, "scatter")

    def build(variant, occupancy=None, **cfg_changes):
        search, cell, grids, splits, variant_occupancy = variants[variant]
        occupancy = occupancy or variant_occupancy
        cfg = dataclasses.replace(hand.config, nearest_search=search, cell_size=cell, **cfg_changes)
        clouds = dw.ObjectClouds(points, normals, cell, device=dev, grids=grids)
        hand_v = dataclasses.replace(hand, config=cfg)
        return dw.DexRepExtractor(hand_v, SHADOW_BODIES, clouds, E, scan_splits=splits, occupancy_kernel=occupancy)

    results = {}
    for variant in variants:
        ex = build(variant)

        def step(ex=ex):
            ex.compute(body_q, obj, ids)
            ex.gather_local_geo(features)

        step()
        name = f"warp_all_features_{variant}"
        if on_gpu:
            with wp.ScopedCapture(device=dev, force_module_load=False) as cap:
                step()
            # warp's stream is not torch's: launch on torch's current stream for event timing
            stream = wp.stream_from_torch(torch.cuda.current_stream(dev))
            ms = timer(lambda g=cap.graph, s=stream: wp.capture_launch(g, stream=s), args.reps)
            results[variant] = add_row(name + "_graph", ms)
        else:
            results[variant] = add_row(name, timer(step, args.reps))
    best = min(results, key=results.get)
    best_scan = min((v for v in results if v.startswith("scan")), key=results.get)
    best_hashgrid = min((v for v in results if v.startswith("hashgrid")), key=results.get)
    print(f"fastest: {best}; fastest scan: {best_scan}; fastest hash grid: {best_hashgrid}")
    record("best_search", results[best], "ms", variant=best)

    # per stage with the best variant's search and the default occupancy kernel of each definition (eager launches
    # on torch's stream)
    stage_ctx = wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(dev))) if on_gpu else None
    if stage_ctx:
        stage_ctx.__enter__()
    for mode in ("any_point", "near_center"):
        ex = build(best, occupancy="auto", occupancy_mode=mode)
        ex.compute(body_q, obj, ids)
        ex.gather_local_geo(features)
        add_row(f"warp_compute_surface+occupancy[{mode}]", timer(lambda ex=ex: ex.compute(body_q, obj, ids), args.reps))
        add_row(f"warp_gather_local_geo[{mode}]", timer(lambda ex=ex: ex.gather_local_geo(features), args.reps))
        add_row(
            f"warp_all_features_eager[{mode}]",
            timer(lambda ex=ex: (ex.compute(body_q, obj, ids), ex.gather_local_geo(features)), args.reps),
        )
        if on_gpu:
            # where the time goes: Warp's per-kernel GPU activity timing over args.reps eager steps
            with wp.ScopedTimer("stages", cuda_filter=wp.TIMING_ALL, synchronize=True, print=False) as tm:
                for _ in range(args.reps):
                    ex.compute(body_q, obj, ids)
                    ex.gather_local_geo(features)
            per_kernel: dict[str, list[float]] = {}
            for res in tm.timing_results:
                per_kernel.setdefault(res.name, []).append(res.elapsed)
            for name, ms in per_kernel.items():
                add_row(f"stage[{mode}] {name}", ms, "per-kernel GPU time")
    # per-step world-frame clouds (the camera-cloud path): copied in every step; the hash grid is rebuilt too
    cloud_w = (quat_rotate(obj[:, None, 3:], t_ref.cloud[ids]) + obj[:, None, :3]).contiguous()
    normal_w = quat_rotate(obj[:, None, 3:], t_ref.normals[ids]).contiguous()
    for variant in (best_scan, best_hashgrid):  # world-frame clouds have no chunks
        search, cell, _, splits, _ = variants[variant]
        world = dw.WorldClouds(E, P, cell, device=dev)
        cfg = dataclasses.replace(hand.config, nearest_search=search, cell_size=cell)
        ex_w = dw.DexRepExtractor(dataclasses.replace(hand, config=cfg), SHADOW_BODIES, world, E, scan_splits=splits)
        world.update(cloud_w, normal_w)
        ex_w.compute(body_q)
        add_row(
            f"warp_world_clouds_update+surface+occupancy[{variant}]",
            timer(lambda w=world, x=ex_w: (w.update(cloud_w, normal_w), x.compute(body_q)), max(5, args.reps // 5)),
        )
    if stage_ctx:
        stage_ctx.__exit__(None, None, None)

    ref_reps = max(3, args.reps // 5)
    t_paper = add_row(
        "torch_reference[any_point]",
        timer(lambda: t_ref(body_q, obj, ids, "any_point"), ref_reps),
        "cdist surface, scatter occupancy",
    )
    t_authors = add_row(
        "torch_reference[near_center]",
        timer(lambda: t_ref(body_q, obj, ids, "near_center"), ref_reps),
        "cdist surface and occupancy (authors)",
    )
    warp_best = results[best]
    warp_authors = next(r[1] for r in rows if r[0] == "warp_all_features_eager[near_center]")
    warp_paper = next(r[1] for r in rows if r[0] == "warp_all_features_eager[any_point]")
    # eager vs eager (the env launches the features eagerly), and the best captured Warp configuration
    record("speedup_vs_torch_any_point", t_paper / warp_paper, "x", warp=f"eager, {best}")
    record("speedup_vs_torch_any_point_best_graph", t_paper / warp_best, "x", warp=f"graph, {best}")
    record("speedup_vs_torch_near_center", t_authors / warp_authors, "x", warp=f"eager, {best}")

    # ---- the floor: bytes that must move per call, at the measured copy bandwidth
    bytes_moved = (
        4 * E * (4 * n + hand.config.num_voxels + n + 3 * n + D * n) + 4 * E * n * D + 28 * E * (len(SHADOW_BODIES) + 1)
    )
    if on_gpu:
        bw = measured_bandwidth(dev)
        floor_ms = bytes_moved / (bw * 1e9) * 1e3
        record("copy_bandwidth", bw, "GB/s")
        record("memory_floor_all_features", floor_ms, "ms", bytes=bytes_moved)
        print(f"floor: {bytes_moved / 1e6:.1f} MB moved per call at {bw:.0f} GB/s = {floor_ms:.4f} ms")
    print(
        f"summary: all features {warp_best:.4f} ms ({'graph' if on_gpu else 'eager'}, {best}); "
        f"eager any_point {warp_paper:.4f} ms; "
        f"torch any_point {t_paper:.3f} ms ({t_paper / warp_paper:.0f}x eager, {t_paper / warp_best:.0f}x best); "
        f"authors' definition warp {warp_authors:.4f} ms vs torch {t_authors:.3f} ms ({t_authors / warp_authors:.0f}x)"
    )

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_dexrep.json").write_text(json.dumps(records, indent=1))
    lines = ["| stage | median ms | min ms | note |", "|---|---:|---:|---|"]
    lines += [f"| {name} | {med:.4f} | {mn:.4f} | {note} |" for name, med, mn, note in rows]
    (out / "bench_dexrep.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_dexrep.json'} and {out / 'bench_dexrep.md'}")
    if failures:
        raise SystemExit("bench_dexrep: CHECK FAILED: " + "; ".join(failures))


if __name__ == "__main__":
    main()

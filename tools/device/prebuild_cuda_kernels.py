"""Compile, without a GPU, the CUDA binaries of the Warp modules the env and the benchmarks use (sm_90: H100, H200).

    python tools/device/prebuild_cuda_kernels.py --out .device/warp_cache.tar.xz   # only modules the archive lacks

A fresh GPU machine otherwise compiles every mujoco_warp, Newton and DexRep module before its first step. This
runs the reorientation env on Warp's CPU device (every train- and test-split object, resets with object
re-draws, the raw mujoco_warp step and set_const that bench_env times), so that every module the GPU run
needs is built, then writes each loaded module's PTX and CUBIN for the target arch into a Warp kernel cache
(NVRTC compiles without a device). Warp keys its cache by each module's content hash, so a module that
changed, or one the GPU builds with other options (a tile kernel's block size, a CUDA-only code path), is
simply compiled there as before. The device jobs unpack the archive and point WARP_CACHE_PATH at it.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import warp as wp


def exercise_env(split: str) -> None:
    """One env per object of the split on the CPU: build, step, reset (re-draw), raw mujoco_warp, set_const."""
    import mujoco_warp as mjw
    import newton

    from dexrep_warp.assets import manifest as mf
    from dexrep_warp.tasks.reorient import ReorientEnv, ReorientEnvCfg

    names = mf.split_objects("reorient", split)
    env = ReorientEnv(ReorientEnvCfg(num_envs=len(names), device="cpu", split=split), verbose=False)
    for _ in range(2):
        env.step(torch.rand(env.num_envs, env.num_actions) * 2 - 1)
    env._reset_envs(torch.ones(env.num_envs, dtype=torch.bool))
    sc = env.scene
    mjw.step(sc.solver.mjw_model, sc.solver.mjw_data)
    sc.solver.notify_model_changed(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=".device/warp_cache.tar.xz")
    ap.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100 and H200)")
    ap.add_argument("--rebuild", action="store_true", help="compile every module, not only those --out lacks")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    from warp._src.context import user_modules

    t0 = time.time()
    for split in ("train", "test"):
        exercise_env(split)
    loaded = [m for m in user_modules.values() if m.execs]
    print(f"exercised the env in {time.time() - t0:.0f} s: {len(loaded)} Warp modules loaded", flush=True)
    out = Path(args.out)
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"  # WARP_CACHE_PATH on the device: Warp reads <it>/<version>/<module id>/
        cache.mkdir()
        if out.is_file() and not args.rebuild:  # a module whose hash is unchanged keeps its binaries
            subprocess.run(["tar", "-xJf", str(out.resolve()), "-C", str(cache)], check=True)
        wanted = set()
        for k, module in enumerate(sorted(loaded, key=lambda m: m.name)):
            t = time.time()
            module_dir = cache / wp.config.version / module.get_module_identifier()
            wanted.add(module_dir.name)
            if module_dir.is_dir() and {f.suffix for f in module_dir.iterdir()} >= {".ptx", ".cubin"}:
                print(f"  [{k + 1}/{len(loaded)}] {module.name}: unchanged", flush=True)
                continue
            for use_ptx in (True, False):  # the device loads PTX when its driver is at least NVRTC's version
                wp.compile_aot_module(module, arch=args.arch, module_dir=module_dir, use_ptx=use_ptx)
            print(f"  [{k + 1}/{len(loaded)}] {module.name}: {time.time() - t:.1f} s", flush=True)
        for old in (cache / wp.config.version).iterdir():  # modules of older hashes
            if old.name not in wanted:
                subprocess.run(["rm", "-rf", str(old)], check=True)
        for f in cache.rglob("*"):  # keep what the device loads; the CPU objects and sources are not needed
            if f.is_file() and f.suffix not in (".ptx", ".cubin", ".meta"):
                f.unlink()
        out.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["tar", "-cJf", str(out.resolve()), "-C", str(cache), "."], check=True)
    size = out.stat().st_size / 2**20
    print(f"wrote {out} ({size:.1f} MiB, sm_{args.arch}, {len(loaded)} modules) in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    sys.exit(main())

"""Pre-train the Local-Geo PointNet autoencoder (2 CE + 0.1 Chamfer + 100 EMD), resumable in short calls.

    python train/pretrain_localgeo.py --out runs/localgeo --minutes 9          # continues where it stopped
    python train/pretrain_localgeo.py --out /tmp/lg --steps 3 --num_points 64  # smoke test (CPU)

ShapeNet is not obtainable here, so the shapes are (docs/paper_fidelity.md): procedural families made with
trimesh (the classes), pybullet's random shapes when pybullet is installed, and the *train* splits of the
shipped object sets; no test-split object is ever used. Clouds are randomly rotated, because the encoder
sees world-frame clouds at run time; each shape's surface is sampled once (a bank of --bank_points points)
and every batch subsamples and rotates it on the device. Writes ``checkpoint.pt`` (resume), ``encoder.pt``
(the weights, with what they were trained on) and ``log.jsonl``; reports reconstruction Chamfer on held-out
shapes.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from dexrep_warp import cli, quat
from dexrep_warp import localgeo as lg
from dexrep_warp.cli import checked_main
from dexrep_warp.clouds import sample_surface

FAMILIES = (
    "ellipsoid",
    "box",
    "cylinder",
    "capsule",
    "cone",
    "torus",
    "convex_blob",
    "composite",
    "random_urdf",
    "object_train",
)


def procedural(family: str, rng: np.random.Generator) -> trimesh.Trimesh:
    s = rng.uniform(0.3, 1.0, size=3)
    if family == "ellipsoid":
        m = trimesh.creation.icosphere(subdivisions=2)
        m.apply_scale(s)
    elif family == "box":
        m = trimesh.creation.box(extents=s)
    elif family == "cylinder":
        m = trimesh.creation.cylinder(radius=s[0] / 2, height=s[1] * 2)
    elif family == "capsule":
        m = trimesh.creation.capsule(radius=s[0] / 3, height=s[1] * 1.5)
    elif family == "cone":
        m = trimesh.creation.cone(radius=s[0] / 2, height=s[1] * 2)
    elif family == "torus":
        m = trimesh.creation.torus(major_radius=s[0], minor_radius=s[0] * rng.uniform(0.15, 0.4))
    elif family == "convex_blob":
        m = trimesh.convex.convex_hull(rng.normal(size=(30, 3)) * s)
    else:  # composite: two primitives of other families, offset and joined
        a, b = (procedural(f, rng) for f in rng.choice(FAMILIES[:7], size=2))
        b.apply_translation(rng.normal(size=3) * 0.4)
        m = trimesh.util.concatenate([a, b])
    return m


def shape_pool(rng, per_family: int, assets_dir: Path | None) -> tuple[list, list[int], dict]:
    """Meshes, class labels and a record of what was used."""
    meshes, labels, used = [], [], {}
    for c, family in enumerate(FAMILIES[:8]):
        for _ in range(per_family):
            meshes.append(procedural(family, rng))
            labels.append(c)
        used[family] = per_family
    if importlib.util.find_spec("pybullet_data") is not None:
        import pybullet_data

        root = Path(pybullet_data.getDataPath()) / "random_urdfs"
        objs = sorted(root.glob("*/*.obj"))[: per_family * 4]
        count = 0
        for p in objs:
            m = trimesh.load(p, force="mesh")
            if len(m.faces) and np.isfinite(m.vertices).all():  # 168.obj is all NaN
                meshes.append(m)
                labels.append(FAMILIES.index("random_urdf"))
                count += 1
        used["random_urdf"] = count
    if assets_dir is not None and (assets_dir / "manifest.json").is_file():
        from dexrep_warp.assets import manifest as mf

        manifest = mf.load_manifest(assets_dir)
        train = sorted({n for task in manifest["splits"].values() for n in task.get("train", [])})
        test = {n for task in manifest["splits"].values() for k, v in task.items() if k != "train" for n in v}
        train = [n for n in train if n not in test]  # never an evaluation object of any task
        from dexrep_warp.assets.objects import read_surface_points

        for n in train:
            meshes.append(read_surface_points(assets_dir / manifest["objects"][n]["usd"])[0])
            labels.append(FAMILIES.index("object_train"))
        used["object_train"] = train
    return meshes, labels, used


def surface_points(shape, num_points: int, rng) -> np.ndarray:
    """num_points surface points of a mesh, or of a stored cloud (subsampled)."""
    if isinstance(shape, np.ndarray):
        return shape[rng.choice(len(shape), size=num_points, replace=len(shape) < num_points)]
    return sample_surface(shape, num_points, seed=int(rng.integers(1 << 30)))[0]


class PointBank:
    """Every shape's surface sampled once (trimesh, on the CPU: the slow part); each batch then draws
    num_points of a shape's bank points without replacement and rotates the cloud at random, on the device,
    so that an optimisation step does not wait for the CPU."""

    def __init__(self, shapes, bank_points: int, seed: int, device):
        rng = np.random.default_rng(seed)
        self.points = torch.tensor(np.stack([surface_points(s, bank_points, rng) for s in shapes]),
                                   dtype=torch.float32, device=device)  # fmt: skip
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.device = device

    def batch(self, indices, num_points: int) -> torch.Tensor:
        """Unit-radius, randomly rotated (len(indices), num_points, 3) clouds."""
        idx = torch.as_tensor(np.asarray(indices), device=self.device)
        bank_points = self.points.shape[1]
        noise = torch.rand((len(idx), bank_points), generator=self.generator, device=self.device)
        pick = noise.argsort(dim=1)[:, :num_points]
        pts = self.points[idx[:, None], pick]
        q = quat.random_quat(len(idx), self.generator, self.device)
        return lg.normalize_cloud(quat.quat_rotate(q[:, None, :].expand(-1, num_points, -1), pts))


def main(argv=None):
    return checked_main("pretrain_localgeo.py", pretrain, argv)


def pretrain(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="folder for checkpoint.pt, encoder.pt, log.jsonl")
    ap.add_argument("--minutes", type=float, default=9.0, help="stop (and checkpoint) after this long")
    ap.add_argument("--steps", type=int, default=100000, help="total optimisation steps")
    ap.add_argument("--num_points", type=int, default=512)
    ap.add_argument("--bank_points", type=int, default=2048, help="surface points sampled once per shape")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--per_family", type=int, default=200, help="procedural shapes per family")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--assets", default=str(Path(__file__).resolve().parents[1] / "assets_usd"))
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cli.positive("--minutes", args.minutes)
    cli.positive("--lr", args.lr)
    for flag in ("steps", "num_points", "bank_points", "batch", "per_family"):
        cli.at_least(f"--{flag}", getattr(args, flag), 1)
    cli.device("--device", args.device)
    if not (Path(args.assets) / "manifest.json").is_file():
        raise ValueError(f"--assets {args.assets}: no manifest.json there (the assets_usd/ folder)")
    if args.num_points > args.bank_points:
        raise ValueError(f"--num_points {args.num_points} exceeds --bank_points {args.bank_points}")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    meshes, labels, used = shape_pool(rng, args.per_family, Path(args.assets))
    order = rng.permutation(len(meshes))
    held = set(order[: max(1, len(order) // 10)].tolist())  # held-out shapes for the Chamfer report
    train_idx = [i for i in range(len(meshes)) if i not in held]
    t_bank = time.time()
    bank = PointBank(meshes, args.bank_points, args.seed, args.device)
    labels_t = torch.tensor(labels, device=args.device)
    print(f"{len(meshes)} shapes, {args.bank_points} bank points each, sampled in {time.time() - t_bank:.1f} s")
    torch.manual_seed(args.seed)
    model = lg.PointNetAutoencoder(args.num_points, len(FAMILIES)).to(args.device)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    step, ckpt = 0, out / "checkpoint.pt"
    if ckpt.is_file():
        state = torch.load(ckpt, map_location=args.device, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, rng = state["step"], state["rng"]
        if "bank_generator" in state:  # a generator's state is a CPU byte tensor (map_location moved it)
            bank.generator.set_state(state["bank_generator"].cpu())
        print(f"resumed at step {step}")
    t0, log = time.time(), open(out / "log.jsonl", "a")

    def batch(indices):
        return bank.batch(indices, args.num_points), labels_t[torch.as_tensor(np.asarray(indices), device=args.device)]

    while step < args.steps and time.time() - t0 < 60 * args.minutes:
        model.train()
        pts, y = batch(rng.choice(train_idx, size=args.batch))
        parts = lg.pretraining_loss(model, pts, y)
        opt.zero_grad()
        parts["total"].backward()
        opt.step()
        step += 1
        if step % 50 == 0 or step == args.steps:
            row = {"step": step, **{k: round(v.item(), 5) for k, v in parts.items()}, "s": round(time.time() - t0, 1)}
            log.write(json.dumps(row) + "\n")
            losses = "  ".join(f"{k} {row[k]:.4f}" for k in ("total", "ce", "chamfer", "emd"))
            print(f"step {step:6d}  {losses}  {row['s']:.0f} s", flush=True)
    model.eval()
    with torch.no_grad():
        pts, _ = batch(sorted(held))
        recon, _, _ = model(pts)
        chamfer = lg.chamfer_distance(recon, pts).mean().item()
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "rng": rng,
                "bank_generator": bank.generator.get_state()}, ckpt)  # fmt: skip
    meta = {"step": step, "num_points": args.num_points, "bank_points": args.bank_points, "families": list(FAMILIES),
            "used": used, "heldout_chamfer": chamfer, "loss": "2 CE + 0.1 Chamfer + 100 EMD (Sinkhorn)"}  # fmt: skip
    lg.save_encoder(out / "encoder.pt", model.encoder, meta)
    log.write(json.dumps({"step": step, "heldout_chamfer": chamfer}) + "\n")
    print(f"step {step}: held-out Chamfer {chamfer:.4f} (unit-radius clouds); wrote {out / 'encoder.pt'}")


if __name__ == "__main__":
    main()

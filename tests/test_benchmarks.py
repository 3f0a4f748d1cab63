"""The GPU benchmarks' CPU dry runs: every stage runs and is recorded, so a device call does not find the bugs.

The figures themselves are meaningless on a CPU; only that each stage ran, finished and wrote its record is checked.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

TRAIN = Path(__file__).resolve().parents[1] / "train"
sys.path.insert(0, str(TRAIN))

import bench_dexrep  # noqa: E402
import bench_env  # noqa: E402
import bench_localgeo  # noqa: E402

pytestmark = pytest.mark.skipif(torch.cuda.is_available(), reason="the CPU dry runs; on a GPU run the benchmarks")


def records(path: Path) -> dict[str, dict]:
    out = json.loads(path.read_text())
    assert out and all(r["card"] == "cpu" and r["commit"] == "dry-run" for r in out)
    return {r["name"]: r for r in out}


def test_bench_dexrep_checks_and_times_every_stage(tmp_path):
    bench_dexrep.main(["--device", "cpu", "--cell_sizes", "0.01,0.02", "--scan_splits", "1,8", "--chunk_splits", "1,2",
                       "--commit", "dry-run", "--out", str(tmp_path)])  # fmt: skip
    r = records(tmp_path / "bench_dexrep.json")
    # Warp agrees with the torch reference on the same inputs (the benchmark's own check; torch.cdist's
    # matrix-product formula is good to ~1e-5 m in float32, so 1e-3 of sigma_max = 0.1 mm; the exact checks
    # against scipy's cKDTree are in test_features.py); main() itself exits non-zero when its checks fail
    for mode in ("any_point", "near_center", "any_point_chunks", "any_point_chunks_block_occupancy_block",
                 "near_center_chunks_block_occupancy_block", "any_point_hashgrid"):  # fmt: skip
        assert r[f"check_{mode}_max_distance_error"]["value"] < 1e-3
        assert r[f"check_{mode}_occupancy_voxels_differing"]["value"] == 0
        assert r[f"check_{mode}_same_nearest_index"]["value"] > 0.999
    assert r["best_search"]["variant"] in {n.removeprefix("warp_all_features_") for n in r}
    for name in ("warp_all_features_scan_splits1", "warp_all_features_scan_splits8", "warp_all_features_chunks_splits1",
                 "warp_all_features_chunks_splits2", "warp_all_features_chunks_block",
                 "warp_all_features_chunks_block_occupancy_block",
                 "warp_all_features_hashgrid_per_object_cell0.01",
                 "warp_all_features_hashgrid_grouped_cell0.02", "torch_reference[near_center]"):  # fmt: skip
        assert r[name]["value"] > 0 and r[name]["unit"] == "ms"
    for search in ("scan", "hashgrid"):  # the per-step world-frame path (no chunks there)
        assert any(n.startswith(f"warp_world_clouds_update+surface+occupancy[{search}") for n in r)
    assert (tmp_path / "bench_dexrep.md").read_text().count("\n") > 8


def test_bench_localgeo_runs_cached_and_per_step(tmp_path):
    bench_localgeo.main(["--num_points", "256", "--commit", "dry-run", "--out", str(tmp_path)])
    r = records(tmp_path / "bench_localgeo.json")
    assert {"localgeo_step_cached[P=256]", "localgeo_step_per_step[P=256,fp32,chunk=8]",
            "localgeo_step_per_step[P=256,bf16,chunk=8]"} <= set(r)  # fmt: skip
    # with identity object rotations the per-step rows are the cached ones (fp32)
    assert r["localgeo_identity_vs_cached_per_step[P=256,fp32,chunk=8]"]["value"] < 1e-4


def test_bench_env_runs_every_stage(tmp_path):
    bench_env.main(["--commit", "dry-run", "--out", str(tmp_path)])
    r = records(tmp_path / "bench_env.json")
    assert not [n for n in r if n.startswith("failed")]
    labels = bench_env.camera_labels()
    camera = [f"camera+dexrep[{c}]" for c in labels] + [f"env[camera, {c}]" for c in labels]
    stages = ("mjwarp", "mjwarp[no rne]", "physics", "env", "env[scan search]", "env[objects fixed]",
              "redraw_objects[row copy]", "notify_model_changed[set_const]", "env+policy",
              "env[per_step bf16]", "physics[last]", *camera)  # fmt: skip
    for stage in stages:
        assert r[f"env_step_ms[{stage}]"]["value"] > 0, stage
        # the solver state after each stage: iterations within the model's cap (100)
        assert 0 <= r[f"solver_iterations[{stage}]"]["value"] <= 100, stage
    # the state the stages start from (after the settling env steps) is recorded like each stage's end state
    assert 0 <= r["solver_iterations[settled]"]["value"] <= 100
    # and contacts: the objects spawn on the palm, so some stage ends with objects touching the hand
    assert max(r[f"contacts_per_world[{stage}]"]["value"] for stage in stages) > 0
    assert r["env_vs_physics_throughput"]["value"] > 0
    for label in bench_env.camera_labels():
        assert r[f"env_vs_physics_throughput[camera, {label}]"]["value"] > 0, label
    # the per-part breakdown of an env step covers the step: each part took time, and together no more than it
    parts = {n[len("env_step_part_ms[") : -1]: v["value"] for n, v in r.items() if n.startswith("env_step_part_ms[")}
    assert set(bench_env.ENV_STEP_PARTS) | {"other", "total"} <= set(parts)
    assert all(parts[p] > 0 for p in bench_env.ENV_STEP_PARTS)
    assert sum(parts[p] for p in bench_env.ENV_STEP_PARTS) <= parts["total"] * 1.01
    assert "step.scene.simulate" in (tmp_path / "profile_env_4.txt").read_text()


def test_bad_input_is_a_one_line_error_before_anything_runs(tmp_path, capsys):
    import pretrain_localgeo

    table = [
        (bench_dexrep.main, ["--num_envs", "-5"], "--num_envs -5: give a number >= 1"),
        (bench_dexrep.main, ["--reps", "0"], "--reps 0: give a number >= 1"),
        (bench_dexrep.main, ["--cell_sizes", "0.01,-1"], "--cell_sizes '0.01,-1': give comma-separated positive"),
        (bench_dexrep.main, ["--scan_splits", "8,x"], "--scan_splits '8,x': give comma-separated positive whole"),
        (bench_dexrep.main, ["--device", "tpu"], "--device tpu: use cpu or cuda:N"),
        (bench_env.main, ["--num_envs", "0"], "--num_envs '0': give comma-separated positive whole numbers"),
        (bench_env.main, ["--encoder", str(tmp_path / "none.pt")], "no such file"),
        (bench_env.main, ["--settle_steps", "-1"], "--settle_steps -1: give a number >= 0"),
        (bench_localgeo.main, ["--chunks", "0"], "--chunks '0': give comma-separated positive whole numbers"),
        (pretrain_localgeo.main, ["--out", str(tmp_path), "--minutes", "0"], "--minutes 0.0: give a positive number"),
        (pretrain_localgeo.main, ["--out", str(tmp_path), "--batch", "0"], "--batch 0: give a number >= 1"),
        (pretrain_localgeo.main, ["--out", str(tmp_path), "--assets", str(tmp_path)], "no manifest.json there"),
        (pretrain_localgeo.main, ["--out", str(tmp_path), "--num_points", "4096"], "exceeds --bank_points 2048"),
    ]
    for fn, argv, match in table:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_info:
            fn(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and match in err[0], (argv, err)

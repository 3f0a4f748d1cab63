"""train/run.py --distributed: two ranks on the CPU (gloo) under torchrun, each watched by tests/dist_probe.py."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SEED
from test_train import one_line_error

from dexrep_warp import distributed

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))

import plot_curves  # noqa: E402
import run  # noqa: E402

PROBE = Path(__file__).resolve().parent / "dist_probe.py"
ENVS, STEPS = 2, 16  # per rank; the default preset's steps per iteration
SEED_ = SEED % 1000


def torchrun(tmp: Path, argv: list[str], skew: str = "0,0") -> str:
    """run.py's argv under torchrun, two gloo ranks on the CPU, from an empty working folder; their output with each
    line prefixed by its rank ([default0]:, [default1]:)."""
    cwd = tmp / "cwd"
    cwd.mkdir(parents=True)
    env = {**os.environ, "DEXREP_PROBE_OUT": str(tmp / "probe"), "DEXREP_PROBE_CLOCK_SKEW": skew,
           "OMP_NUM_THREADS": "1"}  # fmt: skip
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "--tee", "3",
           str(PROBE), "--task", "reorient", "--device", "cpu", "--distributed", "--dist_backend", "gloo",
           "--num_envs", str(ENVS), "--obs", "base", "--seed", str(SEED_), "--set", "env.objects=('013_apple',)",
           *argv]  # fmt: skip
    launcher = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)  # fmt: skip
    try:
        stdout, stderr = launcher.communicate(timeout=300)
    finally:  # ranks left waiting on each other (a stop that was not shared) end with the test
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    assert launcher.returncode == 0, (stdout[-4000:], stderr[-4000:])
    assert not any(cwd.iterdir()), list(cwd.iterdir())  # no rank writes where it was started
    return stdout


def probes(tmp: Path) -> list[dict]:
    return [torch.load(tmp / "probe" / f"rank{r}.pt", weights_only=False) for r in (0, 1)]


def lines(out: str, rank: int, start: str) -> list[str]:
    return [m.group(1) for m in re.finditer(rf"^\[default{rank}\]:({re.escape(start)}.*)$", out, re.M)]


def flat(state: dict) -> np.ndarray:
    return torch.cat([t.flatten().double() for k in sorted(state) for t in state[k].values()]).numpy()


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """A new run of at most 3 iterations whose --minutes rank 0's clock reaches at the second iteration (moved 10^6 s
    ahead there) and rank 1's never would."""
    tmp = tmp_path_factory.mktemp("fresh")
    out = torchrun(tmp, ["--minutes", "60", "--max_iterations", "3", "--log_root", str(tmp / "logs")], skew="1e6,0")
    return tmp, out, probes(tmp)


def test_ranks_seed_apart_and_train_one_policy(fresh):
    _, _, (p0, p1) = fresh
    assert (p0["env_seed"], p1["env_seed"]) == (SEED_, SEED_ + 1)
    assert p0["device"] == p1["device"] == "cpu" and p0["world_size"] == p1["world_size"] == 2
    assert p0["is_distributed"] and p1["is_distributed"]
    # other seeds: other first observations (reset poses) and other initial networks (torch seeded seed + rank)
    assert p0["first_obs"]["prop"].shape == (ENVS, p1["first_obs"]["prop"].shape[1])
    assert not torch.equal(p0["first_obs"]["prop"], p1["first_obs"]["prop"])
    assert np.abs(flat(p0["before"]) - flat(p1["before"])).max() > 1e-3
    # rsl-rl broadcast rank 0's networks, then averaged the gradients: the same policy, bit for bit, after the update
    np.testing.assert_array_equal(flat(p0["after"][0]), flat(p1["after"][0]))
    assert np.abs(flat(p0["after"][0]) - flat(p0["before"])).max() > 0  # and the update moved it


def test_rank_0_alone_writes_and_all_ranks_stop_at_its_minutes(fresh):
    tmp, out, (p0, p1) = fresh
    # rank 1's clock never reached --minutes; it stopped with rank 0 after the second of its 3 iterations
    assert p0["iterations"] == p1["iterations"] == [0, 1]
    assert lines(out, 0, "run.py: --minutes 60.0 reached at iteration 1; saved ")
    assert len(lines(out, 0, "it ")) == 2 and not lines(out, 1, "it ") and not lines(out, 1, "run.py: --minutes")
    assert lines(out, 0, "run.py: 2 rank(s) (gloo), 2 envs each") and not lines(out, 1, "run.py: run folder")
    (run_dir,) = (tmp / "logs" / "reorient").iterdir()  # one run folder: rank 0's
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]  # no model_2
    assert (run_dir / "exported" / "policy.pt").is_file() and list(run_dir.glob("events.out.tfevents.*"))
    cfg = json.loads((run_dir / "run_config.json").read_text())
    assert cfg["distributed"] == {"world_size": 2, "backend": "gloo"}
    assert cfg["seed"] == cfg["env"]["seed"] == SEED_ and cfg["env"]["num_envs"] == ENVS
    # each checkpoint is the policy both ranks held
    for it in (0, 1):
        ckpt = torch.load(run_dir / f"model_{it}.pt", weights_only=False)
        np.testing.assert_array_equal(flat({k: ckpt[k] for k in p0["after"][it]}), flat(p0["after"][it]))
        np.testing.assert_array_equal(flat(p1["after"][it]), flat(p0["after"][it]))
    # the curves count every rank's env steps (iteration 0's point; the iteration that stops the run logs none)
    curves, _ = plot_curves.read_run(run_dir)
    assert curves["mean rotation distance to goal (rad)"][0] == [2 * ENVS * STEPS]
    # the progress line's rate is the sum over the ranks: a positive number (its arithmetic: the next test)
    rate = float(lines(out, 0, "it ")[0].split("|")[1].split()[0])
    assert rate > 0


def test_resume_loads_the_checkpoint_on_every_rank(fresh, tmp_path):
    tmp, _, _ = fresh
    (run_dir,) = (tmp / "logs" / "reorient").iterdir()
    ckpt = run_dir / "model_1.pt"
    torchrun(tmp_path, ["--resume", str(ckpt), "--max_iterations", "1", "--log_root", str(tmp_path / "logs")])
    p0, p1 = probes(tmp_path)
    saved = torch.load(ckpt, weights_only=False)
    for p in (p0, p1):
        np.testing.assert_array_equal(flat(p["before"]), flat({k: saved[k] for k in p["before"]}))
        assert p["iterations"] == [2]
    np.testing.assert_array_equal(flat(p0["after"][2]), flat(p1["after"][2]))
    (resumed,) = (tmp_path / "logs" / "reorient").iterdir()
    assert sorted(p.name for p in resumed.glob("model_*.pt")) == ["model_2.pt"]
    cfg = json.loads((resumed / "run_config.json").read_text())
    assert cfg["resumed_from"] == {"checkpoint": str(ckpt.resolve()), "iteration": 1}


_PROGRESS = """
import sys, torch
from dexrep_warp import distributed
rates, stops, out = torch.load(sys.argv[1]), torch.load(sys.argv[2]), sys.argv[3]
ranks = distributed.from_environ(True, "cpu", "gloo")
ranks.start()
torch.save([ranks.progress(r[ranks.rank], s[ranks.rank]) for r, s in zip(rates, stops)], f"{out}.{ranks.rank}")
"""


def test_progress_sums_the_rates_and_takes_rank_0s_stop(rng, tmp_path):
    """Ranks.progress between two gloo ranks under torchrun: fresh random rates, every pair of stop flags."""
    stops = [(False, False), (True, False), (False, True), (True, True)]
    rates = rng.uniform(1e3, 1e6, size=(len(stops), 2)).tolist()
    (tmp_path / "progress.py").write_text(_PROGRESS)
    torch.save(rates, tmp_path / "rates.pt")
    torch.save(stops, tmp_path / "stops.pt")
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                    str(tmp_path / "progress.py"), str(tmp_path / "rates.pt"), str(tmp_path / "stops.pt"),
                    str(tmp_path / "got")], check=True, capture_output=True, timeout=120)  # fmt: skip
    for rank in (0, 1):
        got = torch.load(tmp_path / f"got.{rank}")
        for (r0, r1), (s0, _), (total, stop) in zip(rates, stops, got):
            assert total == pytest.approx(r0 + r1, rel=1e-12) and stop is s0, (rank, got)
    assert distributed.Ranks().progress(rates[0][0], True) == (rates[0][0], True)  # a lone process: unchanged


TORCHRUN_ENV = {"RANK": "0", "LOCAL_RANK": "0", "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "1"}


def test_a_launch_that_does_not_fit_the_flags_is_a_one_line_error(capsys, monkeypatch):
    for var in distributed.TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    cpu = ["--device", "cpu"]
    one_line_error(capsys, run.main, ["--distributed", *cpu, "--dist_backend", "gloo"],
                   "--distributed: RANK, LOCAL_RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT not set")  # fmt: skip
    one_line_error(capsys, run.main, ["--dist_backend", "gloo", *cpu], "--dist_backend gloo: only with --distributed")
    for var, value in TORCHRUN_ENV.items():
        monkeypatch.setenv(var, value)
    table = [
        ([*cpu], "launched as one of WORLD_SIZE=2 processes without --distributed: add --distributed"),
        (["--distributed", *cpu], "--distributed --device cpu: the ranks train on GPUs (NCCL)"),
        (["--distributed", "--dist_backend", "gloo"], "--dist_backend gloo: runs the ranks on the CPU"),
        (["--distributed", "--dist_backend", "mpi", *cpu], "--dist_backend mpi: use nccl"),
    ]
    if not torch.cuda.is_available():
        table.append((["--distributed"], "LOCAL_RANK=0 but torch finds 0 CUDA device(s) here"))
    for argv, match in table:
        one_line_error(capsys, run.main, argv, match)
    monkeypatch.setenv("WORLD_SIZE", "two")
    one_line_error(capsys, run.main, ["--distributed", *cpu, "--dist_backend", "gloo"], "are not whole numbers")


def test_curves_count_each_segment_with_its_own_envs_and_ranks(rng, tmp_path):
    """A run resumed twice, each segment with its own envs, steps per iteration and ranks (or none): the env steps up
    to each iteration, against a count iteration by iteration."""
    per, firsts, previous = [], [0], None
    for k in range(3):
        envs, steps, world = int(rng.integers(1, 9000)), int(rng.choice([8, 16, 24])), int(rng.integers(1, 9))
        d = tmp_path / f"segment{k}"
        d.mkdir()
        resumed = None
        if previous is not None:
            firsts.append(firsts[-1] + int(rng.integers(1, 50)))
            resumed = {"checkpoint": str(previous / f"model_{firsts[-1] - 1}.pt"), "iteration": firsts[-1] - 1}
        config = {"env": {"num_envs": envs}, "agent": {"num_steps_per_env": steps}, "resumed_from": resumed,
                  "distributed": {"world_size": world, "backend": "nccl"} if world > 1 else None}  # fmt: skip
        (d / "run_config.json").write_text(json.dumps(config))
        per.append(envs * steps * world)
        previous = d
    assert plot_curves.run_segments(previous) == [tmp_path / f"segment{k}" for k in range(3)]
    # copied from the machine that trained them: the checkpoints' folders are not here, the segments lie side by side
    copied = tmp_path / "copied"
    copied.mkdir()
    for k in range(3):
        config = json.loads((tmp_path / f"segment{k}" / "run_config.json").read_text())
        if config["resumed_from"]:
            config["resumed_from"]["checkpoint"] = f"/tmp/elsewhere/segment{k - 1}/model_1.pt"
        (copied / f"segment{k}").mkdir()
        (copied / f"segment{k}" / "run_config.json").write_text(json.dumps(config))
    assert plot_curves.run_segments(copied / "segment2") == [copied / f"segment{k}" for k in range(3)]
    (copied / "segment1" / "run_config.json").unlink()  # a missing segment ends the chain there
    assert plot_curves.run_segments(copied / "segment2") == [copied / "segment2"]
    env_steps = plot_curves.segment_env_steps(plot_curves.run_segments(previous))
    total = 0
    for i in range(firsts[-1] + 20):
        total += per[sum(first <= i for first in firsts) - 1]  # the segment that trained iteration i
        assert env_steps(i) == total, (i, firsts, per)

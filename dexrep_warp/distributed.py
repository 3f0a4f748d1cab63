"""Data-parallel training on several GPUs, launched by torchrun: one process (rank) per GPU, one policy.

    torchrun --nproc_per_node=4 train/run.py --task reorient --num_envs 8192 --distributed

Every rank builds its own ``--num_envs`` envs on ``cuda:LOCAL_RANK`` (torch's and Warp's current device set before the
env is built), seeded ``seed + RANK`` (the env's generator and torch's), so the ranks collect different experience.
rsl-rl's ``OnPolicyRunner`` does the rest once the process group exists: it broadcasts rank 0's actor and critic
(parameters and normaliser statistics) when learning starts, averages the gradients over the ranks after every
mini-batch's backward pass, all-reduces the observation normalisers' statistics, and sets the adaptive learning rate
on rank 0 from the KL divergence averaged over the ranks, then broadcasts it; so every rank holds the same policy at
every step. An iteration thus trains on ``WORLD_SIZE x num_envs x num_steps_per_env`` transitions.

``Ranks`` is where this process stands (``from_environ`` checks the launch and the flags, ``start`` opens the process
group); ``ProcessGroupRunner`` makes rsl-rl's runner take that process group, whose backend may be gloo on the CPU
(for tests) where rsl-rl itself would insist on NCCL and ``cuda:LOCAL_RANK``.
"""

from __future__ import annotations

import atexit
import dataclasses
import os

import torch

# what torchrun (torch.distributed.run) sets in every rank's environment
TORCHRUN_VARS = ("RANK", "LOCAL_RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
BACKENDS = ("nccl", "gloo")
LAUNCH = "torchrun --nproc_per_node=<GPUs> train/run.py ... --distributed"


@dataclasses.dataclass(frozen=True)
class Ranks:
    """This process in a torchrun launch; ``Ranks()`` is a lone process (rank 0 of 1, no process group)."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    backend: str | None = None  # "nccl" | "gloo" once distributed; None: a lone process

    @property
    def main(self) -> bool:
        """Rank 0: the only one that writes (run folder, checkpoints, logs, exports, videos) and prints progress."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.backend is not None

    @property
    def device(self) -> str:
        """The rank's torch and Warp device: cuda:LOCAL_RANK (NCCL) or cpu (gloo)."""
        return f"cuda:{self.local_rank}" if self.backend == "nccl" else "cpu"

    def start(self) -> None:
        """Make the rank's GPU the current torch and Warp device, then open the process group (torchrun's env://
        rendezvous), closed when the process exits. Nothing for a lone process."""
        if not self.distributed:
            return
        atexit.register(self.stop)
        kwargs = {}
        if self.backend == "nccl":
            import warp as wp

            torch.cuda.set_device(self.local_rank)
            wp.set_device(self.device)  # Warp allocations and launches that name no device go to the rank's GPU
            kwargs["device_id"] = torch.device(self.device)
        torch.distributed.init_process_group(self.backend, rank=self.rank, world_size=self.world_size, **kwargs)

    def stop(self) -> None:
        if self.distributed and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()

    def progress(self, rate: float, stop: bool) -> tuple[float, bool]:
        """(The sum of every rank's ``rate``, rank 0's ``stop``), the same on every rank: one all-reduce, called by
        every rank once per iteration. Rank 0's clock alone decides when --minutes is reached, so all ranks stop
        after the same iteration (a rank that stopped alone would leave the others waiting in the next gradient
        all-reduce)."""
        if not self.distributed:
            return rate, stop
        x = torch.tensor([rate, float(stop and self.main)], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(x)
        total, stops = x.tolist()
        return total, stops > 0.0


def from_environ(distributed: bool, device: str | None, backend: str | None = None, environ=None) -> Ranks:
    """The rank torchrun launched this process as (``--distributed``), or a lone process; a one-line ValueError for a
    launch that does not fit the flags: --distributed without torchrun, torchrun without --distributed, --device cpu
    without the gloo backend (CPU ranks are for tests), --device cuda:N (every rank takes cuda:LOCAL_RANK), more
    ranks on a host than GPUs."""
    env = os.environ if environ is None else environ
    if not distributed:
        if backend is not None:
            raise ValueError(f"--dist_backend {backend}: only with --distributed (launched by {LAUNCH})")
        world = env.get("WORLD_SIZE", "1")
        if world.isdigit() and int(world) > 1:
            raise ValueError(f"launched as one of WORLD_SIZE={env['WORLD_SIZE']} processes without --distributed: "
                             f"add --distributed to train one policy on all of them ({LAUNCH})")  # fmt: skip
        return Ranks()
    missing = [v for v in TORCHRUN_VARS if v not in env]
    if missing:
        raise ValueError(f"--distributed: {', '.join(missing)} not set, so this process was not started by torchrun; "
                         f"launch with {LAUNCH}")  # fmt: skip
    try:
        rank, local_rank, world_size = (int(env[v]) for v in ("RANK", "LOCAL_RANK", "WORLD_SIZE"))
    except ValueError:
        raise ValueError(f"--distributed: RANK={env['RANK']!r}, LOCAL_RANK={env['LOCAL_RANK']!r}, WORLD_SIZE="
                         f"{env['WORLD_SIZE']!r} are not whole numbers; launch with {LAUNCH}") from None  # fmt: skip
    if not (0 <= rank < world_size and 0 <= local_rank < world_size):
        raise ValueError(f"--distributed: RANK={rank}, LOCAL_RANK={local_rank} out of range for WORLD_SIZE="
                         f"{world_size}; launch with {LAUNCH}")  # fmt: skip
    backend = backend or "nccl"
    if backend not in BACKENDS:
        raise ValueError(f"--dist_backend {backend}: use nccl (GPUs, the default) or gloo (CPU ranks, for tests)")
    if backend == "gloo" and device != "cpu":
        raise ValueError("--dist_backend gloo: runs the ranks on the CPU (for tests); pass --device cpu as well")
    if backend == "nccl":
        if device == "cpu":
            raise ValueError("--distributed --device cpu: the ranks train on GPUs (NCCL); leave --device out, or add "
                             "--dist_backend gloo for CPU ranks (tests only: slow)")  # fmt: skip
        if device is not None:
            raise ValueError(f"--device {device}: with --distributed every rank trains on cuda:LOCAL_RANK; leave "
                             f"--device out (CUDA_VISIBLE_DEVICES picks the GPUs)")  # fmt: skip
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if local_rank >= count:
            raise ValueError(f"--distributed: LOCAL_RANK={local_rank} but torch finds {count} CUDA device(s) here; "
                             f"give torchrun --nproc_per_node={max(count, 1)} at most, or --dist_backend gloo --device "
                             f"cpu for CPU ranks")  # fmt: skip
    return Ranks(rank=rank, local_rank=local_rank, world_size=world_size, backend=backend)


class ProcessGroupRunner:
    """Mixin for rsl-rl's ``OnPolicyRunner``: with a process group already open (``Ranks.start``), the runner takes
    its rank and size instead of opening one itself (rsl-rl's own setup accepts NCCL on cuda:LOCAL_RANK only; this
    also lets gloo ranks on the CPU run the same code). Without one, rsl-rl's setup is unchanged (a lone process,
    WORLD_SIZE unset)."""

    def _configure_multi_gpu(self) -> None:
        dist = torch.distributed
        if not (dist.is_available() and dist.is_initialized()):
            return super()._configure_multi_gpu()
        self.gpu_world_size, self.gpu_global_rank = dist.get_world_size(), dist.get_rank()
        self.gpu_local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.is_distributed = self.gpu_world_size > 1
        self.cfg["multi_gpu"] = None
        if self.is_distributed:  # what PPO (and DAPG) read: reduce gradients, share the learning rate
            self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank,
                                     "world_size": self.gpu_world_size}  # fmt: skip

"""train/run.py as torchrun starts it, watched (tests/test_distributed.py launches it in place of run.py).

Every rank runs ``run.main`` on the arguments it was given and records, into ``$DEXREP_PROBE_OUT/rank<RANK>.pt``,
what the test compares between the ranks: its env's seed and first observations, its actor and critic when learning
starts (before rsl-rl's broadcast; after a --resume load) and after each iteration, and the iterations it ran.
``DEXREP_PROBE_CLOCK_SKEW="s0,s1,..."`` moves rank r's clock (the one run.py's --minutes reads) s_r seconds ahead
from the second iteration on.
"""

from __future__ import annotations

import os
import sys
import time
import types
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))

import run  # noqa: E402

RANK = int(os.environ["RANK"])
OUT = Path(os.environ["DEXREP_PROBE_OUT"])
SKEW = float(os.environ.get("DEXREP_PROBE_CLOCK_SKEW", "0").split(",")[RANK])
record: dict = {"iterations": [], "after": {}}


def policy_state(runner) -> dict:
    saved = runner.alg.save()
    return {k: {n: t.detach().cpu().clone() for n, t in saved[k].items()} for k in ("actor_state_dict",
                                                                                   "critic_state_dict")}  # fmt: skip


def probed(class_name: str):
    base = runner_class(class_name)

    class Probed(base):
        def learn(self, *args, **kwargs):
            record.update(env_seed=self.env.cfg.seed, device=str(self.device), world_size=self.gpu_world_size,
                          is_distributed=self.is_distributed, before=policy_state(self),
                          first_obs={g: v.cpu().clone() for g, v in self.env.get_observations().items()})  # fmt: skip
            self.iteration_callbacks.insert(0, self.probe)  # before run.py's ProgressLine, which may stop the run
            return super().learn(*args, **kwargs)

        def probe(self, runner, it, loss_dict, stats_dict):
            record["iterations"].append(it)
            record["after"][it] = policy_state(runner)

    return Probed


runner_class, run.runner_class = run.runner_class, probed
readings = []


def skewed_clock() -> float:
    """ProgressLine's clock: true at its start and at the end of the first iteration, SKEW seconds ahead from the end
    of the second iteration on."""
    readings.append(None)
    return time.time() + (SKEW if len(readings) > 2 else 0.0)


run.time = types.SimpleNamespace(time=skewed_clock)
try:
    code = run.main(sys.argv[1:])
finally:
    OUT.mkdir(parents=True, exist_ok=True)
    torch.save(record, OUT / f"rank{RANK}.pt")
sys.exit(code)

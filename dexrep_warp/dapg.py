"""Learning from demonstrations for grasping: demo pairs on disk, BC pre-training, and DAPG on rsl-rl 6.1's PPO.

    save_demo_pairs("pairs/mug.npz", {"prop": P, "dexrep": D, "localgeo": L}, actions, object="mug", clip=...,
                    licence=..., attribution=...)          # what a replay in the grasp env writes, one file per object
    demos = load_demo_pairs("pairs/")                      # DemoPairs: a TensorDict of observation groups + actions
    bc_pretrain(actor, demos, epochs=150, batch=64, lr=1e-5)  # MSE on the actor's mean, then its std from the demos
    {"class_name": "dexrep_warp.dapg:DAPG", "demos": "pairs/", ...}  # the rsl-rl algorithm (tasks/agents.py: dapg)

The paper pre-trains its grasp policy by behaviour cloning and fine-tunes it with DAPG (Rajeswaran et al. 2018), the
policy gradient plus a demonstration term:

    grad J = E_{(s,a)~pi}[grad ln pi(a|s) A(s,a)] + E_{(s,a)~D}[grad ln pi(a|s)] * lambda0 * lambda1^k * max A,

with max A = 1 and (lambda0, lambda1) = (0.1, 0.95). ``DAPG`` is rsl-rl's PPO with that term: the loss of every PPO
mini-batch gets ``lambda0 * lambda1^k * mean(-ln pi(a_demo | s_demo))`` over a mini-batch of demo pairs, so each
gradient step is PPO's plus the demo term's (added before the gradient is clipped).

- **k** counts policy updates: one per rsl-rl iteration (each is ``num_learning_epochs x num_mini_batches`` Adam steps)
  after the critic warm-up, or one per ``demo_decay_interval`` iterations. mjrl's DAPG counts one per natural-gradient
  step, one per iteration of the paper's size: 10 trajectories per object x 40 objects x 200 steps = 80,000 env steps.
  ``demo_decay_interval = round(80_000 / (num_envs * num_steps_per_env))`` decays lambda1^k over the paper's env
  steps instead of its update count.
- **Demo mini-batches** of ``demo_batch_size`` pairs (default: PPO's mini-batch size; the whole set when it holds no
  more) are drawn without replacement for every PPO mini-batch, from a generator of their own (PPO's shuffles and
  action noise draw the same numbers as without demos).
- **Critic warm-up**: for the first ``critic_warmup`` iterations only the value loss moves anything. The actor's
  parameters take no gradient, its observation normalisers stay as they are (they learn only in training mode, and
  the actor is in eval mode during those updates), and the learning rate holds (PPO's adaptive schedule would read
  the frozen actor's zero KL as a reason to raise it). ``freeze_actor=True`` keeps the actor frozen throughout: the
  "BC alone" control, which still trains the critic and logs the BC policy's rollouts.
- **Observations**: demo observations are a TensorDict of the groups the actor sees, so they pass through the
  actor's observation normaliser (and the Local-Geo standardiser of ``DexRepModel``). ``bc_pretrain`` first sets those
  statistics from the demo observations (BC learns in normalised inputs); afterwards only rollouts update them, as in
  PPO: the demo set is small and fixed, and counting it again every iteration would weigh the same states over and
  over in the running mean.
- **State**: the number of updates done (hence k and the warm-up) is saved in the checkpoint (``dapg_state``) and
  restored by a load that restores the iteration (``--resume``).

How the term enters rsl-rl's update: ``PPO.update`` has no loss hook, and it calls ``optimizer.zero_grad()`` once per
mini-batch, just before ``loss.backward()``. ``DAPG`` wraps that call: after zeroing, it back-propagates the weighted
demo term, and PPO's backward then adds its own gradient to it. The rest of PPO (clipping, the adaptive learning rate,
multi-GPU gradient averaging, RND, symmetry) is rsl-rl's own code, unchanged.

Deviations from the original DAPG (docs/dapg.md): mjrl's DAPG is a natural policy gradient (conjugate gradient, 10
iterations, damping 1e-4, a KL step bound) on whitened advantages, one step per iteration, with the demo samples
concatenated to the rollout samples in one mean (the demo term's share then grows with the number of demo pairs);
here it is PPO's clipped surrogate with Adam, rsl-rl's per-rollout advantage normalisation, and the demo term as its
own mean (the paper's equation: two expectations).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

PAIRS_FORMAT = 1
OBS_PREFIX = "obs/"  # npz key of an observation group: obs/<group>
META = ("object", "clip", "licence", "attribution")
STD_FROM = ("actions", "residual")


@dataclasses.dataclass(frozen=True)
class DemoSource:
    """Where a file's pairs came from (its strings), and how many pairs it holds."""

    path: str
    object: str
    clip: str
    licence: str
    attribution: str
    pairs: int


@dataclasses.dataclass
class DemoPairs:
    """(observation, action) pairs: ``obs`` a TensorDict (N,) with one (N, D_g) tensor per observation group, as the
    env's ``get_observations()`` returns them; ``actions`` (N, A) in the env's [-1, 1] action scale."""

    obs: TensorDict
    actions: torch.Tensor
    sources: tuple[DemoSource, ...] = ()
    origin: str = "demo pairs"  # the file or folder they were read from, for messages

    def __len__(self) -> int:
        return self.actions.shape[0]

    def to(self, device) -> DemoPairs:
        return dataclasses.replace(self, obs=self.obs.to(device), actions=self.actions.to(device))

    def select(self, groups) -> DemoPairs:
        return dataclasses.replace(self, obs=self.obs.select(*groups))


# ---------------------------------------------------------------------------------------------------------------------
# files


def save_demo_pairs(path: str | os.PathLike, obs: Mapping, actions, *, object: str, clip: str, licence: str,
                    attribution: str) -> Path:  # fmt: skip
    """Write one file of pairs (to a temporary file, then renamed), checked as ``load_demo_pairs`` checks it.

    ``obs``: {group: (N, D_g)} arrays or tensors, the observation each action was taken in; ``actions``: (N, A) in
    [-1, 1]. ``object`` names the object, ``clip`` the source clip (e.g. the retargeted demo's ``clip``), ``licence``
    and ``attribution`` are carried over from the source (``dexrep_warp.demos.load_demo`` gives all three).
    Layout: ``obs/<group>`` float32 (N, D_g), ``actions`` float32 (N, A), the four strings, ``format``.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"demo pairs path {path}: must end in .npz")
    arrays = {OBS_PREFIX + str(g): _numpy(v) for g, v in obs.items()}
    arrays["actions"] = _numpy(actions)
    meta = {"object": object, "clip": clip, "licence": licence, "attribution": attribution}
    _check_pairs(path, arrays, meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    strings = {k: np.array(str(v)) for k, v in meta.items()}
    np.savez_compressed(tmp, **{k: v.astype(np.float32) for k, v in arrays.items()}, **strings,
                        format=np.array(PAIRS_FORMAT))  # fmt: skip
    os.replace(tmp, path)
    return path


def load_demo_pairs(path: str | os.PathLike) -> DemoPairs:
    """One file of pairs, or every ``*.npz`` of a folder (sorted by name) joined; every file checked (one-line
    ValueErrors naming the file): its layout, row counts, finite values, actions in [-1, 1], and the same observation
    groups and sizes as the folder's first file."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.npz"))
        if not files:
            raise ValueError(f"demo pairs {path}: no .npz files in this folder; give the folder the replay wrote")
    elif path.is_file():
        files = [path]
    else:
        raise ValueError(f"demo pairs {path}: no such file or folder")
    obs, actions, sources, shapes = {}, [], [], None
    for f in files:
        arrays, meta = _read_pairs(f)
        these = {k: v.shape[1] for k, v in arrays.items()}
        if shapes is None:
            shapes = these
        elif these != shapes:
            raise ValueError(f"{f}: arrays {these} differ from {files[0].name}'s {shapes}; every file of a folder must "
                             f"come from one env and observation preset")  # fmt: skip
        for k, v in arrays.items():
            if k != "actions":
                obs.setdefault(k[len(OBS_PREFIX) :], []).append(torch.from_numpy(v))
        actions.append(torch.from_numpy(arrays["actions"]))
        sources.append(DemoSource(str(f), **meta, pairs=len(arrays["actions"])))
    acts = torch.cat(actions)
    td = TensorDict({g: torch.cat(v) for g, v in obs.items()}, batch_size=[acts.shape[0]])
    return DemoPairs(td, acts, tuple(sources), str(path))


def _numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)


def _read_pairs(path: Path) -> tuple[dict, dict]:
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        first = (str(e).splitlines() or [type(e).__name__])[0][:120]
        raise ValueError(f"{path}: not a demo pairs file ({first})") from None
    if "actions" not in out:
        if "q" in out and "human_keypoints" in out:
            raise ValueError(f"{path}: a retargeted demo (train/make_demos.py), not observation-action pairs; replay "
                             f"it in the grasp env and write its pairs with save_demo_pairs")  # fmt: skip
        raise ValueError(f"{path}: not a demo pairs file (no actions array)")
    if "format" not in out or out["format"].shape != () or int(out["format"]) != PAIRS_FORMAT:
        got = out["format"] if "format" in out else "none"
        raise ValueError(f"{path}: demo pairs format {got}, this code reads {PAIRS_FORMAT}")
    missing = [k for k in META if k not in out]
    if missing:
        raise ValueError(f"{path}: demo pairs without {', '.join(missing)}; write the file with save_demo_pairs")
    meta = {k: str(out[k]) for k in META}
    arrays = {k: v for k, v in out.items() if k == "actions" or k.startswith(OBS_PREFIX)}
    _check_pairs(path, arrays, meta)
    return {k: v.astype(np.float32) for k, v in arrays.items()}, meta


def _check_pairs(path, arrays: dict, meta: dict) -> None:
    if not any(k.startswith(OBS_PREFIX) for k in arrays):
        raise ValueError(f"{path}: no observation groups (obs/<group> arrays)")
    n = arrays["actions"].shape[0] if arrays["actions"].ndim else 0
    for k, v in arrays.items():
        if v.ndim != 2 or v.dtype.kind not in "fiu":
            raise ValueError(f"{path}: {k} is {v.dtype}{v.shape}; every array is (pairs, values) numbers")
        if v.shape[0] != n or n == 0:
            raise ValueError(f"{path}: {k} has {v.shape[0]} rows, actions {n}; one observation per action, at least 1")
        if not np.isfinite(v).all():
            raise ValueError(f"{path}: {k} holds {int((~np.isfinite(v)).sum())} non-finite values")
    a = arrays["actions"]
    if np.abs(a).max() > 1.0:
        raise ValueError(f"{path}: actions reach {np.abs(a).max():.3g}; they are the env's [-1, 1] actions "
                         f"(dexrep_warp.demos.replay.demo_actions scales joint targets to them)")  # fmt: skip
    for k in META:
        if not isinstance(meta[k], str) or not meta[k].strip():
            raise ValueError(f"{path}: {k} is empty; say where the demos came from")


def check_demos(demos: DemoPairs, group_dims: Mapping[str, int], num_actions: int, who: str = "policy") -> None:
    """The demos hold every observation group ``who`` sees, at its size, and ``num_actions`` actions; else a one-line
    ValueError naming the group."""
    have = list(demos.obs.keys())
    for g, d in group_dims.items():
        if g not in have:
            raise ValueError(f"{demos.origin}: no observations of the group {g!r} the {who} sees (the demos have "
                             f"{have}); record the demos with the run's observation preset")  # fmt: skip
        if demos.obs[g].shape[-1] != d:
            raise ValueError(f"{demos.origin}: observation group {g!r} has {demos.obs[g].shape[-1]} values, the {who} "
                             f"takes {d}; record the demos in this env with the run's observation preset")  # fmt: skip
    if demos.actions.shape[-1] != num_actions:
        raise ValueError(f"{demos.origin}: {demos.actions.shape[-1]} actions per pair, the {who} has {num_actions}; "
                         f"record the demos in this env")  # fmt: skip


# ---------------------------------------------------------------------------------------------------------------------
# behaviour cloning


def bc_pretrain(actor, demos: DemoPairs, epochs: int = 150, batch: int = 64, lr: float = 1e-5,
                std_from: str = "actions", min_std: float = 0.05) -> list[float]:  # fmt: skip
    """Behaviour cloning of an rsl-rl actor (an ``MLPModel`` with a Gaussian output) on demo pairs; returns the mean
    training MSE of every epoch.

    1. The actor's observation normaliser (and ``DexRepModel``'s Local-Geo standardiser) take the statistics of the
       demo observations, so BC fits the policy to the inputs it will see normalised.
    2. ``epochs`` passes over the pairs in shuffled mini-batches of ``batch``, Adam at ``lr``, on the MSE between the
       actor's mean and the demo action (mean over pairs and action dimensions, as mjrl's BC; the paper's defaults:
       150 epochs, batch 64, lr 1e-5).
    3. The state-independent std is set per action dimension from the demos (as mjrl's BC sets its log-std):
       ``std_from="actions"``: the spread of the demo actions about their mean (mjrl); ``"residual"``: their RMS
       distance from the BC mean (the std that maximises the demos' likelihood under it). Floored at ``min_std``, so
       that a dimension the demos never move (a joint held at a limit) keeps some exploration and a bounded DAPG
       demo-likelihood gradient.

    Torch's global generator shuffles (seeded by run.py). The actor's mode is restored afterwards.
    """
    if not (isinstance(epochs, int) and epochs >= 0):
        raise ValueError(f"bc_pretrain: epochs={epochs!r}; give a whole number >= 0")
    if not (isinstance(batch, int) and batch >= 1):
        raise ValueError(f"bc_pretrain: batch={batch!r}; give a whole number >= 1")
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"bc_pretrain: lr={lr!r}; give a positive number")
    if std_from not in STD_FROM:
        raise ValueError(f"bc_pretrain: std_from={std_from!r}; use one of {STD_FROM}")
    if not (isinstance(min_std, (int, float)) and math.isfinite(min_std) and min_std > 0):
        raise ValueError(f"bc_pretrain: min_std={min_std!r}; give a positive number")
    _std_parameter(actor)  # fails before training when there is no std to set
    check_demos(demos, _actor_group_dims(actor, demos), actor.distribution.output_dim, "actor")
    given = sum(demos.obs[g].shape[-1] for g in actor.obs_groups)
    if given != actor.obs_dim:
        raise ValueError(f"{demos.origin}: the actor's groups {actor.obs_groups} take {actor.obs_dim} values, the "
                         f"demos give {given}")  # fmt: skip
    device = next(actor.parameters()).device
    demos = demos.select(actor.obs_groups).to(device)
    was_training = actor.training
    actor.train()
    actor.update_normalization(demos.obs)
    optimizer = torch.optim.Adam([p for p in actor.parameters() if p.requires_grad], lr=lr)
    losses = []
    for _ in range(epochs):
        total = torch.zeros((), device=device)
        for idx in torch.randperm(len(demos), device=device).split(batch):
            loss = F.mse_loss(actor(demos.obs[idx]), demos.actions[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.detach() * len(idx)
        losses.append(float(total) / len(demos))
    with torch.no_grad():
        if std_from == "actions":
            spread = demos.actions.std(dim=0, unbiased=False)
        else:
            spread = (actor(demos.obs) - demos.actions).square().mean(dim=0).sqrt()
        set_policy_std(actor, spread.clamp_min(min_std))
    actor.train(was_training)
    return losses


def set_policy_std(actor, std: torch.Tensor) -> None:
    """Set the state-independent std of an rsl-rl Gaussian actor (``std_type`` scalar or log) to ``std`` (A,)."""
    param, log = _std_parameter(actor)
    with torch.no_grad():
        param.copy_(std.log() if log else std)


def _std_parameter(actor) -> tuple[torch.nn.Parameter, bool]:
    dist = getattr(actor, "distribution", None)
    for name, log in (("std_param", False), ("log_std_param", True)):
        param = getattr(dist, name, None)
        if isinstance(param, torch.nn.Parameter):
            return param, log
    raise ValueError(f"bc_pretrain: the actor's {type(dist).__name__} has no state-independent std to set; use "
                     f"rsl-rl's GaussianDistribution")  # fmt: skip


def _actor_group_dims(actor, demos: DemoPairs) -> dict[str, int]:
    dims = getattr(actor, "_group_dims", None)  # DexRepModel keeps them; a plain MLPModel only their total
    if dims is not None:
        return dict(dims)
    return {g: (demos.obs[g].shape[-1] if g in demos.obs.keys() else -1) for g in actor.obs_groups}


def demo_log_prob(actor, obs: TensorDict, actions: torch.Tensor) -> torch.Tensor:
    """ln pi(a | s) per pair under the actor's distribution: the actor's forward pass without drawing a sample (so
    the demo term leaves torch's global generator, hence PPO's action noise, as it was)."""
    actor.distribution.update(actor.mlp(actor.get_latent(obs)))
    return actor.get_output_log_prob(actions)


# ---------------------------------------------------------------------------------------------------------------------
# DAPG


class DAPG(PPO):
    """rsl-rl's PPO plus the DAPG demonstration term, a critic warm-up and the BC pre-training hook (module docstring).

    Keyword arguments besides PPO's (``AlgorithmCfg.extra``; ``DAPG.settings()`` lists them with their defaults):
    demos (a folder or file of demo pairs, or a ``DemoPairs``; loaded when first needed), demo_coef (lambda0),
    demo_decay (lambda1), demo_decay_interval (iterations per k), demo_batch_size (None: PPO's mini-batch size),
    critic_warmup (iterations), freeze_actor, and bc_epochs / bc_batch_size / bc_lr / bc_std_from / bc_min_std for
    ``prepare_demos`` (``bc_pretrain``'s arguments).
    """

    SETTINGS = ("demos", "demo_coef", "demo_decay", "demo_decay_interval", "demo_batch_size", "critic_warmup",
                "freeze_actor", "bc_epochs", "bc_batch_size", "bc_lr", "bc_std_from", "bc_min_std")  # fmt: skip

    def __init__(self, actor, critic, storage, demos: str | os.PathLike | DemoPairs | None = None,
                 demo_coef: float = 0.1, demo_decay: float = 0.95, demo_decay_interval: int = 1,
                 demo_batch_size: int | None = None, critic_warmup: int = 0, freeze_actor: bool = False,
                 bc_epochs: int = 150, bc_batch_size: int = 64, bc_lr: float = 1e-5, bc_std_from: str = "actions",
                 bc_min_std: float = 0.05, **ppo_kwargs):  # fmt: skip
        def bad(name, value, want):
            return ValueError(f"DAPG {name}={value!r}: give {want} (agent.algorithm.extra.{name})")

        if not (_number(demo_coef) and demo_coef >= 0):
            raise bad("demo_coef", demo_coef, "a number >= 0 (the paper's lambda0: 0.1)")
        if not (_number(demo_decay) and 0 < demo_decay <= 1):
            raise bad("demo_decay", demo_decay, "a number in (0, 1] (the paper's lambda1: 0.95)")
        for name, value, low in (("demo_decay_interval", demo_decay_interval, 1), ("critic_warmup", critic_warmup, 0),
                                 ("bc_epochs", bc_epochs, 0), ("bc_batch_size", bc_batch_size, 1)):  # fmt: skip
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise bad(name, value, f"a whole number >= {low}")
        if demo_batch_size is not None and not (isinstance(demo_batch_size, int) and demo_batch_size >= 1):
            raise bad("demo_batch_size", demo_batch_size, "a whole number >= 1, or None for PPO's mini-batch size")
        if not isinstance(freeze_actor, bool):
            raise bad("freeze_actor", freeze_actor, "True or False")
        if not (_number(bc_lr) and bc_lr > 0):
            raise bad("bc_lr", bc_lr, "a positive number")
        if bc_std_from not in STD_FROM:
            raise bad("bc_std_from", bc_std_from, f"one of {STD_FROM}")
        if not (_number(bc_min_std) and bc_min_std > 0):
            raise bad("bc_min_std", bc_min_std, "a positive number")
        if actor.is_recurrent:
            raise ValueError("DAPG: a recurrent actor; demo pairs are single steps, use a feed-forward actor")
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.demo_coef, self.demo_decay = float(demo_coef), float(demo_decay)
        self.demo_decay_interval, self.demo_batch_size = demo_decay_interval, demo_batch_size
        self.critic_warmup, self.freeze_actor = critic_warmup, freeze_actor
        self.bc = dict(epochs=bc_epochs, batch=bc_batch_size, lr=float(bc_lr), std_from=bc_std_from,
                       min_std=float(bc_min_std))  # fmt: skip
        self.updates = 0  # update() calls done (saved): k and the warm-up follow from it
        self._demo_source, self._demos = demos, None
        self._group_dims = {g: storage.observations[g].shape[-1] for g in actor.obs_groups}
        self._num_actions = storage.actions.shape[-1]
        # demo mini-batches from a generator of their own, seeded by the run's seed (run.py: torch.manual_seed)
        self._generator = torch.Generator().manual_seed(torch.initial_seed())
        self._demo_term = None  # (weight, demos) while an update adds the demo term
        self._demo_nll: list[torch.Tensor] = []
        self._optimizer_zero_grad = self.optimizer.zero_grad
        self.optimizer.zero_grad = self._zero_grad_and_add_demo_term

    @classmethod
    def settings(cls, **changes) -> dict:
        """The DAPG keyword arguments with their defaults, ``changes`` applied (for ``AlgorithmCfg.extra``)."""
        unknown = sorted(set(changes) - set(cls.SETTINGS))
        if unknown:
            raise ValueError(f"DAPG has no setting(s) {unknown}; it has {list(cls.SETTINGS)}")
        params = inspect.signature(cls.__init__).parameters
        return {k: changes.get(k, params[k].default) for k in cls.SETTINGS}

    # -- the schedule ---------------------------------------------------------------------------------------------

    @property
    def actor_frozen(self) -> bool:
        """Whether the next update moves the critic only (warm-up, or the BC-alone control)."""
        return self.freeze_actor or self.updates < self.critic_warmup

    @property
    def k(self) -> int:
        """The demo term's decay exponent for the next update: policy updates done // demo_decay_interval."""
        return max(0, self.updates - self.critic_warmup) // self.demo_decay_interval

    def demo_weight(self) -> float:
        """lambda0 * lambda1^k for the next update (0 while the actor is frozen)."""
        return 0.0 if self.actor_frozen else self.demo_coef * self.demo_decay**self.k

    # -- the demos ------------------------------------------------------------------------------------------------

    @property
    def demos(self) -> DemoPairs:
        """The demo pairs of the actor's groups on the algorithm's device, loaded and checked when first asked for."""
        if self._demos is None:
            if self._demo_source is None:
                raise ValueError("DAPG: no demos; pass a folder of demo pairs (run.py --demos DIR, or "
                                 "agent.algorithm.extra.demos)")  # fmt: skip
            source = self._demo_source
            demos = source if isinstance(source, DemoPairs) else load_demo_pairs(source)
            check_demos(demos, self._group_dims, self._num_actions, "actor")
            self._demos = demos.select(self._group_dims).to(self.device)
        return self._demos

    def prepare_demos(self, pretrain: bool = True) -> list[float] | None:
        """Load and check the demos (a one-line ValueError before any rollout), then, for a new run (``pretrain``),
        behaviour-clone the actor on them (``bc_pretrain`` with the bc_* settings; nothing when bc_epochs is 0).
        Returns BC's per-epoch MSE, or None when it did not run. train/run.py calls it once, before training (with
        ``pretrain=False`` on --resume: the checkpoint holds the trained actor)."""
        bc = pretrain and self.bc["epochs"] > 0
        if bc or (not self.freeze_actor and self.demo_coef > 0):
            self.demos  # noqa: B018 -- loads and checks them
        return bc_pretrain(self._raw_actor, self.demos, **self.bc) if bc else None

    def _demo_batch(self, n: int) -> torch.Tensor | None:
        """Indices of the next demo mini-batch, or None for all of them."""
        size = self.demo_batch_size
        if size is None:  # PPO's mini-batch size
            size = self.storage.num_envs * self.storage.num_transitions_per_env // self.num_mini_batches
        if size >= n:
            return None
        return torch.randperm(n, generator=self._generator)[:size].to(self.device)

    # -- the update -----------------------------------------------------------------------------------------------

    def _zero_grad_and_add_demo_term(self, set_to_none: bool = True) -> None:
        """PPO's ``optimizer.zero_grad()`` (once per mini-batch, just before its backward), then the weighted demo
        term's backward, so that PPO's gradient adds to it."""
        self._optimizer_zero_grad(set_to_none=set_to_none)
        if self._demo_term is None:
            return
        weight, demos = self._demo_term
        idx = self._demo_batch(len(demos))
        obs, actions = (demos.obs, demos.actions) if idx is None else (demos.obs[idx], demos.actions[idx])
        device_type = torch.device(self.device).type
        with torch.amp.autocast(device_type=device_type, enabled=self.use_mixed_precision, dtype=torch.bfloat16):
            nll = -demo_log_prob(self._raw_actor, obs, actions).mean()
        (weight * nll).backward()
        self._demo_nll.append(nll.detach())

    def update(self) -> tuple[dict[str, float], dict[str, float]]:
        """PPO's update with the demo term in every mini-batch, or the critic alone while the actor is frozen.
        Logs Loss/demo_nll (the unweighted demo term) and DAPG/demo_weight, DAPG/k, DAPG/actor_frozen."""
        frozen, k, weight = self.actor_frozen, self.k, self.demo_weight()
        self._demo_nll = []
        self._demo_term = (weight, self.demos) if weight > 0.0 else None
        restore = self._freeze_actor() if frozen else None
        try:
            loss_dict, stats_dict = super().update()
        finally:
            self._demo_term = None
            if restore is not None:
                restore()
        self.updates += 1
        if self._demo_nll:
            loss_dict["demo_nll"] = torch.stack(self._demo_nll).mean().item()
        stats_dict.update({"DAPG/demo_weight": weight, "DAPG/k": k, "DAPG/actor_frozen": float(frozen)})
        return loss_dict, stats_dict

    def _freeze_actor(self):
        """Freeze the actor for one update: no gradient to its parameters, its normalisers unchanged (eval mode), the
        learning rate held. Returns the function that undoes it."""
        actor = self._raw_actor
        flags = [(p, p.requires_grad) for p in actor.parameters()]
        actor.requires_grad_(False)
        schedule, self.schedule = self.schedule, "fixed"  # the adaptive lr would read the frozen actor's KL of ~0
        training = actor.training
        actor.eval()

        def restore():
            for p, flag in flags:
                p.requires_grad_(flag)
            self.schedule = schedule
            actor.train(training)

        return restore

    # -- checkpoints ----------------------------------------------------------------------------------------------

    def save(self) -> dict:
        saved = super().save()
        saved["dapg_state"] = {"updates": self.updates}
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """PPO's load; the DAPG state (updates, hence k and the warm-up) comes back with the iteration."""
        resumes = super().load(loaded_dict, load_cfg, strict)
        restore_iteration = load_cfg is None or load_cfg.get("iteration", False)
        if restore_iteration and "dapg_state" in loaded_dict:
            self.updates = int(loaded_dict["dapg_state"]["updates"])
        return resumes


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

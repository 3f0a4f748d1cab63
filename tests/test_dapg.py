"""BC + DAPG (dexrep_warp/dapg.py) on a toy torch VecEnv: no simulator, CPU, a few seconds.

The DAPG update is checked against rsl-rl's own PPO update on the same rollout, BC against numpy statistics, the
schedule against lambda0 * lambda1^k, and run.py's --demos / --bc_epochs / --resume path end to end on a toy task.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import one_line_error
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from dexrep_warp import tasks as task_registry
from dexrep_warp.configs import from_dict
from dexrep_warp.dapg import DAPG, DemoPairs, bc_pretrain, load_demo_pairs, save_demo_pairs
from dexrep_warp.rl import RunnerCfg
from dexrep_warp.runs import runner_class
from dexrep_warp.tasks import TaskSpec, agents

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import run  # noqa: E402

GROUPS = {"prop": 3, "dexrep": 4}
NUM_ACTIONS = 2
# the toy expert: a = tanh(obs @ W), obs the groups concatenated in GROUPS order
W = torch.randn(sum(GROUPS.values()), NUM_ACTIONS, generator=torch.Generator().manual_seed(7))


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """These networks are tiny: on a small shared CPU, torch's thread pool only adds waiting (tens of seconds)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def expert(obs: TensorDict) -> torch.Tensor:
    return torch.tanh(torch.cat([obs[g] for g in GROUPS], dim=-1) @ W)


@dataclasses.dataclass
class ToyEnvCfg:
    num_envs: int = 4
    device: str | None = None
    seed: int = 0
    obs: str = "toy"
    objects: tuple[str, ...] = ("point",)
    episode_length: int = 5


class ToyEnv(VecEnv):
    """Random observations each step, reward -||a - expert(obs)||^2, episodes of ``episode_length`` steps."""

    def __init__(self, cfg: ToyEnvCfg, verbose: bool = True):
        self.cfg, self.num_envs, self.num_actions = cfg, cfg.num_envs, NUM_ACTIONS
        self.max_episode_length, self.device = cfg.episode_length, "cpu"
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.episode_length_buf = torch.zeros(cfg.num_envs, dtype=torch.long)
        self.obs = self._draw()

    def _draw(self) -> TensorDict:
        n = self.num_envs
        return TensorDict({g: torch.randn(n, d, generator=self.generator) for g, d in GROUPS.items()}, batch_size=[n])

    def get_observations(self) -> TensorDict:
        return self.obs

    def step(self, actions):
        rewards = -(actions - expert(self.obs)).square().sum(-1)
        self.episode_length_buf += 1
        dones = self.episode_length_buf >= self.max_episode_length
        self.episode_length_buf[dones] = 0
        self.obs = self._draw()
        return self.obs, rewards, dones.long(), {"time_outs": dones.clone(), "log": {}}


def _toy_agent(preset, env_cfg):
    cfg = agents.ppo("isaaclab", list(GROUPS), hidden_dims=(16,))
    cfg.num_steps_per_env = 4
    return agents.demo_preset(preset, cfg)


TASKS = {
    "toy": TaskSpec(
        name="toy",
        env_cfg=lambda hand="point": ToyEnvCfg(),
        env=ToyEnv,
        agent=_toy_agent,
        hands=("point",),
        obs_presets={"toy": tuple(GROUPS)},
        presets=agents.DEMO_PRESETS,
        metrics=("reward",),
        feature_sets=(),
    )
}


def demo_arrays(rng, n: int) -> tuple[dict, np.ndarray]:
    obs = {g: rng.normal(size=(n, d)).astype(np.float32) for g, d in GROUPS.items()}
    td = TensorDict({g: torch.from_numpy(v) for g, v in obs.items()}, batch_size=[n])
    return obs, expert(td).numpy()


def demo_pairs(rng, n: int) -> DemoPairs:
    obs, actions = demo_arrays(rng, n)
    td = TensorDict({g: torch.from_numpy(v) for g, v in obs.items()}, batch_size=[n])
    return DemoPairs(td, torch.from_numpy(actions))


META = dict(clip="MyoHand_toy_lift.npz", licence="Apache-2.0 (test)", attribution="toy expert")


def write_demo_dir(rng, folder: Path, sizes=(5, 7)) -> Path:
    for i, n in enumerate(sizes):
        save_demo_pairs(folder / f"object{i}.npz", *demo_arrays(rng, n), object=f"object{i}", **META)
    return folder


def rollout(class_name: str, seed: int, steps: int = 5, **algorithm) -> object:
    """A PPO-family algorithm built by rsl-rl's runner on the toy env, after one rollout and compute_returns."""
    demos = algorithm.pop("demos", None)
    torch.manual_seed(seed)
    env = ToyEnv(ToyEnvCfg(seed=seed))
    cfg = agents.ppo("isaaclab", list(GROUPS), hidden_dims=(16,))
    cfg.num_steps_per_env = steps
    fields = {k: v for k, v in algorithm.items() if k in {f.name for f in dataclasses.fields(cfg.algorithm)}}
    extra = {k: v for k, v in algorithm.items() if k not in fields}
    cfg.algorithm = dataclasses.replace(cfg.algorithm, class_name=class_name, extra=extra, **fields)
    train_cfg = cfg.to_rsl_rl(seed)
    if demos is not None:  # a DemoPairs object (a config holds a folder)
        train_cfg["algorithm"]["demos"] = demos
    alg = OnPolicyRunner(env, train_cfg, log_dir=None, device="cpu").alg
    alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(steps):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    return alg


def reference_nll(actor, demos: DemoPairs) -> torch.Tensor:
    """mean -ln N(a; mu(s), sigma) summed over action dims, from the actor's deterministic output and its std."""
    mean = actor(demos.obs)
    dist = actor.distribution
    std = dist.std_param if hasattr(dist, "std_param") else dist.log_std_param.exp()
    return -torch.distributions.Normal(mean, std).log_prob(demos.actions).sum(-1).mean()


def test_demo_pairs_round_trip_and_bad_files_are_one_line_errors(rng, tmp_path):
    folder = write_demo_dir(rng, tmp_path / "pairs", sizes=(3, 6))
    raw = [np.load(folder / f"object{i}.npz") for i in range(2)]
    demos = load_demo_pairs(folder)
    assert len(demos) == 9 and sorted(demos.obs.keys()) == sorted(GROUPS)
    for g in GROUPS:
        np.testing.assert_array_equal(demos.obs[g].numpy(), np.concatenate([r[f"obs/{g}"] for r in raw]))
    np.testing.assert_array_equal(demos.actions.numpy(), np.concatenate([r["actions"] for r in raw]))
    assert [(s.object, s.pairs, s.clip, s.licence) for s in demos.sources] == [
        ("object0", 3, META["clip"], META["licence"]), ("object1", 6, META["clip"], META["licence"])]  # fmt: skip
    assert len(load_demo_pairs(folder / "object1.npz")) == 6

    obs, actions = demo_arrays(rng, 4)
    bad = tmp_path / "bad"
    bad.mkdir()

    def write(name, **arrays):
        base = {f"obs/{g}": v for g, v in obs.items()} | {"actions": actions, "format": np.array(1)}
        base |= {k: np.array(v) for k, v in (META | {"object": "x"}).items()}
        np.savez(bad / name, **{k: v for k, v in (base | arrays).items() if v is not None})
        return bad / name

    cases = [
        (tmp_path / "nowhere", "no such file or folder"),
        (tmp_path / "pairs" / "..", "no .npz files in this folder"),
        (write("nan.npz", actions=np.where(actions > 0, np.nan, actions)), "actions holds"),
        (write("big.npz", actions=actions * 3), "actions reach"),
        (write("rows.npz", **{"obs/prop": obs["prop"][:3]}), "obs/prop has 3 rows, actions 4"),
        (write("flat.npz", **{"obs/dexrep": obs["dexrep"].ravel()}), "every array is (pairs, values) numbers"),
        (write("format.npz", format=np.array(7)), "demo pairs format 7, this code reads 1"),
        (write("nolicence.npz", licence=None), "demo pairs without licence"),
        (write("emptyclip.npz", clip=np.array(" ")), "clip is empty"),
        (write("noactions.npz", actions=None), "no actions array"),
        (
            write("retargeted.npz", actions=None, q=np.zeros((4, 30)), human_keypoints=np.zeros((4, 21, 3))),
            "a retargeted demo (train/make_demos.py), not observation-action pairs",
        ),
    ]
    (bad / "junk.npz").write_bytes(b"PK\x03\x04 not a zip")
    cases.append((bad / "junk.npz", "not a demo pairs file"))
    other = tmp_path / "mixed"
    write_demo_dir(rng, other, sizes=(2,))
    save_demo_pairs(other / "z.npz", {"prop": obs["prop"]}, actions, object="z", **META)
    cases.append((other, "differ from object0.npz's"))
    for path, match in cases:
        with pytest.raises(ValueError) as err:
            load_demo_pairs(path)
        msg = str(err.value)
        assert match in msg and "\n" not in msg, (path, msg)
    with pytest.raises(ValueError, match="actions reach"):  # the writer refuses what the reader would
        save_demo_pairs(tmp_path / "w.npz", obs, actions * 2, object="w", **META)
    assert not (tmp_path / "w.npz").exists()


@pytest.mark.parametrize("std_type,std_from", [("scalar", "actions"), ("log", "residual")])
def test_bc_fits_a_tiny_fixture_sets_the_normaliser_and_the_std_from_the_demos(rng, std_type, std_from):
    torch.manual_seed(int(rng.integers(1 << 31)))
    overfit = std_from == "actions"  # a long full-batch fit of 12 pairs; else a short mini-batch one
    demos = demo_pairs(rng, 12 if overfit else 24)
    demos.actions[:, 1] = 0.3  # a joint the demos hold still: its spread is 0, floored at min_std
    cfg = agents.ppo("isaaclab", list(GROUPS), hidden_dims=(64,))
    dist = {"class_name": "GaussianDistribution", "std_type": std_type}
    actor_cfg = cfg.actor.to_rsl_rl() | {"distribution_cfg": dist}
    from rsl_rl.utils import resolve_class

    cls, kw = resolve_class(actor_cfg)
    actor = cls(demos.obs, {"actor": list(GROUPS)}, "actor", NUM_ACTIONS, **kw)
    epochs, batch = (400, 12) if overfit else (5, 8)
    losses = bc_pretrain(actor, demos, epochs=epochs, batch=batch, lr=3e-3, std_from=std_from, min_std=0.05)
    assert len(losses) == epochs and all(math.isfinite(x) for x in losses)
    x = np.concatenate([demos.obs[g].numpy() for g in GROUPS], axis=1)
    np.testing.assert_allclose(actor.obs_normalizer.mean.numpy(), x.mean(0), atol=1e-5)
    np.testing.assert_allclose(actor.obs_normalizer.std.numpy(), x.std(0), rtol=1e-4)
    with torch.no_grad():
        mean = actor(demos.obs).numpy()
        std = actor.distribution.std_param if std_type == "scalar" else actor.distribution.log_std_param.exp()
    a = demos.actions.numpy()
    spread = a.std(0) if std_from == "actions" else np.sqrt(((mean - a) ** 2).mean(0))
    np.testing.assert_allclose(std.detach().numpy(), np.maximum(spread, 0.05), rtol=1e-5)
    if overfit:  # the loss goes to ~0 and the actions are reproduced
        assert losses[-1] < 1e-6 * losses[0], (losses[0], losses[-1])
        assert np.abs(mean - a).max() < 1e-3
    with pytest.raises(ValueError, match="observation group 'dexrep' has 3 values, the actor takes 4"):
        bc_pretrain(actor, DemoPairs(demos.obs.apply(lambda t: t[:, :3]), demos.actions), epochs=1)


def test_dapg_update_is_ppo_update_plus_the_demo_term(rng):
    """Same seed, same rollout, SGD: DAPG's step differs from rsl-rl PPO's by exactly -lr * w * grad(demo NLL)."""
    seed, demos, lr, w = int(rng.integers(1 << 30)), demo_pairs(rng, 6), 0.05, 0.3
    common = dict(num_learning_epochs=1, num_mini_batches=1, schedule="fixed", learning_rate=lr, max_grad_norm=1e9,
                  optimizer="sgd")  # fmt: skip
    ppo = rollout("PPO", seed, **common)
    dapg = rollout("dexrep_warp.dapg:DAPG", seed, demos=demos, demo_coef=w, **common)
    for a, b in zip(ppo.storage.actions, dapg.storage.actions):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # the same rollout
    start = copy.deepcopy(dapg.actor)
    nll = reference_nll(start, demos)
    grads = torch.autograd.grad(w * nll, list(start.parameters()), allow_unused=True)
    before = [p.detach().clone() for p in start.parameters()]
    torch.manual_seed(seed)  # the same mini-batch shuffle in both updates
    ppo_losses, _ = ppo.update()
    torch.manual_seed(seed)
    dapg_losses, stats = dapg.update()
    for p0, g, pp, pd in zip(before, grads, ppo.actor.parameters(), dapg.actor.parameters()):
        expected = -lr * (torch.zeros_like(p0) if g is None else g)
        torch.testing.assert_close(pd - pp, expected, rtol=1e-4, atol=1e-6)  # float32 rounding of the parameters
    assert any(g is not None and g.abs().max() > 1e-3 for g in grads)  # the term moves the actor
    for pp, pd in zip(ppo.critic.parameters(), dapg.critic.parameters()):
        torch.testing.assert_close(pd, pp, rtol=0, atol=0)  # and leaves the critic alone
    # the logged demo term against numpy: -ln N(a; mu, sigma) summed over dims, averaged over pairs
    with torch.no_grad():
        mu, sigma = start(demos.obs).numpy(), start.distribution.std_param.numpy()
    a = demos.actions.numpy()
    nll_np = (0.5 * ((a - mu) / sigma) ** 2 + np.log(sigma) + 0.5 * np.log(2 * np.pi)).sum(-1).mean()
    assert dapg_losses["demo_nll"] == pytest.approx(nll_np, rel=1e-5)
    for key in ("surrogate", "value", "entropy"):
        assert dapg_losses[key] == pytest.approx(ppo_losses[key], rel=1e-6, abs=1e-8)
    assert stats["DAPG/demo_weight"] == w and stats["DAPG/k"] == 0


def test_with_the_ppo_terms_zeroed_dapg_is_gradient_descent_on_the_demo_likelihood(rng):
    """Zero advantages and no entropy bonus: every PPO mini-batch (2 epochs x 2) moves the actor by Adam on
    w * NLL(demos) alone, clipped at max_grad_norm as PPO clips."""
    seed, demos, lr, w = int(rng.integers(1 << 30)), demo_pairs(rng, 8), 3e-3, 0.7
    dapg = rollout("dexrep_warp.dapg:DAPG", seed, demos=demos, demo_coef=w, num_learning_epochs=2, num_mini_batches=2,
                   schedule="fixed", learning_rate=lr, entropy_coef=0.0, max_grad_norm=1.0)  # fmt: skip
    with torch.inference_mode():
        dapg.storage.advantages.zero_()
    start = copy.deepcopy(dapg.actor)
    ref = copy.deepcopy(start)
    opt = torch.optim.Adam(ref.parameters(), lr=lr)
    for _ in range(4):
        opt.zero_grad()
        (w * reference_nll(ref, demos)).backward()
        torch.nn.utils.clip_grad_norm_(ref.parameters(), 1.0)
        opt.step()
    _, stats = dapg.update()
    for pr, pd in zip(ref.parameters(), dapg.actor.parameters()):
        torch.testing.assert_close(pd, pr, rtol=1e-5, atol=1e-6)
    assert max(float((pr - p0).detach().abs().max()) for pr, p0 in zip(ref.parameters(), start.parameters())) > 1e-4
    assert stats["DAPG/demo_weight"] == w


def test_critic_warmup_freezes_the_actor_and_the_demo_weight_decays_per_policy_update(rng):
    warmup, interval, lam0, lam1, iterations = 2, 2, 0.2, 0.5, 7
    torch.manual_seed(int(rng.integers(1 << 30)))
    env = ToyEnv(ToyEnvCfg(seed=int(rng.integers(1 << 30))))
    cfg = agents.dapg(agents.ppo("isaaclab", list(GROUPS), hidden_dims=(16,)), demo_coef=lam0, demo_decay=lam1,
                      demo_decay_interval=interval, critic_warmup=warmup)  # fmt: skip
    cfg.num_steps_per_env = 3
    train_cfg = cfg.to_rsl_rl(0)
    train_cfg["algorithm"]["demos"] = demo_pairs(rng, 6)
    runner = OnPolicyRunner(env, train_cfg, log_dir=None, device="cpu")
    alg = runner.alg
    states = [(copy.deepcopy(alg.actor.state_dict()), copy.deepcopy(alg.critic.state_dict()), alg.learning_rate)]
    weights = []

    def record(runner, it, loss_dict, stats_dict):
        states.append((copy.deepcopy(alg.actor.state_dict()), copy.deepcopy(alg.critic.state_dict()),
                       alg.learning_rate))  # fmt: skip
        weights.append(stats_dict["DAPG/demo_weight"])

    runner.iteration_callbacks.append(record)
    runner.learn(iterations)

    def same(a, b):
        return all(torch.equal(a[k], b[k]) for k in a)

    actor0, critic0, lr0 = states[0]
    for it in range(1, warmup + 1):  # warm-up: the actor (weights and normaliser) and the lr stay, the critic learns
        assert same(states[it][0], actor0) and not same(states[it][1], states[it - 1][1]) and states[it][2] == lr0
    assert not same(states[warmup + 1][0], actor0)
    expected = [0.0] * warmup + [lam0 * lam1 ** ((u - warmup) // interval) for u in range(warmup, iterations)]
    assert weights == pytest.approx(expected, rel=1e-12)
    # the normaliser counted the rollouts of the policy updates only (no warm-up rollouts, no demo observations)
    assert int(alg.actor.obs_normalizer.count) == env.num_envs * 3 * (iterations - warmup)
    assert alg.updates == iterations and alg.k == (iterations - warmup) // interval


def test_run_py_bc_dapg_resume_and_one_line_errors(rng, tmp_path, capsys, monkeypatch):
    """run.py on a toy task: --demos and --bc_epochs, the DAPG state across --resume, the policy rebuilt as eval.py
    rebuilds it (without the demos), and bad demo input as one-line errors that leave no run folder."""
    monkeypatch.setitem(task_registry._TASKS, "toy", __name__)
    demos = write_demo_dir(rng, tmp_path / "pairs")
    toy = ["--task", "toy", "--device", "cpu", "--num_envs", "4"]
    logs = tmp_path / "logs"
    first = tmp_path / "first"
    run.main([*toy, "--preset", "dapg", "--demos", str(demos), "--bc_epochs", "3", "--max_iterations", "2",
              "--log_dir", str(first), "--set", "agent.algorithm.extra.critic_warmup=1"])  # fmt: skip
    out = capsys.readouterr().out
    assert "run.py: 12 demo pairs from 2 file(s)" in out and "BC pre-training, 3 epochs on 12 demo pairs" in out
    ckpt = torch.load(first / "model_1.pt", weights_only=False)
    assert ckpt["dapg_state"] == {"updates": 2}
    # model_0 is the warm-up iteration: the actor as BC left it, its std the demo actions' spread (floored)
    a = load_demo_pairs(demos).actions.numpy()
    bc_std = torch.load(first / "model_0.pt", weights_only=False)["actor_state_dict"]["distribution.std_param"]
    np.testing.assert_allclose(bc_std.numpy(), np.maximum(a.std(0), 0.05), rtol=1e-5)
    run.main([*toy, "--preset", "dapg", "--demos", str(demos), "--max_iterations", "1", "--resume",
              str(first / "model_1.pt"), "--log_dir", str(tmp_path / "resumed"), "--set",
              "agent.algorithm.extra.critic_warmup=1"])  # fmt: skip
    assert "BC pre-training" not in capsys.readouterr().out  # the checkpoint holds the trained actor
    resumed = torch.load(tmp_path / "resumed" / "model_2.pt", weights_only=False)
    assert resumed["dapg_state"] == {"updates": 3} and resumed["iter"] == 2
    # eval.py's construction from run_config.json needs no demos (they are read only to train)
    config = json.loads((first / "run_config.json").read_text())
    assert config["agent"]["algorithm"]["extra"]["demos"] == str(demos.resolve())
    shutil.rmtree(demos)
    agent = from_dict(RunnerCfg, config["agent"])
    runner = runner_class(agent.class_name)(ToyEnv(ToyEnvCfg()), agent.to_rsl_rl(seed=0), log_dir=None, device="cpu")
    runner.load(str(first / "model_1.pt"), load_cfg={"actor": True, "critic": False, "optimizer": False,
                                                     "iteration": False})  # fmt: skip
    assert isinstance(runner.alg, DAPG) and runner.alg.updates == 0
    demos = write_demo_dir(rng, tmp_path / "pairs")

    wrong = tmp_path / "wrong"
    save_demo_pairs(wrong / "x.npz", {"prop": np.zeros((2, 5)), "dexrep": np.zeros((2, 4))}, np.zeros((2, 2)),
                    object="x", **META)  # fmt: skip
    table = [
        (["--preset", "dapg"], "--preset dapg: learns from demos; pass --demos DIR"),
        (["--preset", "dapg", "--demos", str(tmp_path / "none")], "no such file or folder"),
        (["--preset", "ppo", "--demos", str(demos)], "--demos: preset 'ppo' learns from no demos"),
        (["--preset", "bc", "--demos", str(demos), "--bc_epochs", "-1"], "--bc_epochs -1: give 0 or more"),
        (["--preset", "dapg", "--demos", str(wrong)], "observation group 'prop' has 5 values, the actor takes 3"),
        (
            ["--preset", "dapg", "--demos", str(demos), "--set", "agent.algorithm.extra.demo_decay=1.5"],
            "DAPG demo_decay=1.5: give a number in (0, 1]",
        ),
    ]
    for argv, match in table:
        one_line_error(capsys, run.main, [*toy, *argv, "--log_root", str(logs)], match)
    left = [p for p in logs.rglob("*") if p.is_file() or p.parent != logs] if logs.exists() else []
    assert not left, left  # failed runs leave no run folder

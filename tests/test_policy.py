"""DexRepModel: per-group encoders, and JIT / ONNX exports that keep them (outputs compared with the live model)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from dexrep_warp.policy import DexRepModel

GROUPS = {"prop": 211, "dexrep": 1080, "localgeo": 1280}
ENCODERS = {"dexrep": {"norm": "layer"}, "localgeo": {"norm": "l2", "standardize": True}}


def make_model(rng, batch=32):
    torch.manual_seed(int(rng.integers(1 << 31)))
    obs = TensorDict({g: torch.randn(batch, d) for g, d in GROUPS.items()}, batch_size=[batch])
    model = DexRepModel(obs, {"actor": list(GROUPS)}, "actor", 20, encoders=ENCODERS, hidden_dims=[64, 32],
                        distribution_cfg={"class_name": "rsl_rl.modules.distribution:GaussianDistribution",
                                          "init_std": 0.8})  # fmt: skip
    model.train()
    model.update_normalization(TensorDict({g: 3.0 * v + 1.0 for g, v in obs.items()}, batch_size=[batch]))
    return model.eval(), obs


def test_latent_is_the_encoded_groups(rng):
    model, obs = make_model(rng)
    latent = model.get_latent(obs)
    assert latent.shape == (32, 3 * 128)
    # L2-normalised Local-Geo encoding has unit norm; LayerNorm'ed DexRep encoding has zero mean
    np.testing.assert_allclose(latent[:, 256:].norm(dim=-1).detach().numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose(latent[:, 128:256].mean(dim=-1).detach().numpy(), 0.0, atol=1e-5)
    # changing one group changes only its slice of the latent
    other = obs.clone()
    other["dexrep"] = torch.randn_like(other["dexrep"])
    diff = (model.get_latent(other) - latent).abs().amax(0)
    assert diff[:128].max() == 0 and diff[256:].max() == 0 and diff[128:256].min() > 0


def test_jit_and_onnx_exports_keep_the_encoders(rng, tmp_path):
    model, obs = make_model(rng)
    x = torch.cat([obs[g] for g in GROUPS], dim=-1)
    with torch.no_grad():
        live = model(obs)
        jit = torch.jit.script(model.as_jit())
        np.testing.assert_allclose(jit(x).numpy(), live.numpy(), atol=1e-5)
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    wrapper = model.as_onnx()
    path = tmp_path / "policy.onnx"
    torch.onnx.export(wrapper, wrapper.get_dummy_inputs(), path, input_names=wrapper.input_names,
                      output_names=wrapper.output_names, opset_version=18, dynamo=False)  # fmt: skip
    onnx.checker.check_model(str(path))
    (out,) = ReferenceEvaluator(str(path)).run(None, {"obs": x[:1].numpy()})
    np.testing.assert_allclose(out, live[:1].numpy(), atol=1e-4)


def test_unknown_encoder_group_is_a_clear_error(rng):
    obs = TensorDict({"prop": torch.randn(4, 8)}, batch_size=[4])
    with pytest.raises(ValueError, match="encoders for \\['dexrep'\\]"):
        DexRepModel(obs, {"actor": ["prop"]}, "actor", 2, encoders={"dexrep": {}})


def test_localgeo_standardizer_uses_running_statistics_not_the_batch(rng):
    """In training mode (rollouts, PPO updates) a row's action must not depend on the other rows of its batch,
    or PPO's old and new log-probabilities disagree; the statistics move only in update_normalization."""
    model, obs = make_model(rng)
    std = model.encoders["localgeo"].standardizer
    np.testing.assert_allclose(std.mean.numpy(), 3.0 * obs["localgeo"].mean(0).numpy() + 1.0, rtol=1e-4, atol=1e-4)
    model.train()
    with torch.no_grad():
        whole = model(obs)
        first = model(obs[:4])
    np.testing.assert_allclose(first.numpy(), whole[:4].numpy(), atol=1e-5)
    before = std.mean.clone()
    model.update_normalization(obs)
    assert not torch.allclose(std.mean, before)

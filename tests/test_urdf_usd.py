"""URDF input: MuJoCo's compiler reads URDF, so convert_mjcf handles it; compared with Newton's add_urdf."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

newton = pytest.importorskip("newton")

from dexrep_warp.assets.robot_usd import convert_mjcf  # noqa: E402

URDF = Path(__file__).parent / "data" / "two_link.urdf"


def _leaf(label: str) -> str:
    return label.rsplit("/", 1)[-1]


def test_urdf_converts_like_add_urdf(tmp_path):
    from newton.usd import SchemaResolverMjc, SchemaResolverNewton

    report = convert_mjcf(URDF, tmp_path / "two_link.usdc")
    assert report.joints == 2 and report.colliders == 3
    assert any("velocity limits" in w for w in report.warnings), "URDF velocity limits are lost: say so"
    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    b.add_usd(str(tmp_path / "two_link.usdc"), schema_resolvers=[SchemaResolverMjc(), SchemaResolverNewton()])
    usd = b.finalize(device="cpu")
    b = newton.ModelBuilder()
    b.add_urdf(str(URDF), floating=False)
    urdf = b.finalize(device="cpu")

    def joints(model):
        lo, hi = model.joint_limit_lower.numpy(), model.joint_limit_upper.numpy()
        starts = model.joint_qd_start.numpy()
        return {
            _leaf(n): (lo[starts[j]], hi[starts[j]])
            for j, n in enumerate(model.joint_label)
            if starts[j + 1] > starts[j]
        }

    assert joints(usd).keys() == joints(urdf).keys() == {"shoulder", "slide"}
    for name, limits in joints(urdf).items():
        np.testing.assert_allclose(joints(usd)[name], limits, atol=1e-6, err_msg=name)
    masses = {_leaf(n): m for n, m in zip(usd.body_label, usd.body_mass.numpy())}
    for n, m in zip(urdf.body_label, urdf.body_mass.numpy()):
        if _leaf(n) in masses:  # MuJoCo fuses the fixed root link into the world; moving links must match
            assert masses[_leaf(n)] == pytest.approx(m, rel=1e-6), n
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = {"shoulder": rng.uniform(-1.2, 0.8), "slide": rng.uniform(0.0, 0.05)}
        poses = []
        for model in (usd, urdf):
            state = model.state()
            joint_q = state.joint_q.numpy()
            q_start = model.joint_q_start.numpy()
            for j, n in enumerate(model.joint_label):
                if _leaf(n) in q:
                    joint_q[q_start[j]] = q[_leaf(n)]
            state.joint_q.assign(joint_q)
            newton.eval_fk(model, state.joint_q, state.joint_qd, state)
            poses.append({_leaf(n): p for n, p in zip(model.body_label, state.body_q.numpy())})
        for link in ("arm", "tip"):
            np.testing.assert_allclose(poses[0][link][:3], poses[1][link][:3], atol=1e-5, err_msg=link)

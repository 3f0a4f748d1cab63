"""Task terms (quaternions, reorientation reward) against scipy / numpy re-computations."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from dexrep_warp import quat
from dexrep_warp.tasks import mdp


def test_quaternion_helpers_match_scipy(rng):
    a = Rotation.random(64, random_state=int(rng.integers(1 << 30)))
    b = Rotation.random(64, random_state=int(rng.integers(1 << 30)))
    qa, qb = (torch.tensor(r.as_quat(), dtype=torch.float64) for r in (a, b))
    np.testing.assert_allclose(quat.quat_mul(qa, qb).numpy(), (a * b).as_quat(canonical=False), atol=1e-12)
    v = rng.normal(size=(64, 3))
    np.testing.assert_allclose(quat.quat_rotate(qa, torch.tensor(v)).numpy(), a.apply(v), atol=1e-12)
    np.testing.assert_allclose(quat.rotation_distance(qa, qb).numpy(), (a * b.inv()).magnitude(), atol=1e-6)
    np.testing.assert_allclose(quat.rotation_distance(qa, qa).numpy(), 0.0, atol=1e-6)


def test_random_quat_is_unit_and_uniform(rng):
    g = torch.Generator().manual_seed(int(rng.integers(1 << 62)))
    q = quat.random_quat(20000, g, "cpu")
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-6)
    assert (q[:, 3] >= 0).all()
    # uniform SO(3): the rotation angle has density (1 - cos t) / pi, mean pi/2 + 2/pi
    angle = Rotation.from_quat(q.double().numpy()).magnitude()
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.02


def test_random_quat_xy_is_the_authors_x_then_y_rotation(rng):
    """IsaacGymEnvs' randomize_rotation: rot_x(a) * rot_y(b), a and b uniform in [-pi, pi]."""
    from scipy.stats import kstest

    g = torch.Generator().manual_seed(int(rng.integers(1 << 62)))
    q = quat.random_quat_xy(20000, g, "cpu").double()
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-6)
    assert (q[:, 3] >= 0).all()
    a, b = (2 * torch.atan2(q[:, k], q[:, 3]).numpy() for k in (0, 1))  # tan(a/2) = x / w, tan(b/2) = y / w
    expected = Rotation.from_euler("XY", np.stack([a, b], 1))  # intrinsic: about x, then about the new y
    np.testing.assert_allclose(Rotation.from_quat(q.numpy()).as_matrix(), expected.as_matrix(), atol=1e-5)
    for angle in (a, b):  # 1e-6: a correct sampler fails ~2 runs in 10^6 (1e-3 failed a CI run); a wrong one p ~ 0
        assert kstest(angle, "uniform", args=(-np.pi, 2 * np.pi)).pvalue > 1e-6
    # not uniform on SO(3): identity-near rotations are likelier than under the Haar measure
    near = Rotation.from_quat(q.numpy()).magnitude() < 0.5
    assert near.mean() > 2 * (0.5 - np.sin(0.5)) / np.pi  # uniform SO(3): P(angle < t) = (t - sin t) / pi (2.5x)


def test_reorient_reward_matches_numpy(rng):
    n = 256
    pos = rng.normal(size=(n, 3)) * 0.15
    goal_pos = rng.normal(size=(n, 3)) * 0.01
    q = Rotation.random(n, random_state=int(rng.integers(1 << 30)))
    goal = Rotation.random(n, random_state=int(rng.integers(1 << 30)))
    # a few exact successes, so the bonus branch is exercised
    goal_q = goal.as_quat()
    goal_q[:16] = q.as_quat()[:16]
    actions = rng.uniform(-1, 1, size=(n, 20))
    kw = dict(dist_scale=-10.0, rot_eps=0.1, action_penalty=-2e-4, success_tolerance=0.1, success_bonus=250.0,
              fall_distance=0.24, fall_penalty=-5.0)  # fmt: skip
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    out = mdp.reorient_reward(t(pos), t(q.as_quat()), t(goal_pos), t(goal_q), t(actions), **kw)

    d = np.linalg.norm(pos - goal_pos, axis=1)
    dq = (q * Rotation.from_quat(goal_q).inv()).as_quat()
    theta = 2 * np.arcsin(np.minimum(np.linalg.norm(dq[:, :3], axis=1), 1.0))
    expected = -10 * d + 1 / (np.abs(theta) + 0.1) - 2e-4 * (actions**2).sum(1)
    expected += 250 * (theta <= 0.1) - 5.0 * (d >= 0.24)
    np.testing.assert_allclose(out["reward"].numpy(), expected, atol=1e-6)
    np.testing.assert_array_equal(out["success"].numpy(), theta <= 0.1)
    np.testing.assert_array_equal(out["fell"].numpy(), d >= 0.24)
    assert out["success"][:16].all() and out["fell"].any() and not out["fell"].all()

"""Task terms shared by the hand tasks: quaternion helpers, goal sampling, the reorientation reward.

Quaternions are (x, y, z, w), as in Warp and Newton. Everything is batched torch on the env's device.
"""

from __future__ import annotations

import math

import torch

from dexrep_warp.localgeo import quat_rotate  # noqa: F401  (re-exported: the task terms' rotation)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        dim=-1,
    )


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    return torch.cat((-q[..., :3], q[..., 3:]), dim=-1)


def random_quat(n: int, generator: torch.Generator, device) -> torch.Tensor:
    """Uniform random rotations (Shoemake), w >= 0."""
    u = torch.rand((n, 3), generator=generator, device=device)
    r1, r2 = torch.sqrt(1.0 - u[:, 0]), torch.sqrt(u[:, 0])
    t1, t2 = 2.0 * math.pi * u[:, 1], 2.0 * math.pi * u[:, 2]
    q = torch.stack((r1 * torch.sin(t1), r1 * torch.cos(t1), r2 * torch.sin(t2), r2 * torch.cos(t2)), dim=-1)
    return q * torch.where(q[:, 3:] < 0, -1.0, 1.0)


def rotation_distance(q: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The rotation angle of q * goal^-1 in [0, pi] (the authors' 2 asin(|dq.xyz|))."""
    dq = quat_mul(q, quat_conjugate(goal))
    return 2.0 * torch.asin(torch.clamp(torch.linalg.norm(dq[..., :3], dim=-1), max=1.0))


def reorient_reward(
    object_pos: torch.Tensor,
    object_quat: torch.Tensor,
    spawn_pos: torch.Tensor,
    goal_quat: torch.Tensor,
    actions: torch.Tensor,
    *,
    dist_scale: float,
    rot_eps: float,
    action_penalty: float,
    success_tolerance: float,
    success_bonus: float,
    fall_distance: float,
    fall_penalty: float,
) -> dict[str, torch.Tensor]:
    """REFERENCE.md section 1: -10 d + 1/(|theta| + 0.1) - 2e-4 sum a^2 + 250 [theta <= 0.1] (+ fall penalty).

    d is the object's distance from its spawn position, theta its rotation distance to the goal. Returns the
    reward and its terms (for logging), theta, d, and the success and fall masks.
    """
    d = torch.linalg.norm(object_pos - spawn_pos, dim=-1)
    theta = rotation_distance(object_quat, goal_quat)
    success = theta <= success_tolerance
    fell = d >= fall_distance
    terms = {
        "distance": dist_scale * d,
        "rotation": 1.0 / (theta.abs() + rot_eps),
        "action": action_penalty * (actions * actions).sum(-1),
        "success_bonus": success_bonus * success.float(),
        "fall_penalty": fall_penalty * fell.float(),
    }
    reward = sum(terms.values())
    return {"reward": reward, "terms": terms, "theta": theta, "distance": d, "success": success, "fell": fell}

"""Batched torch quaternion helpers. Quaternions are (x, y, z, w), as in Warp and Newton."""

from __future__ import annotations

import math

import torch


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


def random_quat_xy(n: int, generator: torch.Generator, device) -> torch.Tensor:
    """The authors' random rotations (IsaacGymEnvs' ``randomize_rotation``): a rotation about x times one about y,
    each angle uniform in [-pi, pi]. Not uniform on SO(3); w >= 0."""
    half = (torch.rand((n, 2), generator=generator, device=device) - 0.5) * math.pi  # half-angles in [-pi/2, pi/2]
    s, c = torch.sin(half), torch.cos(half)
    zero = torch.zeros_like(s[:, 0])
    qx = torch.stack((s[:, 0], zero, zero, c[:, 0]), dim=-1)
    qy = torch.stack((zero, s[:, 1], zero, c[:, 1]), dim=-1)
    return quat_mul(qx, qy)


def rotation_distance(q: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The rotation angle of q * goal^-1 in [0, pi] (the authors' 2 asin(|dq.xyz|))."""
    dq = quat_mul(q, quat_conjugate(goal))
    return 2.0 * torch.asin(torch.clamp(torch.linalg.norm(dq[..., :3], dim=-1), max=1.0))


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate v (..., 3) by xyzw quaternions q (..., 4), broadcasting."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)

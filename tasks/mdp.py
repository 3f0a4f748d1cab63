"""Task terms shared by the hand tasks (rotation samplers, the reorientation reward). Batched torch on the env's
device."""

from __future__ import annotations

import torch

from dexrep_warp import quat
from dexrep_warp.quat import rotation_distance

# spawn and goal rotations: "authors" (their code's, from IsaacGymEnvs: a rotation about x times one about y, each angle
# uniform in [-pi, pi]; not uniform on SO(3)) or "uniform" on SO(3) (the paper's text: "random rotation")
ROTATION_SAMPLERS = {"uniform": quat.random_quat, "authors": quat.random_quat_xy}


def reorient_reward(
    object_pos: torch.Tensor,
    object_quat: torch.Tensor,
    goal_pos: torch.Tensor,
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
    """docs/paper_fidelity.md: -10 d + 1/(|theta| + 0.1) - 2e-4 sum a^2 + 250 [theta <= 0.1] (+ fall penalty).

    d is the object's distance from the goal position, theta its rotation distance to the goal. Returns the
    reward and its terms (for logging), theta, d, and the success and fall masks.
    """
    d = torch.linalg.norm(object_pos - goal_pos, dim=-1)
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

"""Task terms of the hand tasks (the reorientation and grasp rewards): batched torch on the env's device, pure functions
of the simulated quantities, so that they are tested without the simulator."""

from __future__ import annotations

import torch

from dexrep_warp.quat import rotation_distance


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


GRASP_REWARDS = ("paper", "dapg")


def grasp_penetration(depth: torch.Tensor, *, scale: float, unit: float, floor: float) -> torch.Tensor:
    """The paper's penetration term max(scale (1 - e^(-(d_table + d_obj))), floor) for signed depths d (negative
    inside): here from the (E,) penetration depth ``depth`` = -(d_table + d_obj) >= 0 in metres, counted in ``unit``
    per metre (1000: millimetres, see docs/grasp.md). 0 without penetration, down to ``floor``."""
    x = torch.clamp(depth * unit, max=50.0)  # e^50 is far past the floor; keeps the float32 exp finite
    return torch.clamp(scale * (1.0 - torch.exp(x)), min=floor)


def grasp_reward(
    *,
    kind: str,
    tip_distance: torch.Tensor,
    palm_pos: torch.Tensor,
    object_pos: torch.Tensor,
    target_pos: torch.Tensor,
    lift: torch.Tensor,
    penetration: torch.Tensor,
    approach_scale: float,
    lift_height: float,
    lift_bonus: float,
    penetration_scale: float,
    penetration_unit: float,
    penetration_floor: float,
    penetration_gate: float,
    near_radius: float,
    near_bonus: float,
    close_radius: float,
    close_bonus: float,
    target_scale: float,
) -> dict[str, torch.Tensor]:
    """The grasp reward (docs/grasp.md); every input is per env.

    tip_distance (E, F): each fingertip's distance to the object surface (m); palm_pos, object_pos, target_pos (E, 3);
    lift (E,): the object's rise above its start (m); penetration (E,): the hand's penetration depth into the table
    plus that into the object (m, >= 0).

    ``paper``: approach_scale (1 / (10 sum(tip_distance) + 0.25) - 1) + lift_bonus [lift > lift_height]
    + the penetration term + near_bonus within near_radius of the target, close_bonus instead within close_radius
    (both only while the penetration term is above penetration_gate).
    ``dapg`` (DAPG's relocate, with its sign: nearer is better): -approach_scale |palm - object|, and once lifted
    lift_bonus - target_scale (|palm - target| + |object - target|); near_bonus within near_radius, close_bonus more
    within close_radius. Returns the reward, its terms and the object-to-target distance.
    """
    if kind not in GRASP_REWARDS:
        raise ValueError(f"grasp_reward: kind={kind!r}; use one of {GRASP_REWARDS}")
    to_target = torch.linalg.norm(object_pos - target_pos, dim=-1)
    near, close = to_target < near_radius, to_target < close_radius
    lifted = lift > lift_height
    zero = torch.zeros_like(to_target)
    if kind == "paper":
        pen = grasp_penetration(penetration, scale=penetration_scale, unit=penetration_unit, floor=penetration_floor)
        ok = pen > penetration_gate
        terms = {
            "approach": approach_scale * (1.0 / (10.0 * tip_distance.sum(-1) + 0.25) - 1.0),
            "lift": lift_bonus * lifted.float(),
            "penetration": pen,
            "target": torch.where(close, close_bonus, torch.where(near, near_bonus, zero)) * ok.float(),
        }
    else:
        palm_to_target = torch.linalg.norm(palm_pos - target_pos, dim=-1)
        carry = lift_bonus - target_scale * (palm_to_target + to_target)
        terms = {
            "approach": -approach_scale * torch.linalg.norm(palm_pos - object_pos, dim=-1),
            "lift": torch.where(lifted, carry, zero),
            "target": near_bonus * near.float() + close_bonus * close.float(),
        }
    return {"reward": sum(terms.values()), "terms": terms, "to_target": to_target}

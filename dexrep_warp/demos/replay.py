"""Deliverable 3 of issue 56, not built yet: it needs the grasp env.

The boundary is ``replay_demo``: a demo file (``load_demo``) in, observation/action pairs out. What is here does not
need the env: the actions that drive the Adroit's 30 position actuators to a demo's joints (``demo_actions``).
"""

from __future__ import annotations

import numpy as np

from dexrep_warp.demos.retarget import JOINTS, adroit_xml


def actuator_ranges() -> tuple[np.ndarray, np.ndarray]:
    """The control ranges of adroit_relocate.xml's 30 position actuators, in the demos' joint order."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    lo, hi = np.zeros(len(JOINTS)), np.zeros(len(JOINTS))
    for a in range(m.nu):
        joint = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[a, 0])
        i = JOINTS.index(joint)
        lo[i], hi[i] = m.actuator_ctrlrange[a]
    return lo, hi


def demo_actions(q: np.ndarray) -> np.ndarray:
    """(T, 30) demo joints -> (T, 30) actions in [-1, 1]: the position targets scaled as the hand envs scale them
    (-1 -> the actuator's lower control limit, +1 -> its upper one)."""
    lo, hi = actuator_ranges()
    return np.clip(2.0 * (np.asarray(q) - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def replay_demo(demo: dict, env, *, success_height: float = 0.05) -> dict:
    """Replay ``demo`` (a ``load_demo`` dict) in the grasp env and keep it only if the object is lifted.

    To be built with the grasp env: reset an env to the demo's first frame (``q[0]``, the object at
    ``object_pose[0]``: both in adroit_relocate.xml's world, which the env has to share), step it with
    ``demo_actions(q)`` resampled from the demo's 50 Hz to the env's control rate, and return ``{"success": bool,
    "observations": (T', obs), "actions": (T', 30)}``: success when the object ends ``success_height`` above its
    start and in the hand. The filter (which demos to keep) and the observation/action pairs for the policy's
    pre-training come from here."""
    raise NotImplementedError("replaying demos needs the grasp env (issue 56, deliverable 3), which does not exist yet")

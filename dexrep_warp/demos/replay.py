"""The actions that drive the Adroit's 30 position actuators to a demo's joints, scaled as the hand envs scale them.

Replaying a demo in the grasp env (reset to the demo's first frame, step with these actions resampled from 50 Hz to
the env's control rate, keep it if the object ends lifted and held) comes with that env.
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

"""Adroit: the Shadow hand on a 6-DoF arm (gymnasium-robotics' adroit_relocate.xml; DAPG's grasping hand)."""

from dexrep_warp.config import DexRepConfig, HandSpec, Keypoint
from dexrep_warp.hands import HandCfg
from dexrep_warp.hands.shadow import DEXREP as SHADOW_DEXREP
from dexrep_warp.hands.shadow import FINGERS

# The paper's Adroit inputs (105 / 1088 / 1408) imply 22 keypoints: 1088 = 4 * 22 + 1000 and 1408 = 64 * 22. Which 22
# is not published. These are the Shadow hand's 20 (the same finger links) plus the palm origin, which carries the
# approach to the object, and lfproximal, which gives the little finger as many links as the other fingers.
DEXREP = HandSpec(
    name="adroit",
    keypoints=SHADOW_DEXREP.keypoints + (Keypoint("palm"), Keypoint("lfproximal")),
    anchor=SHADOW_DEXREP.anchor,
    config=DexRepConfig.paper("grasp"),
)

HAND = HandCfg(
    name="adroit",
    asset="adroit_hand",
    palm="palm",
    palm_normal=(0.0, -1.0, 0.0),  # the Shadow hand's frames
    wrist_joints=("ART", "ARR", "WRJ"),  # the arm's slides and hinges stand in for the wrist pose
    fingertips=tuple(f"{f}distal" for f in FINGERS),
    drive=None,  # the model's actuators (arm position servos, wrist kp 10, fingers kp 1); not yet tuned for Newton
    gravity_compensation=False,
    dexrep=DEXREP,
    num_actions=30,
    notes="6 arm DOFs + 24 hand joints, 30 position actuators; the asset also holds the relocate task's table and ball",
)

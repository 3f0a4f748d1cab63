"""Adroit: the Shadow hand on a 6-DoF arm (gymnasium-robotics' adroit_relocate.xml; DAPG's grasping hand)."""

from dexrep_warp.config import DexRepConfig, HandSpec, Keypoint
from dexrep_warp.hands import ArmDriveCfg, HandCfg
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
    drive=None,  # the model's hand actuators (wrist kp 10, fingers kp 1)
    gravity_compensation=False,
    dexrep=DEXREP,
    num_actions=30,
    notes="6 arm DOFs + 24 hand joints, 30 position actuators; the asset's relocate table, ball and tracker are not "
    "loaded",
    # the relocate task's table, ball (with its six joints), mocap tracker and target site: the grasp task brings its
    # own table and objects
    ignore_prims=(
        r".*/(table|vive_tracker|Object)(/.*)?$",
        r".*/joints/(table_fixed|vive_tracker_fixed|OBJ[TR][xyz])$",
        r".*/world/target$",
    ),
    # stiffer than DAPG's gain 500 (with its -200 bias, not a servo): kp 2000, kd 200 damp the ~5 kg arm's slides
    # critically (a 0.1 m step settles in 0.3 s; docs/grasp.md)
    arm_drive=ArmDriveCfg(joints=("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz"), stiffness=2000.0, damping=200.0),
)

"""The OpenAI Shadow hand (gymnasium-robotics' MJCF, the model IsaacGymEnvs, Bi-DexHands and the authors use)."""

from dexrep_warp.config import DexRepConfig, HandSpec, Keypoint
from dexrep_warp.hands import DriveCfg, HandCfg

FINGERS = ("ff", "mf", "rf", "lf", "th")

# The authors' 20 keypoints: 5 fingertips (distal origin + 2 cm along the link's +z), then 15 link origins.
_TIPS = tuple(Keypoint(f"{f}distal", (0.0, 0.0, 0.02)) for f in FINGERS)
_ORIGINS = tuple(Keypoint(f"{f}distal") for f in FINGERS) + tuple(Keypoint(f"{f}middle") for f in FINGERS)
_BASES = tuple(Keypoint(n) for n in ("ffproximal", "mfproximal", "rfproximal", "lfmetacarpal", "thproximal"))

DEXREP = HandSpec(
    name="shadow",
    keypoints=_TIPS + _ORIGINS + _BASES,
    # The authors offset the anchor by (0, 0.045, 0) in mfproximal's frame. In this model's link frames +y is the back
    # of the hand: an object resting on the palm sits at y = -0.043 .. -0.071 of mfproximal (measured in the
    # reorientation env), and +0.045 put the grid under the hand (empty in every env). So: the palm side.
    anchor=Keypoint("mfproximal", (0.0, -0.045, 0.0)),
    config=DexRepConfig.paper("reorient"),
)

HAND = HandCfg(
    name="shadow",
    asset="shadow_hand",
    palm="palm",
    palm_normal=(0.0, -1.0, 0.0),  # +y is the back of the hand in its link frames
    wrist_joints=("WRJ",),
    fingertips=tuple(f"{f}distal" for f in FINGERS),
    # Isaac Lab's Newton Shadow-hand settings: wrist 5 / 0.5, fingers 1 / 0.1, armature 2e-3, friction 1e-2
    drive=DriveCfg(
        wrist_stiffness=5.0, wrist_damping=0.5, finger_stiffness=1.0, finger_damping=0.1, armature=2e-3, friction=1e-2
    ),
    gravity_compensation=True,  # the authors', IsaacGymEnvs' and Isaac Lab's hands do not feel gravity
    dexrep=DEXREP,
    num_actions=20,
    notes="24 joints, 20 position actuators (the distal joints are coupled by fixed tendons)",
)

"""Human demonstrations for the grasp task: MyoDM's GRAB clips on the MyoHand, retargeted to the Adroit hand.

    demo = load_human_demo("mug_lift")             # myodm.py: MyoHand keypoints in the object frame, grasp + lift
    result = AdroitRetargeter().retarget(demo)     # retarget.py: (T, 30) Adroit joints, per-frame errors
    save_demo("mug.npz", demo, result)             # io.py; load_demo() checks a file

``python train/make_demos.py`` does it for every grasp train object (docs/demos.md); ``replay.replay_demos`` plays
them in the grasp env, keeps those that lift their object and records observation/action pairs (``--replay``).
"""

from dexrep_warp.demos.io import load_demo, save_demo
from dexrep_warp.demos.myodm import KEYPOINT_NAMES, HumanDemo, load_human_demo
from dexrep_warp.demos.retarget import AdroitRetargeter, Retargeted
from dexrep_warp.demos.split import check_train_object

__all__ = [
    "KEYPOINT_NAMES",
    "AdroitRetargeter",
    "HumanDemo",
    "Retargeted",
    "check_train_object",
    "load_demo",
    "load_human_demo",
    "save_demo",
]

"""Human demonstrations for the grasp task: MyoDM's GRAB clips on the MyoHand (myodm.py), for the train objects only."""

from dexrep_warp.demos.myodm import KEYPOINT_NAMES, HumanDemo, load_human_demo
from dexrep_warp.demos.split import check_train_object

__all__ = ["KEYPOINT_NAMES", "HumanDemo", "check_train_object", "load_human_demo"]

"""Human demonstrations for the grasp task: MyoDM's GRAB clips on the MyoHand (myodm.py), retargeted to the Adroit
hand (retarget.py), for the train objects only."""

from dexrep_warp.demos.myodm import KEYPOINT_NAMES, HumanDemo, load_human_demo
from dexrep_warp.demos.retarget import AdroitRetargeter, Retargeted
from dexrep_warp.demos.split import check_train_object

__all__ = ["KEYPOINT_NAMES", "AdroitRetargeter", "HumanDemo", "Retargeted", "check_train_object", "load_human_demo"]

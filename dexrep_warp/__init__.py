"""dexrep-warp: DexRep hand-object features on the GPU with NVIDIA Warp, for Newton dexterous-hand envs."""

from dexrep_warp.camera import CameraDexRep, CameraSpec, DepthCameras, look_at
from dexrep_warp.clouds import ObjectClouds, WorldClouds, sample_surface
from dexrep_warp.config import DexRepConfig, HandSpec, Keypoint
from dexrep_warp.features import DexRepExtractor, resolve_links
from dexrep_warp.hands import HandCfg, get_hand
from dexrep_warp.hands.shadow import DEXREP as SHADOW_HAND

__version__ = "0.2.0"

__all__ = [
    "SHADOW_HAND",
    "CameraDexRep",
    "CameraSpec",
    "DepthCameras",
    "DexRepConfig",
    "DexRepExtractor",
    "HandCfg",
    "HandSpec",
    "Keypoint",
    "ObjectClouds",
    "WorldClouds",
    "get_hand",
    "look_at",
    "resolve_links",
    "sample_surface",
]

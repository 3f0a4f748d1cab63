"""dexrep-warp: DexRep hand-object features on the GPU with NVIDIA Warp, for Newton dexterous-hand envs."""

from dexrep_warp.clouds import ObjectClouds, WorldClouds, sample_surface
from dexrep_warp.config import HAND_SPECS, SHADOW_HAND, DexRepConfig, HandSpec, Keypoint, get_hand_spec
from dexrep_warp.features import DexRepExtractor, resolve_links

__version__ = "0.1.0"

__all__ = [
    "HAND_SPECS",
    "SHADOW_HAND",
    "DexRepConfig",
    "DexRepExtractor",
    "HandSpec",
    "Keypoint",
    "ObjectClouds",
    "WorldClouds",
    "get_hand_spec",
    "resolve_links",
    "sample_surface",
]

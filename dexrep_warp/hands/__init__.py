"""One record per hand: where its model is, how it is driven, and where its DexRep keypoints are.

    hand = get_hand("shadow")                                      # HandCfg
    spec = hand.dexrep.with_config(DexRepConfig.paper("grasp"))    # its keypoints, a task's sigma_max and l_v
    DexRepExtractor(spec, body_names, clouds, num_envs)

A new hand is one new file in this folder that defines ``HAND = HandCfg(...)``, plus its name in ``_MODULES``.
Body and joint names are matched as ``features.resolve_links`` does (the last component of a label, or a last
component ending in ``_`` + the name: "palm" finds "robot0_palm"), so a prefixed copy of the hand resolves too.
"""

from __future__ import annotations

import dataclasses
import importlib

from dexrep_warp.config import HandSpec


@dataclasses.dataclass(frozen=True)
class DriveCfg:
    """PD gains of the hand's position actuators (stiffness N m/rad, damping N m s/rad), armature and joint friction.

    An actuated DOF's passive damping moves into its actuator's kd (as Isaac Lab sets its Newton hands); DOFs without
    an actuator (the Shadow hand's coupled distal joints) keep the model's passive damping."""

    wrist_stiffness: float
    wrist_damping: float
    finger_stiffness: float
    finger_damping: float
    armature: float
    friction: float


@dataclasses.dataclass(frozen=True)
class ArmDriveCfg:
    """Position servos for arm joints whose model actuators are not joint-target servos.

    The Adroit's arm (adroit_relocate.xml) has MJCF ``general`` actuators, force = 500 u - 200 q: they read MuJoCo's
    control directly, not Newton's joint targets, and their rest is 2.5 x the control, so a target in joint units is
    not where the joint goes. The scene replaces them with servos of these gains that keep the actuators' control
    ranges (the joints' passive damping moves into kd, as ``DriveCfg`` does).

    joints: the arm joints in the order Newton merged them into the asset's root D6 joint (linear DOFs first).
    """

    joints: tuple[str, ...]
    stiffness: float  # N/m for slides, N m/rad for hinges
    damping: float  # N s/m, N m s/rad


@dataclasses.dataclass(frozen=True)
class HandCfg:
    """A hand model and what the tasks need to know of it.

    name: registry name ("shadow").
    asset: its robot in ``assets_usd/manifest.json``.
    palm: the palm body; spawns and goals are placed relative to its origin.
    palm_normal: the direction the palm's face looks in, in the palm body's frame (unit).
    wrist_joints: joint-name fragments of the joints driven with the wrist gains (the rest get the finger gains).
    fingertips: bodies whose pose, velocity and force go into the proprioceptive observation.
    drive: default PD gains (a task's scene may override them); None keeps the model's actuators as authored.
    gravity_compensation: default for MuJoCo's body_gravcomp on the hand's bodies.
    dexrep: DexRep keypoints and occupancy anchor; its ``config`` is a default that each task replaces.
    num_actions: the actuators, in the model's (MuJoCo's) order: one absolute position target each, scaled from
        [-1, 1] to the actuator's control range. Checked when a scene is built.
    notes: what the model is (docs/paper_fidelity.md says how the keypoints and gains were chosen).
    ignore_prims: regular expressions of the asset's prim paths that are not the hand (another task's table or
        object in the same file); a scene does not load them.
    arm_drive: servos that replace the model's arm actuators (``ArmDriveCfg``); None: the model has none.
    """

    name: str
    asset: str
    palm: str
    palm_normal: tuple[float, float, float]
    wrist_joints: tuple[str, ...]
    fingertips: tuple[str, ...]
    drive: DriveCfg | None
    gravity_compensation: bool
    dexrep: HandSpec
    num_actions: int
    notes: str = ""
    ignore_prims: tuple[str, ...] = ()
    arm_drive: ArmDriveCfg | None = None


_MODULES = {"shadow": "shadow", "adroit": "adroit", "allegro": "allegro"}


def hand_names() -> list[str]:
    return sorted(_MODULES)


def get_hand(name: str) -> HandCfg:
    if name not in _MODULES:
        raise ValueError(f"unknown hand {name!r}; known hands: {hand_names()} (add dexrep_warp/hands/<name>.py)")
    return importlib.import_module(f"dexrep_warp.hands.{_MODULES[name]}").HAND

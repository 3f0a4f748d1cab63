"""One grasp train object -> its demo: every MyoDM clip of it cropped, placed for the Adroit's arm, the best one
retargeted (``make_object_demo``); ``train/make_demos.py`` runs it per object and writes the files."""

from __future__ import annotations

import numpy as np

from dexrep_warp.demos.myodm import HumanDemo, MyoHandKinematics, clip_names, clip_object, load_human_demo
from dexrep_warp.demos.retarget import AdroitRetargeter, Retargeted
from dexrep_warp.demos.split import NO_CLIP, check_train_object


def make_object_demo(
    name: str,
    *,
    clip: str | None = None,
    lift_height: float = 0.05,
    approach_distance: float = 0.10,
    max_frames: int | None = None,
    retargeter: AdroitRetargeter | None = None,
    kinematics: MyoHandKinematics | None = None,
) -> tuple[HumanDemo, Retargeted, dict]:
    """The object's clips (or ``clip``) that hold a grasp and lift are each placed where the Adroit's arm follows
    them best (``AdroitRetargeter.choose_placement``); the one with the lowest placement cost is retargeted.
    Returns it, its retargeting and what was tried (``candidates``: clip -> cost; ``skipped``: clip -> why)."""
    check_train_object(name)
    if name in NO_CLIP:
        raise ValueError(NO_CLIP[name])
    if clip is not None and clip_object(clip) != name:
        raise ValueError(f"clip {clip!r} is not a clip of {name!r}")
    clips = [clip] if clip is not None else clip_names(name)
    if not clips:
        raise ValueError(f"MyoDM ships no clip of {name!r}")
    retargeter = retargeter or AdroitRetargeter()
    kinematics = kinematics or MyoHandKinematics()
    candidates, skipped = [], {}
    for c in clips:
        try:
            demo = load_human_demo(
                c,
                lift_height=lift_height,
                approach_distance=approach_distance,
                max_frames=max_frames,
                kinematics=kinematics,
            )
        except ValueError as exc:
            if clip is not None:
                raise
            skipped[c] = str(exc)
            continue
        placed, tried = retargeter.choose_placement(demo)
        candidates.append((min(tried)[0], c, placed))
    if not candidates:
        raise ValueError(f"no clip of {name!r} holds a grasp and lift: " + "; ".join(skipped.values()))
    cost, _, best = min(candidates, key=lambda c: c[0])
    result = retargeter.retarget(best)
    info = {"candidates": {c: float(v) for v, c, _ in candidates}, "skipped": skipped, "placement_cost": float(cost)}
    return best, result, info


def summary(demo: HumanDemo, result: Retargeted) -> dict:
    """Per-demo statistics of the per-frame errors (mm), as make_demos.py prints and docs/demos.md reports."""
    step = np.abs(np.diff(result.q, axis=0))
    return {
        "object": demo.object,
        "clip": demo.clip,
        "frames": len(demo.frames),
        "held_frames": int(demo.held.sum()),
        "keypoint_error_mm_median": float(1e3 * np.median(result.keypoint_error)),
        "wrist_vector_error_mm_median": float(1e3 * np.median(result.vector_error[:, 0])),
        "finger_vector_error_mm_median": float(1e3 * np.median(result.vector_error[:, 1])),
        "object_vector_error_mm_median": float(1e3 * np.median(result.vector_error[:, 2])),
        "penetration_mm_max": float(1e3 * result.penetration.max()),
        "human_penetration_mm_max": float(1e3 * np.maximum(0.0, -demo.tip_distance).max()),
        "max_joint_step": float(step.max()) if len(step) else 0.0,
        "arm_at_bounds_frames": int((result.at_bounds > 0).sum()),
        "placement": placement(demo),
    }


def placement(demo: HumanDemo) -> dict | None:
    """The scene's placement in the Adroit world (HumanDemo.placed) as yaw in degrees and the object's start (m)."""
    if demo.placement is None:
        return None
    yaw, x, y = demo.placement
    return {"yaw_deg": float(np.rad2deg(yaw)), "x": float(x), "y": float(y)}

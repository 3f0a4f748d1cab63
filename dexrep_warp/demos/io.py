"""One demo per object: a compressed .npz with plain arrays and strings (no pickles), checked when read."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dexrep_warp.demos.myodm import ATTRIBUTION, FINGERS, FPS, KEYPOINT_NAMES, LICENCE, HumanDemo
from dexrep_warp.demos.pipeline import placement
from dexrep_warp.demos.retarget import JOINTS, VECTOR_GROUPS, Retargeted

FORMAT = 1
FRAME = (
    "q: adroit_relocate.xml's 30 joints (joint_names; m for ARTx/y/z, rad otherwise) in that model's world; "
    "object_pose: the object frame's pose in that world per frame, position (m) and quaternion (w, x, y, z); the "
    "object frame is assets_usd/objects/grab/<object>.usdc's (the GRAB mesh's bounding-box centre); keypoints are in "
    "the object frame; 50 Hz, frame 0 is the first frame at which the human hand is within approach_distance of the "
    "object (or the first of the last max_frames), the last the first at which the object is lift_height above its "
    "rest height"
)
# name -> (shape with T for the frames, dtype kind)
ARRAYS = {
    "q": (("T", 30), "f"),
    "object_pose": (("T", 7), "f"),
    "time": (("T",), "f"),
    "clip_frames": (("T",), "i"),
    "human_keypoints": (("T", 21, 3), "f"),
    "robot_keypoints": (("T", 21, 3), "f"),
    "keypoint_error_mm": (("T",), "f"),
    "vector_error_mm": (("T", 3), "f"),
    "penetration_mm": (("T", 5), "f"),
    "robot_tip_distance_mm": (("T", 5), "f"),
    "human_tip_distance_mm": (("T", 5), "f"),
    "held": (("T",), "b"),
    "at_bounds": (("T",), "i"),
    "joint_lower": ((30,), "f"),
    "joint_upper": ((30,), "f"),
}
STRINGS = {
    "joint_names": (30,),
    "keypoint_names": (21,),
    "fingertips": (5,),
    "vector_groups": (3,),
}
SCALARS = ("object", "clip", "licence", "attribution", "frame", "settings", "format", "fps")


def save_demo(path: str | os.PathLike, demo: HumanDemo, result: Retargeted, info: dict | None = None) -> Path:
    """Write one demo (to a temporary file, then renamed: a killed run leaves no truncated file). ``info``
    (e.g. ``make_object_demo``'s) goes into ``settings`` with the retargeter's and the crop's parameters."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"demo path {path}: must end in .npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    settings = dict(
        result.settings,
        lift_height=demo.lift_height,
        approach_distance=demo.approach_distance,
        rest_height=demo.rest_height,
        table_shift=demo.table_shift,
        approach_frame=demo.approach,
        lift_frame=demo.lift,
        placement=placement(demo),
        **demo.notes,
        **(info or {}),
    )
    arrays = {
        "q": result.q,
        "object_pose": demo.object_pose,
        "time": demo.time,
        "clip_frames": demo.frames,
        "human_keypoints": demo.keypoints,
        "robot_keypoints": result.keypoints,
        "keypoint_error_mm": 1e3 * result.keypoint_error,
        "vector_error_mm": 1e3 * result.vector_error,
        "penetration_mm": 1e3 * result.penetration,
        "robot_tip_distance_mm": 1e3 * result.tip_distance,
        "human_tip_distance_mm": 1e3 * demo.tip_distance,
        "held": demo.held,
        "at_bounds": result.at_bounds,
        "joint_lower": result.lower,
        "joint_upper": result.upper,
    }
    strings = {
        "joint_names": np.array(JOINTS),
        "keypoint_names": np.array(KEYPOINT_NAMES),
        "fingertips": np.array(FINGERS),
        "vector_groups": np.array(VECTOR_GROUPS),
        "object": np.array(demo.object),
        "clip": np.array(f"MyoHand_{demo.clip}.npz"),
        "licence": np.array(LICENCE),
        "attribution": np.array(ATTRIBUTION),
        "frame": np.array(FRAME),
        "settings": np.array(json.dumps(settings, sort_keys=True, default=float)),
        "format": np.array(FORMAT),
        "fps": np.array(FPS),
    }
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays, **strings)
    os.replace(tmp, path)
    return path


def load_demo(path: str | os.PathLike) -> dict:
    """A demo file -> dict of arrays (strings as str, ``settings`` as a dict), shapes and metadata checked."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"demo file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a demo file ({exc})".splitlines()[0]) from None
    missing = [k for k in (*ARRAYS, *STRINGS, *SCALARS) if k not in out]
    if missing:
        raise ValueError(f"{path}: not a demo file (missing {', '.join(missing)})")
    if int(out["format"]) != FORMAT:
        raise ValueError(f"{path}: demo format {int(out['format'])}, this code reads {FORMAT}")
    T = len(out["q"])
    for name, (shape, kind) in ARRAYS.items():
        want = tuple(T if s == "T" else s for s in shape)
        if out[name].shape != want or out[name].dtype.kind != kind:
            raise ValueError(f"{path}: {name} is {out[name].dtype}{out[name].shape}, expected {kind}{want}")
    for name, shape in STRINGS.items():
        if out[name].shape != shape or out[name].dtype.kind != "U":
            raise ValueError(f"{path}: {name} should be {shape} strings")
    for name in ("object", "clip", "licence", "attribution", "frame"):
        out[name] = str(out[name])
    out["settings"] = json.loads(str(out["settings"]))
    out["format"], out["fps"] = int(out["format"]), float(out["fps"])
    return out

"""MyoDM's GRAB motions on the MyoHand: clips -> human keypoints and object poses, cropped to the grasp and lift.

The clips are ``myosuite/envs/myo/myodm/data/MyoHand_<object>_<task>.npz`` in envpool-assets-mujoco-large 0.4.0
(Apache-2.0): GRAB's human motions (Taheri et al. 2020) fitted to the MyoHand by MyoDex / MyoDM (Caggiano, Dasari,
Kumar 2023), at 50 Hz. Per frame a clip holds

- ``robot`` (T, 29): the qpos of the first 29 joints of myosuite's ``myohand_tabletop.xml`` world: the mount's six
  DOFs ARTx, ARTy, ARTz (slides), ARRx, ARRy, ARRz (hinges) at (0.1, -0.55, 0.32), which carries the MyoHand root
  (``myohand_body.xml`` at (-0.175, 0.1, -1.4) in the mount, turned pi about z), then the hand's 23 joints
  (pro_sup ... md5_flexion);
- ``object`` (T, 7): the object's slide and hinge joints as a position and a (w, x, y, z) quaternion. The object
  body sits at ``OBJECT_BODY_POS`` (0, 0, 0.035) in ``myohand_object.xml``, so its mesh frame is at
  ``OBJECT_BODY_POS + object[:3]`` with rotation ``object[3:]`` in that world (the hinge chain x, y, z takes the
  quaternion's intrinsic xyz angles, as MyoDM's ``quat2euler``). Checked on the clips: at the first frame every
  resting object's lowest vertex is within 5 mm of the table top (z = 0) in 86 of the 94 clips; without the offset
  it would be 3.4 cm inside the table, and the fingertips are farther from the surface while the hand holds it.

The clip world is the world of gymnasium-robotics' ``adroit_relocate.xml`` as well: same author, table top at
z = 0, the object body at (0, 0, 0.035), the hand coming in from -y. So object poses and human keypoints go into
the Adroit world unchanged (``retarget.py``).

Everything a demo stores is in the object frame of ``assets_usd/objects/grab/<name>.usdc``: the STL frame moved
to its bounding-box centre (``dexrep_warp.assets.objects``), at most 0.05 mm from the STL's own origin.
"""

from __future__ import annotations

import dataclasses
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from dexrep_warp.assets.sources import PINS, grab_objects, package_dir

MYOSUITE = "mujoco/myosuite/assets/myosuite"
CLIP_DIR = "envs/myo/myodm/data"
HAND_XML = "envs/myo/assets/hand/myohand_tabletop.xml"
OBJECT_XML = "envs/myo/assets/hand/myohand_object.xml"
FPS = 50.0  # the clips' frame rate (their "time" column steps 0.02 s)
N_ROBOT = 29
TABLE_TOP = 0.0  # z of the table top in the clip (and the Adroit) world

LICENCE = (
    "Apache-2.0: MyoDM reference motions (myosuite, envs/myo/myodm/data) as shipped in envpool-assets-mujoco-large "
    "0.4.0; the motions are derived from the GRAB dataset: check GRAB's own terms (grab.is.tue.mpg.de) before "
    "redistributing"
)
ATTRIBUTION = (
    "Human grasps from GRAB (O. Taheri, N. Ghorbani, M. J. Black, D. Tzionas: GRAB, a dataset of whole-body human "
    "grasping of objects, ECCV 2020), fitted to the MyoHand model by MyoDex / MyoDM (V. Caggiano, S. Dasari, V. Kumar: "
    "MyoDex, a generalizable prior for dexterous manipulation, ICML 2023; myosuite, Apache-2.0), retargeted to the "
    "Adroit hand (gymnasium-robotics adroit_relocate.xml, Apache-2.0) by dexrep-warp's train/make_demos.py"
)

FINGERS = ("ff", "mf", "rf", "lf", "th")
# MyoHand keypoints, (name, body or site): the wrist, then per finger (ff, mf, rf, lf, th) its base (MCP; thumb CMC),
# middle (PIP; thumb MCP) and distal (DIP; thumb IP) joints (the bodies' origins are at their joints) and the tip site.
_MYO_FINGER = {
    "ff": ("proxph2", "midph2", "distph2", "IFtip"),
    "mf": ("proxph3", "midph3", "distph3", "MFtip"),
    "rf": ("proxph4", "midph4", "distph4", "RFtip"),
    "lf": ("proxph5", "midph5", "distph5", "LFtip"),
    "th": ("firstmc", "proximal_thumb", "distal_thumb", "THtip"),
}
LINKS = ("base", "middle", "distal", "tip")
KEYPOINT_NAMES = ("wrist",) + tuple(f"{f}_{link}" for f in FINGERS for link in LINKS)
MYO_KEYPOINTS = (("wrist", "lunate"),) + tuple(
    (f"{f}_{link}", _MYO_FINGER[f][i]) for f in FINGERS for i, link in enumerate(LINKS)
)
TIP_INDEX = tuple(KEYPOINT_NAMES.index(f"{f}_tip") for f in FINGERS)
WRIST_INDEX = 0


def keypoint_index(name: str) -> int:
    return KEYPOINT_NAMES.index(name)


def myosuite_dir() -> Path:
    return package_dir("envpool_assets_mujoco_large") / MYOSUITE


def clip_object(clip: str) -> str:
    return clip.split("_", 1)[0]


def clip_names(obj: str | None = None) -> list[str]:
    """The clips shipped ("mug_lift", ...), all or one object's, sorted."""
    folder = myosuite_dir() / CLIP_DIR
    names = sorted(p.stem[len("MyoHand_") :] for p in folder.glob("MyoHand_*.npz"))
    return [n for n in names if obj is None or clip_object(n) == obj]


def clip_path(clip: str) -> Path:
    if not re.fullmatch(r"[a-z0-9]+_[a-z0-9]+", str(clip)):
        raise ValueError(f"clip {clip!r}: give <object>_<task>, e.g. mug_lift")
    path = myosuite_dir() / CLIP_DIR / f"MyoHand_{clip}.npz"
    if not path.is_file():
        theirs = clip_names(clip_object(clip))
        hint = f"{clip_object(clip)!r} has {', '.join(theirs)}" if theirs else f"no clip of {clip_object(clip)!r}"
        raise ValueError(f"clip {clip!r} not found in {PINS['envpool_assets_mujoco_large']} ({hint})")
    return path


@dataclass(frozen=True)
class Clip:
    """One MyoDM clip as shipped: MyoHand qpos and the object's mesh-frame pose in the clip world, per frame."""

    name: str
    object: str
    robot: np.ndarray  # (T, 29)
    object_pose: np.ndarray  # (T, 7): position, quaternion (w, x, y, z) of the STL frame in the clip world


def read_clip(clip: str) -> Clip:
    path = clip_path(clip)
    with np.load(path) as data:
        if "robot" not in data or "object" not in data:
            raise ValueError(f"{path}: not a MyoDM clip (needs 'robot' and 'object' arrays)")
        robot, obj = np.asarray(data["robot"], np.float64), np.asarray(data["object"], np.float64)
    if robot.ndim != 2 or robot.shape[1] != N_ROBOT or obj.shape != (len(robot), 7) or len(robot) < 2:
        raise ValueError(f"{path}: robot {robot.shape} / object {obj.shape}, expected (T, {N_ROBOT}) / (T, 7)")
    if not (np.isfinite(robot).all() and np.isfinite(obj).all()):
        raise ValueError(f"{path}: non-finite values")
    pose = obj.copy()
    pose[:, :3] += object_body_pos()
    pose[:, 3:] /= np.linalg.norm(pose[:, 3:], axis=1, keepdims=True)
    return Clip(clip, clip_object(clip), robot, pose)


@lru_cache(maxsize=1)
def object_body_pos() -> np.ndarray:
    """The object body's position in myosuite's myohand_object.xml (the body that carries OBJTx ... OBJRz)."""
    path = myosuite_dir() / OBJECT_XML
    for body in ET.parse(path).getroot().iter("body"):
        if any(j.get("name") == "OBJTx" for j in body.findall("joint")):
            return np.array([float(x) for x in body.get("pos", "0 0 0").split()])
    raise ValueError(f"{path}: no body with the joint OBJTx")


class MyoHandKinematics:
    """Forward kinematics of the MyoHand in the clip world (``myohand_tabletop.xml``) with MuJoCo."""

    def __init__(self):
        import mujoco

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(myosuite_dir() / HAND_XML))
        self.data = mujoco.MjData(self.model)
        if self.model.nq != N_ROBOT:
            raise ValueError(f"{HAND_XML}: {self.model.nq} qpos, expected {N_ROBOT}")
        self.body = np.zeros(len(MYO_KEYPOINTS), np.int64)
        self.offset = np.zeros((len(MYO_KEYPOINTS), 3))
        for k, (name, ref) in enumerate(MYO_KEYPOINTS):
            b = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, ref)
            if b >= 0:
                self.body[k] = b
                continue
            s = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, ref)
            if s < 0:
                raise ValueError(f"{HAND_XML}: no body or site {ref!r} for keypoint {name}")
            self.body[k], self.offset[k] = self.model.site_bodyid[s], self.model.site_pos[s]

    def keypoints(self, robot: np.ndarray) -> np.ndarray:
        """(T, 29) MyoHand qpos -> (T, 21, 3) keypoints (KEYPOINT_NAMES) in the clip world."""
        out = np.zeros((len(robot), len(self.body), 3))
        for t, q in enumerate(robot):
            self.data.qpos[:] = q
            self._mj.mj_kinematics(self.model, self.data)
            xmat = self.data.xmat[self.body].reshape(-1, 3, 3)
            out[t] = self.data.xpos[self.body] + np.einsum("kij,kj->ki", xmat, self.offset)
        return out


@dataclass(frozen=True)
class ObjectMesh:
    """A GRAB object's visual mesh in the USD object frame, and the shift from its STL frame (p_usd = p_stl + shift)."""

    name: str
    mesh: trimesh.Trimesh
    shift: np.ndarray

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (N, 3) in the object frame -> signed distance to the surface (N,) (> 0 outside), the nearest
        surface points (N, 3) and the outward unit normals there (N, 3).

        Inside/outside: ray tests (``contains``) on a watertight mesh, else the nearest face's normal."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        closest, dist, tri = trimesh.proximity.closest_point(self.mesh, points)
        normal = self.mesh.face_normals[tri]
        delta = points - closest
        if self.mesh.is_watertight:
            inside = self.mesh.contains(points)
        else:
            inside = np.einsum("ij,ij->i", delta, normal) < 0.0
        sign = np.where(inside, -1.0, 1.0)
        far = dist > 1e-6  # off the surface the direction to the point is the normal (exact at edges too)
        normal = normal.copy()
        normal[far] = sign[far, None] * delta[far] / dist[far, None]
        return sign * dist, closest, normal


@lru_cache(maxsize=64)
def object_mesh(name: str) -> ObjectMesh:
    from dexrep_warp.assets.objects import load_mesh

    sources = {s.name: s for s in grab_objects()}
    if name not in sources:
        raise ValueError(f"unknown GRAB object {name!r}; known: {', '.join(sorted(sources))}")
    meshes = [load_mesh(p) for p in sources[name].mesh_files]
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    shift = -0.5 * (mesh.bounds[0] + mesh.bounds[1])  # as dexrep_warp.assets.objects.convert_object
    mesh.apply_translation(shift)
    return ObjectMesh(name, mesh, shift)


def to_object_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (T, K, 3) -> frame of the poses (T, 7) (position, quaternion w, x, y, z)."""
    rot = Rotation.from_quat(pose[:, [4, 5, 6, 3]]).as_matrix()
    return np.einsum("tki,tij->tkj", points - pose[:, None, :3], rot)


def to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    rot = Rotation.from_quat(pose[:, [4, 5, 6, 3]]).as_matrix()
    return np.einsum("tij,tkj->tki", rot, points) + pose[:, None, :3]


@dataclass
class HumanDemo:
    """A clip cropped to the grasp and lift, the hand in the object frame.

    frames: the clip's frame indices kept (50 Hz); the crop runs from ``approach`` (the first frame at which a
        hand keypoint is within ``approach_distance`` of the object's surface) to ``lift`` (the first frame at which
        the object's origin is ``lift_height`` above its height at the clip's first frame, where it rests on the
        table), both included.
    object_pose: (T, 7) the USD object frame's pose in the clip world (= the Adroit world): position, quaternion
        (w, x, y, z).
    keypoints: (T, 21, 3) MyoHand keypoints (KEYPOINT_NAMES) in the object frame.
    tip_distance: (T, 5) signed distance of the five MyoHand fingertips (ff, mf, rf, lf, th) to the surface (m).
    tip_points, tip_normals: (T, 5, 3) their nearest surface points and the outward normals there (object frame).
    held: (T,) the object is off the table (its lowest vertex above the table top by more than 5 mm).
    table_shift: how far (m, along z) the clip's scene was moved to put the object on the table at its first frame.
    placement: (yaw, x, y) of the scene's move in the world after that (``placed``); None: the clip's own.
    """

    clip: str
    object: str
    frames: np.ndarray
    object_pose: np.ndarray
    keypoints: np.ndarray
    tip_distance: np.ndarray
    tip_points: np.ndarray
    tip_normals: np.ndarray
    held: np.ndarray
    approach: int
    lift: int
    rest_height: float
    table_shift: float
    lift_height: float
    approach_distance: float
    placement: tuple[float, float, float] | None = None
    notes: dict = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return (self.frames - self.frames[0]) / FPS

    def placed(self, yaw: float, x: float, y: float) -> HumanDemo:
        """The same demo with the scene (object and hand) turned by ``yaw`` (rad) about the vertical through the
        object's first position and moved so that the object starts at (x, y) on the table: gravity and the table
        are unchanged, so the grasp is the same grasp; the robot's arm may reach it better."""
        rz = Rotation.from_euler("z", yaw)
        start = self.object_pose[0, :3] * np.array([1.0, 1.0, 0.0])
        pos = rz.apply(self.object_pose[:, :3] - start) + np.array([x, y, 0.0])
        quat = (rz * Rotation.from_quat(self.object_pose[:, [4, 5, 6, 3]])).as_quat()[:, [3, 0, 1, 2]]
        return dataclasses.replace(self, object_pose=np.concatenate([pos, quat], axis=1), placement=(yaw, x, y))

    def keypoints_world(self) -> np.ndarray:
        return to_world(self.keypoints, self.object_pose)

    def contact_tips(self, radius: float = 0.02) -> np.ndarray:
        """(T,) how many fingertips are within ``radius`` of the surface (inside counts as contact)."""
        return (self.tip_distance <= radius).sum(axis=1)


def load_human_demo(
    clip: str,
    *,
    lift_height: float = 0.05,
    approach_distance: float = 0.10,
    max_frames: int | None = None,
    kinematics: MyoHandKinematics | None = None,
) -> HumanDemo:
    """One clip -> its grasp and lift in the object frame (HumanDemo). ``max_frames`` keeps the crop's last frames
    (the grasp and the lift). Refuses the grasp task's test objects (``check_train_object``)."""
    from dexrep_warp.demos.split import check_train_object

    check_train_object(clip_object(str(clip)))
    if not (np.isfinite(lift_height) and lift_height > 0) or not (
        np.isfinite(approach_distance) and approach_distance > 0
    ):
        raise ValueError(f"lift_height {lift_height} / approach_distance {approach_distance}: give positive metres")
    if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 2):
        raise ValueError(f"max_frames {max_frames}: give a whole number >= 2 (or None for the whole crop)")
    raw = read_clip(clip)
    obj = object_mesh(raw.object)
    pose = raw.object_pose.copy()
    rot = Rotation.from_quat(pose[:, [4, 5, 6, 3]]).as_matrix()
    pose[:, :3] -= np.einsum("tij,j->ti", rot, obj.shift)  # the STL frame's pose -> the USD (centred) frame's
    kin = kinematics or MyoHandKinematics()
    kp = to_object_frame(kin.keypoints(raw.robot), pose)
    T = len(pose)

    # GRAB's objects start on a table: the scene (object and hand) moves vertically so that the object's lowest
    # vertex touches the table top at the first frame (within 5 mm already for 86 of the 94 clips; wineglass's
    # five clips sit 1.5-5.7 cm low, three others start 2.7-3.7 cm high)
    lowest = np.einsum("tj,vj->tv", rot[:, 2], obj.mesh.vertices).min(axis=1) + pose[:, 2]
    table_shift = TABLE_TOP - float(lowest[0])
    pose[:, 2] += table_shift
    lowest += table_shift
    rest = float(pose[0, 2])
    above = np.nonzero(pose[:, 2] >= rest + lift_height)[0]
    if len(above) == 0:
        raise ValueError(f"clip {clip}: the object never rises {lift_height} m (at most {pose[:, 2].max() - rest:.3f})")
    lift = int(above[0])
    dist, _, _ = obj.signed_distance(kp[: lift + 1].reshape(-1, 3))
    near = np.nonzero(dist.reshape(lift + 1, -1).min(axis=1) <= approach_distance)[0]
    if len(near) == 0:
        raise ValueError(f"clip {clip}: the hand is never within {approach_distance} m of the object by the lift")
    approach = int(near[0])
    start = approach if max_frames is None else max(approach, lift + 1 - int(max_frames))
    frames = np.arange(start, lift + 1)
    tips = kp[frames][:, TIP_INDEX]
    sd, closest, normal = obj.signed_distance(tips.reshape(-1, 3))
    held = lowest[frames] > TABLE_TOP + 0.005
    return HumanDemo(
        clip=raw.name,
        object=raw.object,
        frames=frames,
        object_pose=pose[frames],
        keypoints=kp[frames],
        tip_distance=sd.reshape(-1, 5),
        tip_points=closest.reshape(-1, 5, 3),
        tip_normals=normal.reshape(-1, 5, 3),
        held=held,
        approach=approach,
        lift=lift,
        rest_height=rest,
        lift_height=float(lift_height),
        approach_distance=float(approach_distance),
        table_shift=table_shift,
        notes={"clip_frames": T, "first_frame_within_approach": approach == 0},
    )

"""Grasp and lift (docs/grasp.md): a hand picks a GRAB object up from a table and lifts it (the Adroit on its arm,
0.30 m; a free-floating Allegro with a 6-DoF wrist drive, 0.16 m).

    env = GraspEnv(GraspEnvCfg(num_envs=1024))          # an rsl-rl VecEnv
    obs = env.get_observations()                         # TensorDict: prop (105), dexrep (1088), localgeo (1408)
    obs, reward, done, extras = env.step(actions)        # actions (E, 30) in [-1, 1]: absolute PD targets

The paper's MuJoCo task on :class:`HandEnv`: adroit_relocate.xml's arm and hand (its relocate table and ball not
loaded) over a table whose top is the world's z = 0 (the demos' world), one GRAB object per env from the grasp split,
re-drawn at every reset, resting in its most likely stable pose at x in [-0.05, 0.05], y in [-0.05, 0] with a random
yaw, 0.5 kg, friction 1; the hand at the demos' mean pre-grasp pose; 200 steps at 100 Hz. Reward: the paper's
(fingertip approach, lift, penetration, target bonuses) or DAPG's relocate reward; success: the object 0.30 +- 0.05 m
above its start at the episode's end. ``fingers`` removes fingers (2-5, as the paper's morphology study).

``hand="allegro"`` (GRASP_HANDS): the Allegro palm down above the table on a 6-DoF wrist drive (scene.WristDriveCfg),
6 wrist + 16 finger position targets (22 actions); success as the authors' free-floating Isaac Gym grasping: the
object within 0.05 m of a goal 0.16 m above its start.
"""

from __future__ import annotations

import dataclasses
import math

import newton
import numpy as np
import torch
import warp as wp

import dexrep_warp as dw
from dexrep_warp import quat
from dexrep_warp.config import DexRepConfig, HandSpec
from dexrep_warp.hands import get_hand
from dexrep_warp.tasks import TaskSpec, agents, mdp
from dexrep_warp.tasks.hand_env import HandEnv, HandEnvCfg
from dexrep_warp.tasks.scene import WRIST_JOINTS, SceneCfg, SolverCfg, TableCfg, WristDriveCfg, mount

OBS_PRESETS = {
    "dexrep": ("prop", "dexrep", "localgeo"),  # the paper's DexRep policy
    "base": ("prop",),  # proprioception and the hand-object-target vectors only
    "hand2obj": ("hand2obj",),  # the paper's Hand2obj baseline: DAPG's relocate observation
    "pglo": ("prop", "pglo"),  # the paper's pGlo baseline: the encoder's global feature of the object cloud
}
FEATURE_SETS = ("prop", "hand2obj", "pglo", "surface", "occupancy", "localgeo")
# per-episode outcomes: success_rate is the paper's success (the object 0.30 +- 0.05 m up at the episode's end)
METRICS = ("success_rate", "lift_rate", "final_lift", "fall_rate")
SUCCESS_MODES = ("height", "position")

FINGERS = ("th", "ff", "mf", "rf", "lf")
# The paper removes fingers for its 2/3/4-finger hands without saying which: the little finger goes first, then the
# ring finger, then the middle finger (a thumb-index pinch is left)
FINGER_SETS = {5: FINGERS, 4: ("th", "ff", "mf", "rf"), 3: ("th", "ff", "mf"), 2: ("th", "ff")}
FINGER_BODIES = {
    "th": ("thbase", "thproximal", "thhub", "thmiddle", "thdistal"),
    "ff": ("ffknuckle", "ffproximal", "ffmiddle", "ffdistal"),
    "mf": ("mfknuckle", "mfproximal", "mfmiddle", "mfdistal"),
    "rf": ("rfknuckle", "rfproximal", "rfmiddle", "rfdistal"),
    "lf": ("lfmetacarpal", "lfknuckle", "lfproximal", "lfmiddle", "lfdistal"),
}
FINGER_JOINT_PREFIX = {"th": "THJ", "ff": "FFJ", "mf": "MFJ", "rf": "RFJ", "lf": "LFJ"}

# The hand's start: the mean over the 39 grasp train demos of their first frame's joints (`python train/make_demos.py`
# with its defaults, docs/demos.md: the retargeted MyoDM clips, each starting when the hand comes within 10 cm of the
# object), each first moved onto the model's distal-joint tendon couplings (demos.retarget.project_to_tendons, as the
# replay does), rounded to 0.1 mm / mrad. Test objects have no demos and never enter it.
PREGRASP = {
    "ARTx": -0.0861, "ARTy": 0.0207, "ARTz": 0.0483, "ARRx": 0.1775, "ARRy": -0.0246, "ARRz": 0.4691,
    "WRJ1": 0.0331, "WRJ0": -0.2202,
    "FFJ3": 0.2101, "FFJ2": 0.4979, "FFJ1": 0.6592, "FFJ0": 0.8247,
    "MFJ3": 0.0502, "MFJ2": 0.7938, "MFJ1": 0.5379, "MFJ0": 0.6390,
    "RFJ3": 0.1522, "RFJ2": 0.7176, "RFJ1": 0.3837, "RFJ0": 0.3305,
    "LFJ4": 0.2100, "LFJ3": -0.0582, "LFJ2": 0.7555, "LFJ1": 0.5016, "LFJ0": 0.5291,
    "THJ4": 0.0677, "THJ3": 0.7893, "THJ2": 0.1062, "THJ1": -0.2633, "THJ0": -0.5212,
}  # fmt: skip
PALM_SITE = "S_grasp"  # DAPG's palm position: the grasp site in the Adroit's palm
# The Allegro palm down: the asset's palm faces -x with the fingers along +z; a turn by -pi/2 about y puts the face
# down and the fingers towards -x. The DexRep anchor (where a held object's centre lies) is then 3.5 cm along +x and
# 5.5 cm below the palm origin: the palm origin at (-0.035, -0.025, 0.16) puts it over the spawn area's centre, the
# palm's face 0.15 m above the table (6-10 cm over the tops of the small GRAB objects).
_S = math.sqrt(0.5)
ALLEGRO_MOUNT = dict(pos=(-0.035, -0.025, 0.16), rot=(0.0, -_S, 0.0, _S))


@dataclasses.dataclass
class GraspRewardCfg:
    """``paper``: the paper's four terms; ``dapg``: DAPG's relocate reward (docs/grasp.md, mdp.grasp_reward)."""

    kind: str = "paper"
    approach_scale: float = 0.1
    lift_height: float | None = None  # m of rise; None: the kind's (paper 0.02, dapg 0.04)
    lift_bonus: float = 1.0
    # the penetration term max(0.01 (1 - e^(depth)), -100) with the depth counted in millimetres (the paper gives no
    # unit; in metres the term could never reach its -30 gate or -100 floor)
    penetration_scale: float = 0.01
    penetration_unit: float = 1000.0
    penetration_floor: float = -100.0
    penetration_gate: float = -30.0  # the target bonus needs the penetration term above this
    near_radius: float = 0.1
    near_bonus: float = 10.0
    close_radius: float = 0.05
    close_bonus: float = 20.0
    target_scale: float = 0.5  # dapg only: the palm- and object-to-target distances once lifted

    def resolved_lift_height(self) -> float:
        return self.lift_height if self.lift_height is not None else {"paper": 0.02, "dapg": 0.04}.get(self.kind, 0.02)


def grasp_scene(hand: str = "adroit") -> SceneCfg:
    """The Adroit as the asset places it (its forearm at (0, -0.7, 0.2)), gravity-compensated; a 0.9 x 0.9 m table
    with its top at z = 0 (the asset's relocate table, friction 1); objects at their real sizes, 0.5 kg, friction 1;
    100 Hz control with 5 substeps of 2 ms (DAPG's frame_skip 5 of the model's 0.002 s); the object and the table in
    negative collision groups (SceneCfg.negative_object_groups says why); up to 4 contacts per convex pair (multiccd:
    flat-bottomed objects sank into the table on one). ``hand="allegro"``: the Allegro palm down on its wrist drive
    (ALLEGRO_MOUNT), the rest the same."""
    hands = {
        "adroit": lambda: mount("adroit", gravity_compensation=True),
        "allegro": lambda: mount("allegro", wrist_drive=WristDriveCfg(), **ALLEGRO_MOUNT),
    }
    if hand not in hands:
        raise ValueError(f"grasp: hand {hand!r}; the grasp task takes {tuple(hands)}")
    return SceneCfg(
        hands=(hands[hand](),),
        table=TableCfg(top=0.0, center=(0.0, 0.0), half_extents=(0.45, 0.45, 0.025), friction=1.0),
        control_dt=0.01,
        substeps=5,
        object_scale="real",
        object_friction=1.0,
        object_mass=0.5,
        negative_object_groups=True,
        solver=SolverCfg(multiccd=True),
    )


@dataclasses.dataclass
class GraspEnvCfg(HandEnvCfg):
    episode_length: int = 200
    dexrep: DexRepConfig = dataclasses.field(default_factory=lambda: DexRepConfig.paper("grasp"))
    scene: SceneCfg = dataclasses.field(default_factory=grasp_scene)
    fingers: int | tuple[str, ...] = 5  # 5, 4, 3, 2 (FINGER_SETS) or the kept digits, e.g. ("th", "ff")
    spawn_x: tuple[float, float] = (-0.05, 0.05)  # m, uniform
    spawn_y: tuple[float, float] = (-0.05, 0.0)
    spawn_clearance: float = 0.002  # m between the object's lowest point and the table top at a reset
    reset_dof_pos_noise: float = 0.0  # fraction of each joint's range around the pre-grasp pose
    # the target and success: the Adroit's defaults (the paper's); _env_cfg sets each hand's (HAND_DEFAULTS)
    target_height: float = 0.30  # m above the object's start: the target
    success_tolerance: float = 0.05  # m
    success_mode: str = "height"  # height: |rise - target_height| (the paper's); position: |object - target|
    fall_depth: float = 0.10  # m below the table top: the object fell off, the episode ends
    vel_obs_scale: float = 0.2
    reward: GraspRewardCfg = dataclasses.field(default_factory=GraspRewardCfg)


# per hand: the target and success (the Adroit's: the paper's MuJoCo task; the Allegro's: the authors' free-floating
# Isaac Gym grasping, the object within 0.05 m of a point 0.16 m above its start)
HAND_DEFAULTS = {
    "adroit": dict(target_height=0.30, success_tolerance=0.05, success_mode="height"),
    "allegro": dict(target_height=0.16, success_tolerance=0.05, success_mode="position"),
}


def kept_fingers(fingers: int | tuple[str, ...]) -> tuple[str, ...]:
    """The digits a ``fingers`` setting keeps (FINGER_SETS for a count), checked."""
    if isinstance(fingers, int):
        if fingers not in FINGER_SETS:
            raise ValueError(f"GraspEnv: fingers={fingers}; use one of {sorted(FINGER_SETS)} or a tuple of {FINGERS}")
        return FINGER_SETS[fingers]
    unknown = [f for f in fingers if f not in FINGERS]
    if unknown or not fingers or len(set(fingers)) != len(fingers):
        raise ValueError(f"GraspEnv: fingers={fingers}; give distinct digits of {FINGERS}, or a count 2-5")
    return tuple(f for f in FINGERS if f in fingers)


def reduced_spec(spec: HandSpec, removed_bodies) -> HandSpec:
    """``spec`` without the keypoints on ``removed_bodies`` (the anchor stays: its link keeps moving)."""
    keypoints = tuple(k for k in spec.keypoints if k.link not in set(removed_bodies))
    return dataclasses.replace(spec, keypoints=keypoints)


def stable_rest(points: np.ndarray, com: np.ndarray) -> tuple[np.ndarray, float]:
    """The most likely resting orientation of a rigid object on a plane (trimesh's stable poses of the convex hull
    of ``points`` about its centre of mass ``com``, both in the object frame) as a quaternion (x, y, z, w), and the
    height of the object frame's origin above the plane in that orientation."""
    import trimesh
    from scipy.spatial.transform import Rotation

    hull = trimesh.convex.convex_hull(points)
    transforms, _ = trimesh.poses.compute_stable_poses(hull, center_mass=com)  # most probable first
    rot = Rotation.from_matrix(transforms[0][:3, :3])
    return rot.as_quat(), float(-rot.apply(points)[:, 2].min())


class GraspEnv(HandEnv):
    """Batched Adroit grasp-and-lift; implements rsl-rl 6.1's VecEnv interface."""

    obs_presets = OBS_PRESETS
    split_task = "grasp"

    def __init__(self, cfg: GraspEnvCfg, verbose: bool = True):
        hands = [m.hand for m in cfg.scene.hands]
        if len(hands) != 1 or hands[0] not in HAND_DEFAULTS:
            raise ValueError(f"GraspEnv: scene.hands must be one of {tuple(HAND_DEFAULTS)}, got {hands}")
        if hands[0] == "allegro" and cfg.scene.hands[0].wrist_drive is None:
            raise ValueError("GraspEnv: the Allegro needs scene.hands.0.wrist_drive (a WristDriveCfg) to reach the "
                             "object; grasp_scene('allegro') sets it")  # fmt: skip
        if hands[0] != "adroit" and cfg.fingers != 5:
            raise ValueError(f"GraspEnv: fingers={cfg.fingers!r} removes the Adroit's fingers; keep 5 for "
                             f"{hands[0]!r}")  # fmt: skip
        if cfg.scene.table is None:
            raise ValueError("GraspEnv: scene.table is None; the objects rest on a table (TableCfg)")
        if cfg.success_mode not in SUCCESS_MODES:
            raise ValueError(f"GraspEnv: success_mode={cfg.success_mode!r}; use one of {SUCCESS_MODES}")
        if cfg.reward.kind not in mdp.GRASP_REWARDS:
            raise ValueError(f"GraspEnv: reward.kind={cfg.reward.kind!r}; use one of {mdp.GRASP_REWARDS}")
        for name in ("spawn_x", "spawn_y"):
            lo, hi = getattr(cfg, name)
            if not lo <= hi:
                raise ValueError(f"GraspEnv: {name}={(lo, hi)}; give (low, high) with low <= high")
        self.adroit = hands[0] == "adroit"
        # the kept digits (Adroit), else every fingertip body
        self.fingers = kept_fingers(cfg.fingers) if self.adroit else get_hand(hands[0]).fingertips
        removed = tuple(b for f in FINGERS if f not in self.fingers for b in FINGER_BODIES[f]) if self.adroit else ()
        hand = cfg.scene.hands[0]
        hand = dataclasses.replace(hand, removed_bodies=tuple(dict.fromkeys(hand.removed_bodies + removed)))
        self.removed_bodies = removed
        cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, hands=(hand,)))
        super().__init__(cfg, verbose)

    def _dexrep_spec(self, hand) -> HandSpec:
        return reduced_spec(super()._dexrep_spec(hand), self.removed_bodies)

    # --------------------------------------------------------------------------------------------- setup
    def _init_task(self) -> None:
        sc, cfg, E, dev = self.scene, self.cfg, self.num_envs, self.device
        hand = sc.hands[0]
        self.joint_names = self._coordinate_names()
        if self.adroit:
            missing = [n for n in self.joint_names if n not in PREGRASP]
            if missing:
                raise ValueError(f"GraspEnv: no pre-grasp value for joints {missing}")
            pregrasp = torch.tensor([PREGRASP[n] for n in self.joint_names], device=dev)
        else:  # the mounted wrist pose, the fingers open (zero, clamped into their ranges)
            pregrasp = torch.zeros(sc.hand_coords, device=dev)
        self._pregrasp = torch.minimum(torch.maximum(pregrasp, sc.hand_lower), sc.hand_upper)
        # removed fingers: their actuators are held at the pre-grasp targets
        prefixes = tuple(FINGER_JOINT_PREFIX[f] for f in FINGERS if f not in self.fingers) if self.adroit else ()
        actuated = [self.joint_names[c] for c in sc.actuated_coords]
        self._held = torch.tensor([n.startswith(prefixes) for n in actuated], device=dev) if prefixes else None
        self._held_actions = self._actions_of(self._pregrasp[None])[0]
        # the palm point in the palm body's frame: DAPG's grasp site (Adroit), else the DexRep anchor
        offset = self._site_offset(PALM_SITE, hand.palm) if self.adroit else hand.cfg.dexrep.anchor.offset
        self._palm_offset = torch.tensor(offset, dtype=torch.float32, device=dev)
        self._table_top = float(cfg.scene.table.top)
        self._rest_quat, self._rest_height = self._rest_poses()
        self._start = torch.zeros(E, 3, device=dev)  # the object's position at the episode's start
        self._target = torch.zeros(E, 3, device=dev)
        self._init_fingertips()
        self._init_penetration()
        self._pglo = self._global_features() if "pglo" in self.obs_presets[cfg.obs] else None

    def _coordinate_names(self) -> list[str]:
        """The hand's joint coordinates by name (the arm's merged D6 by its record's arm joints, a wrist drive's by
        scene.WRIST_JOINTS, in DOF order)."""
        sc, model = self.scene, self.scene.model
        rec, wrist = sc.hands[0].cfg, self.cfg.scene.hands[0].wrist_drive
        labels, q_start = model.joint_label, model.joint_q_start.numpy()
        dims = model.joint_dof_dim.numpy()
        names: list[str] = []
        for j in range(model.joint_count):
            if q_start[j] >= sc.hand_coords:
                break
            leaf = labels[j].rsplit("/", 1)[-1]
            n = int(dims[j].sum())
            if n == 0:  # fixed (the Allegro's fingertip bodies)
                continue
            if n == 1:
                names.append(leaf)
            elif rec.arm_drive is not None and n == len(rec.arm_drive.joints) and not names:
                names.extend(rec.arm_drive.joints)
            elif wrist is not None and n == len(WRIST_JOINTS) and not names:
                names.extend(WRIST_JOINTS)
            else:
                raise ValueError(f"GraspEnv: joint {leaf!r} has {n} DOFs; cannot name its coordinates")
        if len(names) != sc.hand_coords:
            raise ValueError(f"GraspEnv: named {len(names)} of the hand's {sc.hand_coords} coordinates")
        return names

    def _site_offset(self, leaf: str, body: int) -> np.ndarray:
        model = self.scene.model
        shape_body = model.shape_body.numpy()
        for i, label in enumerate(model.shape_label):
            if shape_body[i] == body and label.rsplit("/", 1)[-1] == leaf:
                return model.shape_transform.numpy()[i][:3]
        raise ValueError(f"GraspEnv: the hand has no site {leaf!r} on its palm")

    def _rest_poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per object: its resting orientation (``stable_rest`` of its collision parts' vertices, what MuJoCo's
        contacts use) and the height of its frame above the table there."""
        from scipy.spatial.transform import Rotation

        sc, model = self.scene, self.scene.model
        com = model.body_com.numpy()
        shape_body, flags = model.shape_body.numpy(), model.shape_flags.numpy()
        xforms, scales = model.shape_transform.numpy(), model.shape_scale.numpy()
        quats, heights = [], []
        for k, name in enumerate(sc.object_names):
            body = int(np.flatnonzero(sc.object_of_env == k)[0]) * sc.bodies_per_world + sc.object_body
            mine = np.flatnonzero((shape_body == body) & (flags & int(newton.ShapeFlags.COLLIDE_SHAPES) != 0))
            shapes = [i for i in mine if model.shape_source[i] is not None]
            parts = [Rotation.from_quat(xforms[i][3:]).apply(np.asarray(model.shape_source[i].vertices) * scales[i])
                     + xforms[i][:3] for i in shapes]  # fmt: skip
            if not parts:
                raise ValueError(f"GraspEnv: object {name!r} has no collision mesh; re-convert it (dexrep-usd)")
            q, h = stable_rest(np.concatenate(parts), com[body])
            quats.append(q)
            heights.append(h)
        t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32, device=self.device)  # noqa: E731
        return t(quats), t(heights)

    def _init_fingertips(self) -> None:
        """The kept fingertips' distances to the object for the approach term: a DexRep Surface of the fingertip
        keypoints alone (nearest cloud point, unclipped within 1 m, in metres). A fingertip body with keypoints at
        its origin and off it (the Adroit's distal links) counts the ones off it: the finger's end."""
        sc, hand = self.scene, self.scene.hands[0]
        tips = {t for t in hand.cfg.fingertips if any(t.startswith(f) for f in self.fingers)}
        spec = hand.cfg.dexrep
        ends = {k.link for k in spec.keypoints if k.link in tips and k.offset != (0.0, 0.0, 0.0)}
        keypoints = tuple(k for k in spec.keypoints
                          if k.link in tips and (k.link not in ends or k.offset != (0.0, 0.0, 0.0)))  # fmt: skip
        spec = HandSpec(name="fingertips", keypoints=keypoints, anchor=spec.anchor,
                        config=DexRepConfig(sigma_max=1.0, voxel_size=0.02, resolution=1, normalize_distance=False,
                                            cell_size=self.cfg.dexrep.hash_cell_size))  # fmt: skip
        self._tips = dw.DexRepExtractor(spec, hand.world_body_names(sc.bodies_per_world), self.clouds, self.num_envs)
        self._num_tips = len(keypoints)

    def _tip_distance(self) -> torch.Tensor:
        sc = self.scene
        self._tips.compute(sc.body_q, sc.body_q[:, sc.object_body], sc.object_id)
        n = self._num_tips
        return wp.to_torch(self._tips.surface)[:, 3 * n : 4 * n]  # normals first, then distances

    def _init_penetration(self) -> None:
        """Each MuJoCo geom's role for the penetration term: 1 the hand, 2 the object, 3 static (table, floor)."""
        sc = self.scene
        shapes = self.scene.solver.mjc_geom_to_newton_shape.numpy()[0]
        shape_body = sc.model.shape_body.numpy()
        role = np.zeros(len(shapes), dtype=np.int64)
        for g, s in enumerate(shapes):
            if s < 0:
                continue
            b = int(shape_body[s])
            role[g] = 3 if b < 0 else 2 if b == sc.object_body else 1 if b < sc.hands[0].bodies.stop else 0
        self._geom_role = torch.tensor(role, device=self.device)

    def _penetration(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(E,) the deepest hand contact into the table (or floor) and into the object (m, >= 0), from MuJoCo's
        contacts of the last substep."""
        data, E = self.scene.solver.mjw_data, self.num_envs
        contact = data.contact
        dist = wp.to_torch(contact.dist)
        geom = wp.to_torch(contact.geom).long()
        world = wp.to_torch(contact.worldid).long()
        valid = torch.arange(dist.shape[0], device=self.device) < wp.to_torch(data.nacon)[0]
        role = self._geom_role[geom.clamp(min=0)]
        hand = (role == 1).any(1)
        depth = torch.clamp(-dist, min=0.0) * valid.float()
        world = world.clamp(0, E - 1)
        out = []
        for other in (3, 2):
            pair = hand & (role == other).any(1)
            d = torch.where(pair, depth, torch.zeros_like(depth))
            out.append(torch.zeros(E, device=self.device).scatter_reduce(0, world, d, "amax", include_self=True))
        return out[0], out[1]

    @torch.no_grad()
    def _global_features(self) -> torch.Tensor:
        """pGlo: the Local-Geo encoder's 1024-d global feature (max-pool) of each object's cloud, in the object frame
        (centred, unit radius), once per object: rotation-invariant, like the cached Local-Geo rows."""
        from dexrep_warp import localgeo as lg

        encoder, _ = lg.load_encoder(self.cfg.localgeo_encoder or lg.SHIPPED_ENCODER, device=self.device)
        points = wp.to_torch(self.clouds.points).to(self.device)
        rows = []
        for s, c in zip(self.clouds.starts_host, self.clouds.counts_host):
            cloud = lg.normalize_cloud(points[int(s) : int(s) + int(c)][None])
            rows.append(encoder.forward_unchecked(cloud)[1][0])
        return torch.stack(rows)

    # --------------------------------------------------------------------------------------------- reset
    def _reset_task(self, mask: torch.Tensor) -> None:
        """The hand at the pre-grasp pose, the object resting on the table at a random place and yaw."""
        sc, cfg, E = self.scene, self.cfg, self.num_envs
        lo, hi = sc.hand_lower, sc.hand_upper
        hand_q = self._pregrasp + cfg.reset_dof_pos_noise * (hi - lo) * (2.0 * self._uniform(E, sc.hand_dofs) - 1.0)
        hand_q = torch.minimum(torch.maximum(hand_q, lo), hi)
        k = sc.object_id.long()
        yaw = math.pi * (2.0 * self._uniform(E) - 1.0)
        spin = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), torch.sin(yaw / 2), torch.cos(yaw / 2)], 1)
        rot = quat.quat_mul(spin, self._rest_quat[k])
        (x0, x1), (y0, y1) = cfg.spawn_x, cfg.spawn_y
        u = self._uniform(E, 2)
        pos = torch.stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1],
                           self._table_top + cfg.spawn_clearance + self._rest_height[k]], 1)  # fmt: skip
        self._place(mask, hand_q, pos, rot)
        self._set_start(mask, pos)

    def _set_start(self, mask: torch.Tensor, pos: torch.Tensor) -> None:
        m = mask[:, None]
        self._start.copy_(torch.where(m, pos, self._start))
        lift = torch.tensor([0.0, 0.0, self.cfg.target_height], device=self.device)
        self._target.copy_(torch.where(m, pos + lift, self._target))

    def reset_to(self, object_ids: torch.Tensor, hand_q: torch.Tensor, object_pose: torch.Tensor):
        """Reset every env to a given state (a demo's first frame): env e gets object ``object_ids[e]`` (an index
        into the scene's objects) at ``object_pose[e]`` (position, quaternion (x, y, z, w)), the hand at ``hand_q[e]``
        (the hand's coordinates, ``joint_names`` order) with its targets there, everything at rest. The target is
        ``target_height`` above that object position. Returns the observations."""
        sc, E = self.scene, self.num_envs
        if object_ids.shape != (E,) or hand_q.shape != (E, sc.hand_coords) or object_pose.shape != (E, 7):
            raise ValueError(f"GraspEnv.reset_to: object_ids ({E},), hand_q ({E}, {sc.hand_coords}), object_pose "
                             f"({E}, 7); got {tuple(object_ids.shape)}, {tuple(hand_q.shape)}, "
                             f"{tuple(object_pose.shape)}")  # fmt: skip
        mask = torch.ones(E, dtype=torch.bool, device=self.device)
        sc.redraw_objects(object_ids.to(self.device))
        pos = object_pose[:, :3].to(self.device)
        self._place(mask, hand_q.to(self.device), pos, object_pose[:, 3:7].to(self.device))
        self._set_start(mask, pos)
        sc.reset_worlds(mask)
        self.actions.copy_(self._actions_of(sc.joint_q[:, : sc.hand_coords]))
        self.episode_length_buf.zero_()
        self._compute_features()
        self._obs = self._observations()
        return self._obs

    # ---------------------------------------------------------------------------------------------- step
    def _step(self, actions: torch.Tensor):
        if self._held is not None:  # removed fingers: their targets stay at the pre-grasp pose
            actions = torch.where(self._held, self._held_actions, actions)
        return super()._step(actions)

    def palm_position(self) -> torch.Tensor:
        sc = self.scene
        palm = sc.body_q[:, sc.hands[0].palm]
        return palm[:, :3] + quat.quat_rotate(palm[:, 3:7], self._palm_offset.expand(self.num_envs, 3))

    def _evaluate(self, unstable: torch.Tensor):
        sc, cfg = self.scene, self.cfg
        stable = ~unstable
        obj = sc.body_q[:, sc.object_body, :3]
        # an unstable world's state is garbage: score it at its start (HandEnv zeroes its reward and drops it)
        obj = torch.where(unstable[:, None], self._start, obj)
        lift = obj[:, 2] - self._start[:, 2]
        pen_table, pen_object = self._penetration()
        rc = cfg.reward
        r = mdp.grasp_reward(
            kind=rc.kind, tip_distance=self._tip_distance(), palm_pos=self.palm_position(), object_pos=obj,
            target_pos=self._target, lift=lift, penetration=pen_table + pen_object, approach_scale=rc.approach_scale,
            lift_height=rc.resolved_lift_height(), lift_bonus=rc.lift_bonus, penetration_scale=rc.penetration_scale,
            penetration_unit=rc.penetration_unit, penetration_floor=rc.penetration_floor,
            penetration_gate=rc.penetration_gate, near_radius=rc.near_radius, near_bonus=rc.near_bonus,
            close_radius=rc.close_radius, close_bonus=rc.close_bonus, target_scale=rc.target_scale,
        )  # fmt: skip
        fell = (obj[:, 2] < self._table_top - cfg.fall_depth) & stable
        success = self.success(obj, lift) & stable
        outcome = {
            "success_rate": success.float(),
            "lift_rate": ((lift > rc.resolved_lift_height()) & stable).float(),
            "final_lift": torch.where(stable, lift, torch.zeros_like(lift)),
            "fall_rate": fell.float(),
        }
        n = stable.sum().clamp(min=1)
        step_log = {"mean_lift": (lift * stable).sum() / n, "mean_to_target": (r["to_target"] * stable).sum() / n,
                    "mean_penetration": ((pen_table + pen_object) * stable).sum() / n}  # fmt: skip
        for k, v in r["terms"].items():
            step_log[f"reward/{k}"] = (v * stable).sum() / n
        return r["reward"], fell, outcome, step_log

    def success(self, object_pos: torch.Tensor, lift: torch.Tensor) -> torch.Tensor:
        """(E,) bool: the object at the target height (``success_mode`` "height") or the target point."""
        cfg = self.cfg
        if cfg.success_mode == "height":
            return (lift - cfg.target_height).abs() <= cfg.success_tolerance
        return torch.linalg.norm(object_pos - self._target, dim=-1) <= cfg.success_tolerance

    def video_overlay(self, worlds: int):
        sc, n = self.scene, worlds
        lift = (sc.body_q[:n, sc.object_body, 2] - self._start[:n, 2]).tolist()
        ids, steps = sc.object_id[:n].tolist(), self.episode_length_buf[:n].tolist()
        captions = [f"{sc.object_names[ids[w]]}  step {steps[w]}\nlift {100 * lift[w]:.1f} cm" for w in range(n)]
        return None, captions

    # -------------------------------------------------------------------------------------- observations
    def _task_observations(self) -> dict[str, torch.Tensor]:
        """prop (105): joint positions scaled to [-1, 1] (30), 0.2 x joint velocities (30), palm - object, palm -
        target, object - target (9), the object's linear and 0.2 x angular velocity (6), the last actions (30).
        hand2obj (39): DAPG's relocate observation, the joint positions (rad, m) and the same three vectors.
        pglo (1024): the object's global feature."""
        sc, cfg = self.scene, self.cfg
        groups = self.obs_presets[cfg.obs]
        n = sc.hand_dofs
        q, qd = sc.joint_q[:, :n], sc.joint_qd[:, :n]
        obj = sc.body_q[:, sc.object_body, :3]
        palm = self.palm_position()
        vectors = torch.cat([palm - obj, palm - self._target, obj - self._target], 1)
        out = {}
        if "prop" in groups:
            vel = sc.body_qd[:, sc.object_body]
            out["prop"] = torch.cat([2.0 * (q - sc.hand_lower) / (sc.hand_upper - sc.hand_lower) - 1.0,
                                     cfg.vel_obs_scale * qd, vectors, vel[:, :3], cfg.vel_obs_scale * vel[:, 3:],
                                     self.actions], 1)  # fmt: skip
        if "hand2obj" in groups:
            out["hand2obj"] = torch.cat([q, vectors], 1)
        if "pglo" in groups:
            out["pglo"] = self._pglo[sc.object_id.long()]
        return out


# ------------------------------------------------------------------------------------------------- registry
def _env_cfg(hand: str = "adroit") -> GraspEnvCfg:
    if hand not in HAND_DEFAULTS:
        raise ValueError(f"grasp: hand {hand!r}; the grasp task takes {tuple(HAND_DEFAULTS)}")
    return GraspEnvCfg(scene=grasp_scene(hand), **HAND_DEFAULTS[hand])


def _agent(preset: str, env_cfg: GraspEnvCfg):
    """The grasp presets (agents.DEMO_PRESETS: PPO alone, BC + DAPG, BC alone) on the default PPO preset, with the
    paper's grasp policy: an MLP [512, 128] with ReLU after the per-group encoders."""
    cfg = agents.ppo(agents.PRESETS[0], OBS_PRESETS[env_cfg.obs], hidden_dims=(512, 128))
    for net in (cfg.actor, cfg.critic):
        net.activation = "relu"
    return agents.demo_preset(preset, cfg)


TASKS = {
    "grasp": TaskSpec(
        name="grasp",
        env_cfg=_env_cfg,
        env=GraspEnv,
        agent=_agent,
        hands=tuple(HAND_DEFAULTS),
        obs_presets=OBS_PRESETS,
        presets=agents.DEMO_PRESETS,
        metrics=METRICS,
        feature_sets=FEATURE_SETS,
    ),
}

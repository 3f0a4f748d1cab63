"""Hands and one rigid object per world on Newton's SolverMuJoCo, batched over thousands of worlds.

A world holds the scene's hands (each mounted with a pose and a label prefix), an optional table and one object as
a free body, always the world's last body. Worlds differ only in their object. Newton 1.8's SolverMuJoCo pads mesh-geom
slots per body across worlds (each world gets its own ``geom_dataid``, sizes, bounds, mass and inertia; missing parts
have dataid -1 and drop out of mujoco_warp's broad phase), so each world is built with its own object's convex parts
and native MuJoCo contacts are kept. Worlds are built with the objects round-robin, so every object's rows exist
somewhere; with ``redraw_objects`` (default) each env then draws a new object at every reset.

The scene owns the Newton model, solver, state and control, exposes zero-copy torch views per world
(``joint_q`` (E, C), ``body_q`` (E, B, 7), ...) and per-hand index slices (``hands``), and steps the physics
through a CUDA graph on the GPU. Task logic (rewards, resets, observations) lives in the tasks built on it.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import torch
import warp as wp

from dexrep_warp.assets import manifest as mf
from dexrep_warp.features import resolve_links
from dexrep_warp.hands import ArmDriveCfg, DriveCfg, HandCfg, get_hand


@dataclasses.dataclass
class SolverCfg:
    """SolverMuJoCo settings; defaults are Isaac Lab's Newton Shadow-hand preset (docs/paper_fidelity.md)."""

    solver: str = "newton"
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    iterations: int = 100
    ls_iterations: int = 50
    njmax: int = 300  # constraint rows per world (200, Isaac Lab's, overflowed 0.19 % of world-steps on the H100)
    nconmax: int = 150  # contacts per world (pooled over worlds); 100 overflowed with random actions at 8192 envs
    # up to 4 contacts per convex pair instead of 1 (MuJoCo's multiccd): a single contact let flat-bottomed convex
    # objects sink 5-17 mm into a table box
    multiccd: bool = False
    # A world that overflows njmax / nconmax in a step (its physics dropped constraints) is reset and counted by
    # the task; check_capacity raises when more than this share of world-steps overflowed since its last check
    # (a capacity too small for the scene rather than a rare wedged object).
    max_overflow_fraction: float = 1e-3


@dataclasses.dataclass
class HandMountCfg:
    """One hand of the scene: which one (``dexrep_warp.hands``), where, under which name, driven how.

    pos, rot: a transform applied to the hand asset's own frame (rot a unit quaternion (x, y, z, w); about z only for
        an asset with its own floor, which must stay level); identity keeps the asset's placement.
    prefix: label prefix of this copy's bodies and joints ("" for a one-hand scene); also the hand's name in the
        task's observation groups.
    drive: PD gains; None takes the hand record's.
    gravity_compensation: None takes the hand record's.
    fixed_base: weld the asset's root to the world (a hand model with a free base, e.g. the Allegro); False keeps the
        asset's root joint.
    arm_drive: the arm's servos (``ArmDriveCfg``); None takes the hand record's.
    removed_bodies: bodies of this hand that lose their shapes (no contacts, nothing drawn) but keep their joints and
        mass: a hand with fewer fingers, as the paper derives them from the five-fingered hand.
    wrist_drive: a free-floating hand driven at its wrist (``WristDriveCfg``): the asset's free root joint becomes a
        6-DOF joint with position servos, six more actuators ahead of the hand's; None keeps the asset's root joint.
    """

    hand: str = "shadow"
    prefix: str = ""
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rot: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    drive: DriveCfg | None = None
    gravity_compensation: bool | None = None
    fixed_base: bool = False
    arm_drive: ArmDriveCfg | None = None
    removed_bodies: tuple[str, ...] = ()
    wrist_drive: WristDriveCfg | None = None


@dataclasses.dataclass
class WristDriveCfg:
    """Position servos on a free hand's root: a D6 joint (slides along the world's x, y, z, then hinges about them,
    each measured from the mounted pose) replaces the asset's free joint, each DOF with a joint-target servo whose
    action range is its joint range (``HandObjectScene.actuator_lower``). SolverMuJoCo builds the servos from the
    joints' targets, as it does for any joint-target drive; the hand's gravity compensation keeps them from sagging."""

    linear_range: tuple[float, float] = (-0.25, 0.25)  # m from the mount position, each axis
    angular_range: tuple[float, float] = (-math.pi / 2, math.pi / 2)  # rad about each world axis
    linear_stiffness: float = 1000.0  # N/m
    linear_damping: float = 100.0  # N s/m
    angular_stiffness: float = 50.0  # N m/rad
    angular_damping: float = 5.0  # N m s/rad


WRIST_JOINTS = ("WRTx", "WRTy", "WRTz", "WRRx", "WRRy", "WRRz")  # a wrist drive's coordinates, in DOF order


@dataclasses.dataclass
class TableCfg:
    """A static box whose top face is at ``top`` (world z), centred at ``center`` (x, y)."""

    top: float = 0.1
    center: tuple[float, float] = (0.0, 0.0)
    half_extents: tuple[float, float, float] = (0.5, 0.5, 0.05)
    friction: float = 1.0


def mount(hand: str = "shadow", **fields) -> HandMountCfg:
    """A mount of ``hand`` with the record's drives and gravity compensation written out, so that the run's config
    shows them and ``--set env.scene.hands.N.drive.<field>=...`` reaches them."""
    rec = get_hand(hand)
    written = {"drive": rec.drive, "gravity_compensation": rec.gravity_compensation, "arm_drive": rec.arm_drive}
    return HandMountCfg(hand=hand, **written | fields)


OBJECT_SCALES = ("real", "authors")


@dataclasses.dataclass
class SceneCfg:
    hands: tuple[HandMountCfg, ...] = dataclasses.field(default_factory=lambda: (mount("shadow"),))
    table: TableCfg | None = None
    control_dt: float = 1.0 / 60.0
    substeps: int = 2  # physics steps per control step (solver dt = control_dt / substeps)
    # object spawn from the first hand's palm origin, world axes. The authors' (hand root + (0, -0.39, 0.10) with the
    # OpenAI hand mounted at its MJCF rotation) is (0, -0.10, 0.11) from the palm origin.
    spawn_offset: tuple[float, float, float] = (0.0, -0.09, 0.06)
    # The hand model's floor plane lies 0.14 m below the palm: it caught a dropped object within the task's fall
    # distance (0.24 m from the goal), so the episode ran on with the object on the floor. The authors' palm is
    # ~0.5 m above their ground (hand at z = 0.5), where a drop passes the fall distance first: do the same.
    floor_below_palm: float = 0.5  # m under the first hand's palm; every hand asset's static planes move there
    # draw each env's object anew at every reset (False: the round-robin assignment stays for the run); a few
    # row copies per step (bench_env measures both)
    redraw_objects: bool = True
    # object sizes: "real" (the assets' metres) or "authors": every object scaled about its frame origin to a bounding
    # radius (largest vertex distance) of object_radius, as the authors' code loads its normalised meshes; collision
    # parts, cloud, centre of mass, mass (x s^3) and inertia (x s^5) scale together, at the asset's density
    object_scale: str = "real"
    object_radius: float = 0.0486  # m, under object_scale="authors"
    object_friction: float | None = None  # sliding friction of the object; None keeps the asset's (1.0)
    object_mass: float | None = None  # kg, every object (inertia follows at its shape); None: at the asset's density
    # the object and the static world in negative collision groups with one hand too (as with several): the same pairs
    # collide, but MuJoCo's mask compiler then fits a hand with irregular self-collision pairs (the Adroit's) beside
    # objects of many convex parts (it found no 32-bit masks for the Adroit with the 40 grasp objects otherwise)
    negative_object_groups: bool = False
    solver: SolverCfg = dataclasses.field(default_factory=SolverCfg)


@dataclasses.dataclass
class SceneHand:
    """One mounted hand's place in every world: what the tasks index with."""

    name: str  # the mount's prefix, or the hand's registry name in a one-hand scene
    cfg: HandCfg
    bodies: slice  # into a world's bodies (body_q's second axis)
    coords: slice  # into a world's joint coordinates (joint_q's second axis)
    dofs: slice  # into a world's DOFs (joint_qd's second axis)
    actuators: slice  # into the scene's actuators (set_targets' columns)
    palm: int  # world body index
    body_names: list[str]  # leaf names of this hand's bodies

    def world_body_names(self, bodies_per_world: int) -> list[str]:
        """A world's body names with every body outside this hand blanked: what this hand's DexRep extractor resolves
        its keypoints against (another copy of the same hand must not match)."""
        names = [""] * bodies_per_world
        names[self.bodies] = self.body_names
        return names

    def body_indices(self, links, what: str) -> list[int]:
        """World body indices of ``links`` of this hand (names as in the hand record)."""
        return [self.bodies.start + i for i in resolve_links(list(links), self.body_names, what)]


@wp.kernel
def accumulate_overflow(step_bits: wp.array[wp.int32], bits: wp.array[wp.int32]):
    """OR one substep's per-world overflow bits into the control step's (the solver clears them per substep)."""
    w = wp.tid()
    bits[w] = bits[w] | step_bits[w]


def _scale_body(builder, body: int, scale: float, friction: float | None, mass: float | None = None) -> None:
    """Scale a rigid body and its shapes about the body origin by ``scale`` at constant density (mass x s^3,
    inertia x s^5), then set its mass (inertia in proportion; None keeps it) and its shapes' friction (None: keep)."""
    for i in range(builder.shape_count):
        if builder.shape_body[i] != body:
            continue
        if friction is not None:
            builder.shape_material_mu[i] = friction
        if scale == 1.0:
            continue
        p, q = builder.shape_transform[i][:3], builder.shape_transform[i][3:]
        builder.shape_transform[i] = wp.transform(wp.vec3(*(scale * np.asarray(p))), wp.quat(*q))
        builder.shape_scale[i] = wp.vec3(*(scale * np.asarray(builder.shape_scale[i])))
        builder.shape_collision_radius[i] *= scale
    factor = scale**3 if mass is None else mass / builder.body_mass[body]  # mass x factor, inertia x factor s^2
    if factor == 1.0 and scale == 1.0:
        return
    builder.body_com[body] = wp.vec3(*(scale * np.asarray(builder.body_com[body])))
    builder.body_mass[body] *= factor
    builder.body_inv_mass[body] /= factor
    k = scale**5 if mass is None else factor * scale**2
    builder.body_inertia[body] = wp.mat33(*(k * np.asarray(builder.body_inertia[body])).ravel())
    builder.body_inv_inertia[body] = wp.mat33(*(np.asarray(builder.body_inv_inertia[body]) / k).ravel())


def _leaf(label: str) -> str:
    return label.rsplit("/", 1)[-1]


def _load_usd(builder, path: Path, **kwargs):
    from newton.usd import SchemaResolverMjc, SchemaResolverNewton

    if not path.is_file():
        raise ValueError(f"asset not found: {path}; run `dexrep-usd build-all` (or check out assets_usd/)")
    with warnings.catch_warnings():  # the converted assets' known, harmless import notes
        warnings.simplefilter("ignore")
        builder.add_usd(str(path), schema_resolvers=[SchemaResolverMjc(), SchemaResolverNewton()], **kwargs)


def _dof_joint_label(builder, dof: int) -> str:
    starts = builder.joint_qd_start
    j = int(np.searchsorted(np.asarray(starts), dof, side="right") - 1)
    return _leaf(builder.joint_label[j])


def _configure_drives(builder, hand: HandCfg, drive: DriveCfg) -> None:
    """Actuator gains (kd as the actuator's damping, as Isaac Lab does), armature and friction.

    An actuated DOF's passive damping moves into its actuator's kd; the unactuated coupled distal joints
    keep the model's passive damping."""
    ke = np.asarray(builder.joint_target_ke, dtype=np.float64)
    for k in range(builder.joint_dof_count):
        builder.joint_armature[k] = drive.armature
        builder.joint_friction[k] = drive.friction
        if ke[k] == 0.0:  # unactuated
            continue
        wrist = any(w in _dof_joint_label(builder, k) for w in hand.wrist_joints)
        builder.joint_target_ke[k] = drive.wrist_stiffness if wrist else drive.finger_stiffness
        builder.joint_target_kd[k] = drive.wrist_damping if wrist else drive.finger_damping
        builder.joint_damping[k] = 0.0


def _arm_servos(builder, drive: ArmDriveCfg) -> None:
    """Turn the model's actuators of ``drive.joints`` into joint-target position servos (ArmDriveCfg says why).

    Newton merged those joints into the asset's root D6 joint (linear DOFs first), which its USD importer cannot
    resolve an actuator row against: each row is pointed at its DOF, made a position servo read from the joint
    targets, and the DOF gets the drive's gains. The rows keep their control ranges."""
    import newton
    from newton.solvers import SolverMuJoCo

    if not builder.joint_count or sum(builder.joint_dof_dim[0]) != len(drive.joints):
        raise ValueError(f"HandObjectScene: arm_drive names {len(drive.joints)} joints but the asset's root joint has "
                         f"{sum(builder.joint_dof_dim[0])} DOFs; fix the hand record's arm_drive.joints")  # fmt: skip
    attrs = builder.custom_attributes
    labels = attrs["mujoco:actuator_target_label"].values
    start = builder.joint_qd_start[0]
    found = set()
    for row, label in enumerate(labels):
        leaf = _leaf(label or "")
        if leaf not in drive.joints:
            continue
        dof = start + drive.joints.index(leaf)
        attrs["mujoco:ctrl_source"].values[row] = int(SolverMuJoCo.CtrlSource.JOINT_TARGET)
        attrs["mujoco:ctrl_type"].values[row] = int(SolverMuJoCo.CtrlType.POSITION)
        attrs["mujoco:actuator_trnid"].values[row] = wp.vec2i(dof, 0)
        builder.joint_target_mode[dof] = int(newton.JointTargetMode.POSITION)
        builder.joint_target_ke[dof] = drive.stiffness
        builder.joint_target_kd[dof] = drive.damping
        builder.joint_damping[dof] = 0.0
        found.add(leaf)
    missing = [j for j in drive.joints if j not in found]
    if missing:
        raise ValueError(f"HandObjectScene: arm_drive joints {missing} have no actuator in the asset")


def _wrist_joint(drive: WristDriveCfg) -> dict:
    """The D6 root joint of a wrist drive, as the USD importer's ``base_joint`` (``WristDriveCfg``)."""
    import newton

    Dof = newton.ModelBuilder.JointDofConfig
    axes = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    for name, (lo, hi) in (("linear_range", drive.linear_range), ("angular_range", drive.angular_range)):
        if not lo < 0.0 < hi:
            raise ValueError(f"HandObjectScene: wrist_drive.{name}={(lo, hi)}; give (low, high) with low < 0 < high "
                             "(the mounted pose is the joint's zero)")  # fmt: skip

    def dofs(limits, ke, kd):
        return [Dof(axis=a, limit_lower=limits[0], limit_upper=limits[1], target_ke=ke, target_kd=kd,
                    actuator_mode=newton.JointTargetMode.POSITION) for a in axes]  # fmt: skip

    return dict(joint_type=newton.JointType.D6,
                linear_axes=dofs(drive.linear_range, drive.linear_stiffness, drive.linear_damping),
                angular_axes=dofs(drive.angular_range, drive.angular_stiffness, drive.angular_damping))  # fmt: skip


def _align_wrist(builder, m: HandMountCfg) -> None:
    """Turn the wrist drive's joint frame onto the world's axes once mounted: its parent frame at the root body's
    position with the inverse of the mount's rotation (the mount rotates it back), its child frame making up the
    root's pose, so that the joint's zero is the mounted pose and its slides move along world x, y, z."""
    j = 0  # the importer's base joint: the builder's first
    xf = lambda x: wp.transform(wp.vec3(*x[:3]), wp.quat(*x[3:]))  # noqa: E731
    # the root's pose in the asset at the joint's zero
    body = wp.transform_multiply(xf(builder.joint_X_p[j]), wp.transform_inverse(xf(builder.joint_X_c[j])))
    new_parent = wp.transform(wp.transform_get_translation(body), wp.quat_inverse(wp.quat(*m.rot)))
    builder.joint_X_p[j] = new_parent
    builder.joint_X_c[j] = wp.transform_multiply(wp.transform_inverse(body), new_parent)


def _remove_shapes(builder, bodies: list[int]) -> None:
    """Drop every shape of ``bodies`` (no contacts, not drawn: SolverMuJoCo skips visual-only shapes); sites stay."""
    import newton

    drop = ~(int(newton.ShapeFlags.COLLIDE_SHAPES) | int(newton.ShapeFlags.VISIBLE))
    for i in range(builder.shape_count):
        if builder.shape_body[i] in bodies and not builder.shape_flags[i] & int(newton.ShapeFlags.SITE):
            builder.shape_flags[i] &= drop


def _move_floor(builder, z: float) -> None:
    """Put the builder's static ground planes at height ``z`` (SceneCfg.floor_below_palm says why)."""
    for i in _static_planes(builder):
        p, q = builder.shape_transform[i][:3], builder.shape_transform[i][3:]
        builder.shape_transform[i] = wp.transform(wp.vec3(p[0], p[1], z), wp.quat(*q))


def _mounted(m: HandMountCfg, p: np.ndarray) -> np.ndarray:
    """A point of the hand asset's frame in the world."""
    if tuple(m.rot) == (0.0, 0.0, 0.0, 1.0):
        return np.asarray(p, dtype=np.float64) + np.asarray(m.pos)
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(m.rot).apply(np.asarray(p, dtype=np.float64)) + np.asarray(m.pos)


def _static_planes(builder) -> list[int]:
    import newton

    return [i for i in range(builder.shape_count) if builder.shape_body[i] == -1
            and builder.shape_type[i] == newton.GeoType.PLANE]  # fmt: skip


def _is_yaw(q) -> bool:
    x, y, z, w = q
    return abs(x) < 1e-9 and abs(y) < 1e-9 and abs(math.hypot(z, w) - 1.0) < 1e-6


class HandObjectScene:
    """``num_envs`` worlds, each with the scene's hands and one object of ``object_names`` (round-robin at build)."""

    def __init__(self, cfg: SceneCfg, num_envs: int, object_names: list[str], device: str = "cuda:0",
                 assets_dir: Path | None = None, verbose: bool = True):  # fmt: skip
        import newton
        from newton.solvers import SolverMuJoCo

        if not cfg.hands:
            raise ValueError("HandObjectScene: scene.hands is empty; mount at least one hand")
        prefixes = [m.prefix for m in cfg.hands]
        if len(cfg.hands) > 1 and (len(set(prefixes)) != len(prefixes) or "" in prefixes):
            raise ValueError(f"HandObjectScene: hands need distinct, non-empty prefixes, got {prefixes}")
        for m in cfg.hands:
            get_hand(m.hand)  # a one-line error for an unknown hand
            if not (len(m.rot) == 4 and abs(math.sqrt(sum(c * c for c in m.rot)) - 1.0) < 1e-6):
                raise ValueError(f"HandObjectScene: hand {m.prefix or m.hand!r} rot={m.rot}; give a unit quaternion "
                                 "(x, y, z, w)")  # fmt: skip
        if not object_names:
            raise ValueError("HandObjectScene: object_names is empty; pass the split's objects")
        if not cfg.floor_below_palm > 0:
            raise ValueError(f"HandObjectScene: floor_below_palm={cfg.floor_below_palm}; give the floor's depth under "
                             f"the palm in metres (> 0; default 0.5)")  # fmt: skip
        if cfg.object_scale not in OBJECT_SCALES:
            raise ValueError(f"HandObjectScene: object_scale={cfg.object_scale!r}; use one of {OBJECT_SCALES}")
        if not (cfg.object_radius > 0 and math.isfinite(cfg.object_radius)):
            raise ValueError(f"HandObjectScene: object_radius={cfg.object_radius!r}; give a bounding radius > 0 (m)")
        if cfg.object_friction is not None and not (cfg.object_friction >= 0 and math.isfinite(cfg.object_friction)):
            raise ValueError(f"HandObjectScene: object_friction={cfg.object_friction!r}; give a friction >= 0 or None")
        if cfg.object_mass is not None and not (cfg.object_mass > 0 and math.isfinite(cfg.object_mass)):
            raise ValueError(f"HandObjectScene: object_mass={cfg.object_mass!r}; give a mass > 0 (kg) or None")
        if num_envs < len(object_names):
            raise ValueError(
                f"HandObjectScene: {num_envs} envs cannot hold all {len(object_names)} objects; "
                f"raise num_envs or pass fewer objects"
            )
        self.cfg, self.num_envs, self.device = cfg, num_envs, device
        self.object_names = list(object_names)
        manifest = mf.load_manifest(assets_dir)
        root = Path(assets_dir) if assets_dir is not None else mf.ASSETS_DIR
        unknown = [n for n in object_names if n not in manifest["objects"]]
        if unknown:
            raise ValueError(f"HandObjectScene: objects {unknown} are not in {root / mf.MANIFEST_NAME}")

        def progress(msg):
            if verbose:
                print(f"[scene] {msg}", flush=True)

        # ---- the hands, each in its own builder: drives, and the palm pose in the world (forward kinematics)
        hand_builders, palms = [], []
        for m in cfg.hands:
            rec = get_hand(m.hand)
            b = newton.ModelBuilder()
            SolverMuJoCo.register_custom_attributes(b)
            if m.fixed_base and m.wrist_drive is not None:
                raise ValueError(f"HandObjectScene: hand {m.prefix or m.hand!r} has fixed_base and wrist_drive; a "
                                 "welded root cannot be driven (set one)")  # fmt: skip
            kwargs = {"floating": False} if m.fixed_base else {}
            if m.wrist_drive is not None:
                kwargs["base_joint"] = _wrist_joint(m.wrist_drive)
            if rec.ignore_prims:
                kwargs["ignore_paths"] = list(rec.ignore_prims)
            _load_usd(b, root / manifest["robots"][rec.asset]["usd"], **kwargs)
            if not _is_yaw(m.rot) and _static_planes(b):
                raise ValueError(f"HandObjectScene: hand {m.prefix or m.hand!r} rot={m.rot}: its asset has a floor, so "
                                 "it turns about z only (a unit quaternion (0, 0, z, w))")  # fmt: skip
            if m.wrist_drive is not None:
                _align_wrist(b, m)
            drive = m.drive or rec.drive
            if drive is not None:
                _configure_drives(b, rec, drive)
            arm_drive = m.arm_drive or rec.arm_drive
            if arm_drive is not None:
                _arm_servos(b, arm_drive)
            names = [_leaf(label) for label in b.body_label]
            if m.removed_bodies:
                what = f"hand {m.prefix or rec.name!r} removed_bodies"
                _remove_shapes(b, resolve_links(list(m.removed_bodies), names, what))
            (palm,) = resolve_links([rec.palm], names, f"hand {rec.name!r} palm")
            model = b.finalize(device="cpu")
            state = model.state()
            newton.eval_fk(model, model.joint_q, model.joint_qd, state)
            hand_builders.append((rec, b, names, palm))
            palms.append(_mounted(m, state.body_q.numpy()[palm][:3]))
        self.spawn_pos = palms[0] + np.asarray(cfg.spawn_offset)
        self.floor_z = float(palms[0][2]) - cfg.floor_below_palm
        for m, (_, b, _, _) in zip(cfg.hands, hand_builders):
            _move_floor(b, self.floor_z - m.pos[2])  # an asset with planes turns about z only: they stay level
        own_floor = not any(_static_planes(b) for _, b, _, _ in hand_builders)  # else the scene adds one

        # ---- one world template per object: the hands, the table, then the object as a free body
        templates = []
        self.object_scales = []  # per object: the factor applied to its asset (1 under object_scale="real")
        for name in self.object_names:
            world = newton.ModelBuilder()
            SolverMuJoCo.register_custom_attributes(world)
            for k, (m, (_, b, _, _)) in enumerate(zip(cfg.hands, hand_builders)):
                identity = m.pos == (0.0, 0.0, 0.0) and tuple(m.rot) == (0.0, 0.0, 0.0, 1.0)
                xform = None if identity else wp.transform(wp.vec3(*m.pos), wp.quat(*m.rot))
                first = world.shape_count
                world.add_builder(b, xform=xform, label_prefix=m.prefix or None)
                if len(cfg.hands) > 1:  # each hand in its own group: it meets the object, table and floor, not the
                    # other hands (MuJoCo's 32 contype bits cannot hold two hands' own exclusions and each other)
                    for i in range(first, world.shape_count):
                        if world.shape_collision_group[i] > 0:
                            world.shape_collision_group[i] = 2 + k
            if own_floor:
                world.add_ground_plane(height=self.floor_z)
            if cfg.table is not None:
                t = cfg.table
                hx, hy, hz = t.half_extents
                world.add_shape_box(-1, xform=wp.transform(wp.vec3(*t.center, t.top - hz), wp.quat_identity()), hx=hx,
                                    hy=hy, hz=hz, cfg=newton.ModelBuilder.ShapeConfig(mu=t.friction))  # fmt: skip
            usd = root / manifest["objects"][name]["usd"]
            _load_usd(world, usd, xform=wp.transform(wp.vec3(*self.spawn_pos), wp.quat_identity()))
            scale = 1.0
            if cfg.object_scale == "authors":
                from dexrep_warp.assets.objects import read_bounding_radius

                scale = cfg.object_radius / read_bounding_radius(usd)
            _scale_body(world, world.body_count - 1, scale, cfg.object_friction, cfg.object_mass)
            if len(cfg.hands) > 1 or cfg.negative_object_groups:  # negative groups meet every other group: the
                # object (-1) and the static world (-2)
                for i in range(world.shape_count):
                    body = world.shape_body[i]
                    if world.shape_collision_group[i] > 0 and (body == -1 or body == world.body_count - 1):
                        world.shape_collision_group[i] = -2 if body == -1 else -1
            self.object_scales.append(scale)
            templates.append(world)
        self.bodies_per_world = templates[0].body_count
        self.coords_per_world = templates[0].joint_coord_count
        self.dofs_per_world = templates[0].joint_dof_count
        self.object_body = self.bodies_per_world - 1  # the object is the last body of each world
        for t, name in zip(templates, self.object_names):
            if (t.body_count, t.joint_coord_count, t.joint_dof_count) != (
                self.bodies_per_world,
                self.coords_per_world,
                self.dofs_per_world,
            ):
                raise ValueError(f"HandObjectScene: object {name!r} is not a single free body; re-convert it")

        progress(f"building {num_envs} worlds over {len(object_names)} objects")
        scene = newton.ModelBuilder()
        SolverMuJoCo.register_custom_attributes(scene)
        self.object_of_env = np.arange(num_envs) % len(object_names)
        for e in range(num_envs):
            scene.add_world(templates[self.object_of_env[e]])
            if (e + 1) % 2048 == 0 and e + 1 < num_envs:
                progress(f"  {e + 1} / {num_envs} worlds")
        self.model = scene.finalize(device=device)

        # ---- each hand's slices of a world (hands come first, in mount order, the object last)
        self.hands: list[SceneHand] = []
        body = coord = dof = 0
        for m, (rec, b, names, palm) in zip(cfg.hands, hand_builders):
            nb, nc, nd = b.body_count, b.joint_coord_count, b.joint_dof_count
            self.hands.append(SceneHand(name=m.prefix or rec.name, cfg=rec, bodies=slice(body, body + nb),
                                        coords=slice(coord, coord + nc), dofs=slice(dof, dof + nd),
                                        actuators=slice(0, 0), palm=body + palm, body_names=names))  # fmt: skip
            body, coord, dof = body + nb, coord + nc, dof + nd
        self.hand_dofs, self.hand_coords = dof, coord  # every hand's, before the object's
        self.object_q_start = coord
        gravcomp = self.model.mujoco.gravcomp.numpy().reshape(num_envs, self.bodies_per_world)
        for m, h in zip(cfg.hands, self.hands):
            on = h.cfg.gravity_compensation if m.gravity_compensation is None else m.gravity_compensation
            gravcomp[:, h.bodies] = 1.0 if on else 0.0
        if gravcomp.any():  # before the solver is built: SolverMuJoCo reads it into body_gravcomp
            self.model.mujoco.gravcomp.assign(gravcomp.reshape(-1))

        progress("creating SolverMuJoCo (compiles mujoco_warp kernels on first use)")
        s = cfg.solver
        self.solver = SolverMuJoCo(
            self.model, solver=s.solver, integrator=s.integrator, cone=s.cone, impratio=s.impratio,
            iterations=s.iterations, ls_iterations=s.ls_iterations, njmax=s.njmax, nconmax=s.nconmax,
            enable_multiccd=s.multiccd,
        )  # fmt: skip
        self.state = self.model.state()
        self.control = self.model.control()
        kinds = SolverMuJoCo.ObservableKind
        self.observables = self.solver.observables({kinds.QFRC_ACTUATOR, kinds.BODY_PARENT_F, kinds.OVERFLOW})
        self._overflow_only = self.solver.observables({kinds.OVERFLOW})  # for the substeps before the last
        # overflowing worlds are reset and counted (see SolverCfg.max_overflow_fraction); MuJoCo Warp's in-kernel
        # printf per overflowing world would flood the log of an 8192-env run
        self.solver.mjw_model.opt.warn_overflow = 0
        self._overflow_bits = wp.zeros(num_envs, dtype=wp.int32, device=self.model.device)
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state)

        # ---- actuators: MuJoCo order == Newton DOF order; each reads joint_target_q[actuated coordinate]
        self.actuated_coords = self.solver.mjc_actuator_to_newton_target_q_idx.numpy().astype(np.int64)
        ctrlrange = self.solver.mjw_model.actuator_ctrlrange.numpy().reshape(-1, len(self.actuated_coords), 2)[0]
        self.num_actuators = len(self.actuated_coords)
        self.actuator_joints = [_dof_joint_label(templates[0], int(c)) for c in self.actuated_coords]  # robot0_FFJ2
        for m, h in zip(cfg.hands, self.hands):  # a hand's actuators are those that drive its coordinates
            # (contiguous: MuJoCo's order); a wrist drive adds its six ahead of the record's
            mine = np.flatnonzero((self.actuated_coords >= h.coords.start) & (self.actuated_coords < h.coords.stop))
            h.actuators = slice(int(mine[0]), int(mine[-1]) + 1) if len(mine) else slice(0, 0)
            expected = h.cfg.num_actions + (len(WRIST_JOINTS) if m.wrist_drive is not None else 0)
            if len(mine) != expected or (len(mine) and mine[-1] - mine[0] + 1 != len(mine)):
                raise ValueError(f"HandObjectScene: hand {h.name!r} has {len(mine)} actuators in the model, its record "
                                 f"says {expected}; fix dexrep_warp/hands/{h.cfg.name}.py")  # fmt: skip
        lower = self.model.joint_limit_lower.numpy()[: self.hand_dofs]
        upper = self.model.joint_limit_upper.numpy()[: self.hand_dofs]

        # an actuator without a control range (a wrist drive's servos) acts over its joint's range
        unlimited = ~self.solver.mjw_model.actuator_ctrllimited.numpy().astype(bool)
        ctrlrange = ctrlrange.copy()
        limits = np.stack([self.model.joint_limit_lower.numpy(), self.model.joint_limit_upper.numpy()], 1)
        ctrlrange[unlimited] = limits[self.actuated_coords[unlimited]]

        t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=self.torch_device)  # noqa: E731
        self.actuator_lower, self.actuator_upper = t(ctrlrange[:, 0]), t(ctrlrange[:, 1])
        self.actuated_index = t(self.actuated_coords, torch.long)
        self.hand_lower, self.hand_upper = t(lower), t(upper)
        self.object_id = t(self.object_of_env, torch.int32)

        # ---- zero-copy per-world views
        E = num_envs
        self.joint_q = wp.to_torch(self.state.joint_q).view(E, self.coords_per_world)
        self.joint_qd = wp.to_torch(self.state.joint_qd).view(E, self.dofs_per_world)
        self.body_q = wp.to_torch(self.state.body_q).view(E, self.bodies_per_world, 7)
        self.body_qd = wp.to_torch(self.state.body_qd).view(E, self.bodies_per_world, 6)
        self.joint_target_q = wp.to_torch(self.control.joint_target_q).view(E, self.coords_per_world)
        self.qfrc_actuator = wp.to_torch(self.observables.qfrc_actuator).view(E, self.dofs_per_world)
        self.body_parent_f = wp.to_torch(self.observables.body_parent_f).view(E, self.bodies_per_world, 6)
        self.overflow_bits = wp.to_torch(self._overflow_bits)  # (E,) this control step's, over all substeps
        self._overflow_world_steps = torch.zeros((), dtype=torch.long, device=self.torch_device)
        self.overflowed = torch.zeros(num_envs, dtype=torch.bool, device=self.torch_device)  # set by simulate()
        self.overflowed_count = torch.zeros((), dtype=torch.long, device=self.torch_device)
        self._world_steps = torch.zeros((), dtype=torch.long, device=self.torch_device)  # since the last check
        self.default_joint_q = self.joint_q[0].clone()

        # ---- masked resets: solver.reset wants (worlds + 1,) bools, eval_fk a per-articulation mask
        self._world_mask = torch.zeros(E + 1, dtype=torch.bool, device=self.torch_device)
        self._world_mask_wp = wp.from_torch(self._world_mask, dtype=wp.bool)
        self._art_world = wp.to_torch(self.model.articulation_world).long()
        self._art_mask = torch.zeros(self.model.articulation_count, dtype=torch.bool, device=self.torch_device)
        self._art_mask_wp = wp.from_torch(self._art_mask, dtype=wp.bool)
        self._graph = None
        self._redraw = None
        if cfg.redraw_objects:
            self._init_redraw()  # before the physics graph is captured: it may replace geom_dataid
        self.sim_dt = cfg.control_dt / cfg.substeps
        progress(
            f"{E} worlds: {len(self.hands)} hand(s), {self.bodies_per_world} bodies, {self.dofs_per_world} DOFs, "
            f"{self.num_actuators} actuators, {self.solver.mj_model.ngeom} geoms per world"
        )

    @property
    def torch_device(self) -> torch.device:
        return torch.device(wp.device_to_torch(self.model.device))

    # ------------------------------------------------------------------------------------ stepping
    def set_targets(self, targets: torch.Tensor) -> None:
        """Absolute joint targets (E, num_actuators) for the actuated coordinates."""
        self.joint_target_q[:, self.actuated_index] = targets

    def _simulate(self) -> None:
        self._overflow_bits.zero_()
        opt = self.solver.mjw_model.opt
        for k in range(self.cfg.substeps):
            # The force observations (body_parent_f, qfrc_actuator) are read after the control step only, so
            # MuJoCo's post-constraint RNE that body_parent_f needs (cacc, cfrc_int: outputs, nothing feeds back)
            # runs on the last substep alone. A host-side option, so the CUDA graph holds it once per step.
            last = k == self.cfg.substeps - 1
            observables = self.observables if last else self._overflow_only
            opt.run_rne_postconstraint = last
            self.solver.step(self.state, self.state, self.control, None, self.sim_dt, observables=observables)
            self.state.clear_forces()
            wp.launch(accumulate_overflow, dim=self.num_envs, inputs=[observables.overflow],
                      outputs=[self._overflow_bits], device=self.model.device)  # fmt: skip

    def simulate(self, in_capture: bool = False) -> None:
        """One control step of physics; on the GPU a CUDA graph after the first (eager) call. ``in_capture``: the
        caller is capturing a CUDA graph of its own (ReorientEnvCfg.step_graph), so the launches go into it."""
        if in_capture or not self.model.device.is_cuda:
            self._simulate()
        elif self._graph is None:
            self._simulate()  # warm-up: compiles and loads every kernel outside the capture
            with wp.ScopedCapture(device=self.model.device) as capture:
                self._simulate()
            self._graph = capture.graph
        else:
            wp.capture_launch(self._graph)
        self.overflowed = self.overflow_bits != 0  # (E,) bool: worlds whose physics dropped constraints
        self.overflowed_count = self.overflowed.sum()
        self._overflow_world_steps += self.overflowed_count
        self._world_steps += self.num_envs  # on the device, so that a captured step counts at every replay

    def reset_worlds(self, mask: torch.Tensor) -> None:
        """After writing joint_q / joint_qd / targets of the masked worlds: clear MuJoCo's per-world solver
        state (warm start, applied forces) and refresh their body poses. No host sync."""
        import newton

        # the solver's force outputs of a reset world describe the old state (NaN if it blew up): clear them
        self.qfrc_actuator.copy_(torch.where(mask[:, None], 0.0, self.qfrc_actuator))
        self.body_parent_f.copy_(torch.where(mask[:, None, None], 0.0, self.body_parent_f))
        self._world_mask[:-1] = mask
        self._art_mask.copy_(mask[self._art_world.clamp(min=0)] & (self._art_world >= 0))
        self.solver.reset(self.state, world_mask=self._world_mask_wp, flags=0)
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state, mask=self._art_mask_wp)

    # ------------------------------------------------------------------------ objects re-drawn at reset
    # MuJoCo Warp keeps the mesh catalogue of every object (each is in some world since the round-robin
    # build) and per-world model rows. All worlds hold the same hand, so each per-world row that differs between
    # objects (geoms: mesh id, size, bounds, pose, friction; bodies: mass, inertia, subtree mass, inverse weight;
    # DOFs: inverse weight) is a function of the object alone: a world changes object by taking the rows of a world
    # built with it -- MuJoCo's derived constants included, so no set_const (hundreds of launches) per reset.
    # Newton's body mass arrays follow too (a later notify_model_changed stays consistent); Newton's shape arrays
    # keep the build-time object: fine with MuJoCo's contacts, which this scene uses.
    _REDRAW_BODY_FIELDS = ("body_mass", "body_inv_mass", "body_com", "body_inertia", "body_inv_inertia")

    def _init_redraw(self) -> None:
        m = self.solver.mjw_model
        E, dev = self.num_envs, self.torch_device
        if m.geom_dataid.shape[0] == 1:  # every world has the same meshes: give each world its own row
            m.geom_dataid = wp.array(np.tile(m.geom_dataid.numpy(), (E, 1)), dtype=wp.int32, device=self.model.device)
        first_env_of = [int(np.flatnonzero(self.object_of_env == k)[0]) for k in range(len(self.object_names))]
        donors = torch.as_tensor(first_env_of, device=dev)
        # per-world arrays: (worlds, elements, ...) with the element count their prefix names
        counts = {"geom_": m.ngeom, "body_": m.nbody, "dof_": m.nv, "jnt_": m.njnt, "actuator_": m.nu,
                  "tendon_": m.ntendon, "site_": m.nsite, "eq_": m.neq, "pair_": m.npair, "qpos": m.nq}  # fmt: skip
        copied = ("geom_", "body_", "dof_")
        rows = {}
        for name in sorted(dir(m)):
            arr = getattr(m, name, None)
            prefix = next((p for p in counts if name.startswith(p)), None)
            if prefix is None or not isinstance(arr, wp.array) or arr.ndim < 2 or arr.shape[:2] != (E, counts[prefix]):
                continue
            live = wp.to_torch(arr)
            per_object = live[donors].clone()
            if torch.equal(per_object, per_object[:1].expand_as(per_object)):
                continue  # the same for every object
            if prefix not in copied:
                raise RuntimeError(f"HandObjectScene: mjw_model.{name} differs between objects; cannot re-draw them")
            rows[name] = (live, per_object)
        bodies = torch.arange(E, device=dev) * self.bodies_per_world + self.object_body
        body = {f: wp.to_torch(getattr(self.model, f)) for f in self._REDRAW_BODY_FIELDS}
        self._redraw = {
            "mujoco": rows,  # name -> (live (E, n, ...) view, per-object rows)
            "bodies": bodies,
            "newton": {f: (v, v[bodies[donors]].clone()) for f, v in body.items()},
        }

    def redraw_objects(self, new_object: torch.Tensor) -> None:
        """Give env e the object ``new_object[e]`` (an index into ``object_names``; -1 keeps its object).

        Call it between steps, before writing the envs' new joint state. Device-only (no host sync)."""
        if self._redraw is None:
            raise ValueError("HandObjectScene.redraw_objects: build the scene with SceneCfg(redraw_objects=True)")
        r = self._redraw
        keep = new_object < 0
        k = new_object.clamp(min=0).long()
        for live, per_object in r["mujoco"].values():
            live.copy_(torch.where(keep.view(-1, *([1] * (live.dim() - 1))), live, per_object[k]))
        bodies = r["bodies"]
        for live, per_object in r["newton"].values():
            rows = live[bodies]
            live[bodies] = torch.where(keep.view(-1, *([1] * (rows.dim() - 1))), rows, per_object[k])
        self.object_id.copy_(torch.where(keep, self.object_id, new_object.to(self.object_id.dtype)))

    def check_capacity(self) -> None:
        """Raise if more than ``max_overflow_fraction`` of the world-steps since the last check overflowed a
        contact or constraint buffer (one host read)."""
        s = self.cfg.solver
        overflowed, world_steps = torch.stack([self._overflow_world_steps, self._world_steps]).tolist()
        self._overflow_world_steps.zero_()
        self._world_steps.zero_()
        if overflowed > s.max_overflow_fraction * world_steps:
            raise RuntimeError(
                f"HandObjectScene: contact/constraint capacity exceeded in {overflowed} of {world_steps} world-steps "
                f"(> {s.max_overflow_fraction:g}); raise scene.solver.njmax (now {s.njmax}) or scene.solver.nconmax "
                f"(now {s.nconmax}), e.g. train/run.py --set scene.solver.njmax=300"
            )

"""MJCF -> USD robot converter for Newton: UsdPhysics prims plus the ``mjc:*`` attributes of MuJoCo's USD schema.

Everything is authored from the COMPILED MuJoCo model, not the XML: defaults are resolved, mesh scale is
applied, inertias are computed, and MuJoCo has re-centred each mesh and moved its geom pose to match, so
``mesh_vert`` at the compiled geom pose is the exact geometry. Stage layout (metres, kilograms, Z up)::

    /physicsScene               gravity and mjc:option:* from <option>
    /<robot>                    the defaultPrim
        /<body>                 one flat Xform per body at its qpos0 pose: RigidBodyAPI + MassAPI; a tree
                                root (child of <worldbody>) also gets ArticulationRootAPI
            /<geom>, /<site>    colliders (CollisionAPI + physics material), visuals, sites (MjcSiteAPI)
        /world                  <worldbody>'s own geoms: static colliders
        /joints/<joint>         Revolute / Prismatic / Spherical / Fixed (a free joint is no prim)
        /tendons, /actuators    MjcTendon (fixed tendons), MjcActuator (MuJoCo's compiled gain/bias form)
        /materials              one physics material per friction triple

Load with ``SolverMuJoCo.register_custom_attributes(builder)`` and ``builder.add_usd(path, schema_resolvers=
[SchemaResolverMjc(), SchemaResolverNewton()])``: ``mjc:*`` is only read through ``SchemaResolverMjc``. Prim
names are sanitised (``robot0:hand mount`` -> ``robot0_hand_mount``); each prim made from a MuJoCo element keeps
its compiled index in ``dexrep:mjcf_id`` and, if named, its name in ``dexrep:mjcf_name``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

from dexrep_warp.assets.paths import check_usd_out_path

_G, _J, _O, _T = mujoco.mjtGeom, mujoco.mjtJoint, mujoco.mjtObj, mujoco.mjtTrn
_BODY, _JOINT, _GEOM, _SITE = _O.mjOBJ_BODY, _O.mjOBJ_JOINT, _O.mjOBJ_GEOM, _O.mjOBJ_SITE
_TENDON, _ACTUATOR = _O.mjOBJ_TENDON, _O.mjOBJ_ACTUATOR
_JOINT_TRN = (int(_T.mjTRN_JOINT), int(_T.mjTRN_JOINTINPARENT))  # plain ints: numpy ints fail `in` on enums
_AXES = ("X", "Y", "Z")
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_DEFAULT_SOLREF, _DEFAULT_SOLIMP = (0.02, 1.0), (0.9, 0.95, 0.001, 0.5, 2.0)
_NOT_CONVERTED = ("neq", "nsensor", "nkey", "ncam", "nlight", "nflex", "nskin")  # equality, sensors, ...
_NEWTON_HULL_VERTICES = 64  # Newton's hull limit when mjc:maxhullvert is unauthored (MuJoCo has none)


@dataclass
class RobotReport:
    """What one conversion authored, and what it could not carry over (``warnings``, one line each)."""

    usd_path: str
    bodies: int = 0
    joints: int = 0
    actuators: int = 0
    tendons: int = 0
    colliders: int = 0
    visuals: int = 0
    sites: int = 0
    excluded_pairs: int = 0
    filtered_pairs: int = 0
    warnings: list[str] = field(default_factory=list)


def convert_mjcf(mjcf_path, out_path, *, root_name: str | None = None) -> RobotReport:
    """Convert the robot in ``mjcf_path`` to a USD file at ``out_path`` (.usda text, .usdc / .usd binary).

    ``root_name`` names the robot prim (default: the MJCF model name, else the file name). Raises a one-line
    ValueError for an unreadable MJCF, a bad ``out_path`` or ``root_name``, or a stage that would lose a
    collider or carry an actuator the MJCF does not have.
    """
    out = check_usd_out_path(out_path, "robot.usdc")
    model = _compile(mjcf_path)
    name = model.names[: model.names.index(b"\0")].decode()  # <mujoco model=...>: first in the name buffer
    root = root_name or Tf.MakeValidIdentifier(name if name not in ("", "MuJoCo Model") else Path(mjcf_path).stem)
    if not Tf.IsValidIdentifier(root):
        raise ValueError(f"root_name: {root!r} is not a valid USD prim name (use letters, digits and '_')")
    conv = _Converter(model, root, RobotReport(usd_path=str(out)))
    conv.run()
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out_path: cannot create the folder {out.parent}: {exc.strerror or exc}") from None
    if not conv.stage.GetRootLayer().Export(str(out)):
        raise ValueError(f"out_path: could not write {out}")
    return conv.report


def _compile(mjcf_path) -> mujoco.MjModel:
    path = Path(mjcf_path)
    if not path.is_file():
        raise ValueError(f"mjcf_path: no MJCF file at {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as err:  # MuJoCo's messages span several lines: keep them on one
        text = " ".join(line.strip() for line in str(err).splitlines() if line.strip()) or type(err).__name__
        raise ValueError(f"mjcf_path: MuJoCo cannot compile {path}: {text}") from None


def _token(enum, value) -> str:
    """MuJoCo enum value as the lower-case token of MuJoCo's USD schema: mjGAIN_FIXED -> "fixed"."""
    return enum(int(value)).name.split("_", 1)[1].lower()


def _joint_axis(axis: np.ndarray) -> tuple[str, np.ndarray]:
    """USD joint axis token and the joint-frame rotation (w, x, y, z) that puts that axis on the MJCF ``axis``.

    UsdPhysics joints turn about a frame axis only: +X/+Y/+Z keep an identity frame so the USD reads like the
    MJCF, any other axis becomes the X axis of a rotated frame.
    """
    axis = axis / np.linalg.norm(axis)
    for k, name in enumerate(_AXES):
        if axis[k] > 1.0 - 1e-9:
            return name, _IDENTITY
    if axis[0] < -1.0 + 1e-9:
        return "X", np.array([0.0, 0.0, 0.0, 1.0])  # half turn about Z
    q = np.array([1.0 + axis[0], 0.0, -axis[2], axis[1]])  # shortest arc from +X
    return "X", q / np.linalg.norm(q)


def _mul(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Compose poses a * b, each (pos, quat wxyz)."""
    pos, quat = np.zeros(3), np.zeros(4)
    mujoco.mju_rotVecQuat(pos, np.asarray(b[0], float), np.asarray(a[1], float))
    mujoco.mju_mulQuat(quat, np.asarray(a[1], float), np.asarray(b[1], float))
    return np.asarray(a[0], float) + pos, quat


def _vec3f(v) -> Gf.Vec3f:
    return Gf.Vec3f(*(float(x) for x in v))


def _quatf(q) -> Gf.Quatf:
    return Gf.Quatf(*(float(x) for x in q))


_TYPES = {bool: Sdf.ValueTypeNames.Bool, int: Sdf.ValueTypeNames.Int, float: Sdf.ValueTypeNames.Double}


def _set(prim: Usd.Prim, name: str, value) -> None:
    """A custom attribute typed from the value: bool/int/float, str -> token, list/array -> double[]."""
    if isinstance(value, str):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Token).Set(value)
    elif isinstance(value, (list, tuple, np.ndarray)):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.DoubleArray).Set(Vt.DoubleArray([float(x) for x in value]))
    else:
        value = value.item() if isinstance(value, np.generic) else value
        prim.CreateAttribute(name, _TYPES[type(value)]).Set(value)


def _set_pose(xformable: UsdGeom.Xformable, pos, quat, scale=None) -> None:
    xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*(float(x) for x in pos)))
    xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(*(float(x) for x in quat)))
    if scale is not None:
        xformable.AddScaleOp().Set(_vec3f(scale))


def _ellipsoid_mesh(radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 162-vertex convex triangle mesh of an ellipsoid (USD has no ellipsoid primitive)."""
    from scipy.spatial import ConvexHull

    k = np.arange(162) + 0.5
    z = 1.0 - 2.0 * k / 162
    phi, r = math.pi * (1.0 + 5**0.5) * k, np.sqrt(1.0 - z * z)  # Fibonacci sphere
    verts = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1) * radii
    faces = ConvexHull(verts).simplices
    a, b, c = (verts[faces[:, i]] for i in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a) < 0.0  # every face outwards
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


def _mujoco_filter(m: mujoco.MjModel, g1: int, g2: int, excluded: set[tuple[int, int]]) -> str | None:
    """Why MuJoCo never collides two geoms (explicit <pair>s aside), or None when it does."""
    b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
    w1, w2 = int(m.body_weldid[b1]), int(m.body_weldid[b2])
    filterparent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    wp1, wp2 = int(m.body_weldid[m.body_parentid[w1]]), int(m.body_weldid[m.body_parentid[w2]])
    if w1 == w2 or (filterparent and w1 and w2 and (w1 == wp2 or w2 == wp1)):
        return "welded bodies or their parent"
    if not (m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1]):
        return "contype/conaffinity"
    return "exclude" if (min(b1, b2), max(b1, b2)) in excluded else None


class _Converter:
    """Authors one compiled MjModel onto an in-memory stage; ``run`` does every step in order."""

    def __init__(self, model: mujoco.MjModel, root: str, report: RobotReport):
        self.m, self.report = model, report
        self.root = Sdf.Path("/" + root)
        self.stage = Usd.Stage.CreateInMemory()
        self.taken: dict[Sdf.Path, set[str]] = {self.root: {"joints", "tendons", "actuators", "materials", "world"}}
        self.body_path: dict[int, Sdf.Path] = {0: self.root.AppendChild("world")}
        self.joint_path: dict[int, Sdf.Path] = {}
        self.tendon_path: dict[int, Sdf.Path] = {}
        self.geom_path: dict[int, Sdf.Path] = {}  # colliders only
        self.parent_child: set[tuple[int, int]] = set()  # body pairs whose joint Newton filters
        self.materials: dict[tuple, UsdShade.Material] = {}
        self.filterparent = not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)  # world poses at qpos0 (where Newton's joint coordinates are 0)
        self.xpos, self.xquat = data.xpos.copy(), data.xquat.copy()

    def run(self) -> None:
        for step in (self.scene, self.bodies, self.joints, self.geoms_and_sites, self.filters, self.tendons):
            step()
        self.actuators()
        self.check()

    def warn(self, text: str) -> None:
        self.report.warnings.append(text)

    def label(self, objtype, i: int) -> str:
        """The MJCF name, or e.g. "geom12" for an unnamed element."""
        return mujoco.mj_id2name(self.m, objtype, i) or f"{objtype.name[6:].lower()}{i}"

    def child(self, parent: Sdf.Path, name: str) -> Sdf.Path:
        """A fresh child path of ``parent`` named after the MJCF name (sanitised, made unique)."""
        base = Tf.MakeValidIdentifier(name)
        taken = self.taken.setdefault(parent, set())
        label, k = base, 1
        while label in taken:
            k += 1
            label = f"{base}_{k}"
        taken.add(label)
        return parent.AppendChild(label)

    def define(self, kind, parent: Sdf.Path, objtype, i: int, suffix: str = ""):
        """Define a prim for MuJoCo element ``i`` and record the element it came from."""
        path = self.child(parent, self.label(objtype, i) + suffix)
        schema = self.stage.DefinePrim(path, kind) if isinstance(kind, str) else kind.Define(self.stage, path)
        prim = schema if isinstance(schema, Usd.Prim) else schema.GetPrim()
        if not suffix:
            _set(prim, "dexrep:mjcf_id", int(i))
            if mujoco.mj_id2name(self.m, objtype, i):
                prim.CreateAttribute("dexrep:mjcf_name", Sdf.ValueTypeNames.String).Set(self.label(objtype, i))
        return schema

    # ---- stage, bodies ---------------------------------------------------------------------------------------

    def scene(self) -> None:
        m, stage = self.m, self.stage
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
        scene = UsdPhysics.Scene.Define(stage, "/physicsScene")
        g = float(np.linalg.norm(m.opt.gravity))
        scene.CreateGravityDirectionAttr(_vec3f(m.opt.gravity / g if g > 0 else (0, 0, -1)))
        scene.CreateGravityMagnitudeAttr(g)
        p = scene.GetPrim()
        _set(p, "mjc:compiler:angle", "radian")  # mjc:ref / mjc:springref below are in radians
        _set(p, "mjc:option:timestep", m.opt.timestep)
        # other options only where they differ from MuJoCo's defaults: the compiled model cannot tell an
        # unset option from a default one, and add_mjcf leaves unset options at Newton's defaults (implicitfast)
        default = mujoco.MjOption()
        for key in ("impratio", "iterations", "ls_iterations"):
            if getattr(m.opt, key) != getattr(default, key):
                _set(p, f"mjc:option:{key}", getattr(m.opt, key))
        for key, enum in (("cone", mujoco.mjtCone), ("integrator", mujoco.mjtIntegrator), ("solver", mujoco.mjtSolver)):
            value = getattr(m.opt, key)
            if (key, value) == ("solver", int(mujoco.mjtSolver.mjSOL_PGS)):
                self.warn("option solver=PGS not converted: Newton's MuJoCo solver has no PGS")
            elif value != getattr(default, key):
                _set(p, f"mjc:option:{key}", _token(enum, value))
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, self.root).GetPrim())
        for scope in ("joints", "tendons", "actuators", "materials"):
            UsdGeom.Scope.Define(stage, self.root.AppendChild(scope))
        UsdGeom.Xform.Define(stage, self.body_path[0])

    def bodies(self) -> None:
        """One flat Xform per body, so each collider's nearest rigid-body ancestor is its own body."""
        m = self.m
        colliding = (m.geom_contype | m.geom_conaffinity) > 0
        for b in range(1, m.nbody):
            xf = self.define(UsdGeom.Xform, self.root, _BODY, b)
            _set_pose(xf, self.xpos[b], self.xquat[b])
            prim = xf.GetPrim()
            self.body_path[b] = prim.GetPath()
            UsdPhysics.RigidBodyAPI.Apply(prim)
            if m.body_parentid[b] == 0:
                self.tree_root(b, prim)
            if m.body_mass[b] > 0.0:  # explicit mass properties win over Newton's collider-based estimate
                mass = UsdPhysics.MassAPI.Apply(prim)
                mass.CreateMassAttr(float(m.body_mass[b]))
                mass.CreateCenterOfMassAttr(_vec3f(m.body_ipos[b]))
                mass.CreateDiagonalInertiaAttr(_vec3f(m.body_inertia[b]))
                mass.CreatePrincipalAxesAttr(_quatf(m.body_iquat[b]))
            if m.body_gravcomp[b] != 0.0:
                _set(prim, "mjc:gravcomp", float(m.body_gravcomp[b]))
            if m.body_mass[b] <= 0.0 and np.any(colliding & (m.geom_bodyid == b)):
                self.warn(f"body {self.label(_BODY, b)}: mass 0 in MJCF; Newton will derive one from its colliders")
            if m.body_mocapid[b] >= 0:
                self.warn(f"mocap body {self.label(_BODY, b)}: converted as fixed to the world (USD has no mocap)")
        self.report.bodies = m.nbody - 1

    def tree_root(self, b: int, prim: Usd.Prim) -> None:
        """One articulation per kinematic tree: Newton sorts each articulation into a single-root tree.

        UsdPhysics does not articulate a lone body jointed only to the world, so Newton leaves its joints out of
        every articulation and eval_fk does not move it: say so when such a body has degrees of freedom.
        """
        m = self.m
        if np.count_nonzero(m.body_rootid == b) > 1:
            UsdPhysics.ArticulationRootAPI.Apply(prim)
        elif m.body_jntnum[b] and m.jnt_type[m.body_jntadr[b]] != _J.mjJNT_FREE:
            self.warn(f"body {self.label(_BODY, b)}: jointed to the world alone; Newton will not articulate it")

    # ---- joints ----------------------------------------------------------------------------------------------

    def joints(self) -> None:
        """Hinge -> Revolute, slide -> Prismatic, ball -> Spherical, none -> Fixed, free -> no joint.

        Several MJCF joints in one body become several USD joints between the same two bodies, which Newton
        merges into one D6 joint, as its MJCF importer does.
        """
        m = self.m
        scope = self.root.AppendChild("joints")
        for b in range(1, m.nbody):
            parent, pose = int(m.body_parentid[b]), (m.body_pos[b], m.body_quat[b])  # b in its parent at qpos0
            adr, num = int(m.body_jntadr[b]), int(m.body_jntnum[b])
            if num == 0:
                joint = self.define(UsdPhysics.FixedJoint, scope, _BODY, b, "_fixed")
                self.connect(joint, parent, b, pose, (np.zeros(3), _IDENTITY), welded=True)
                self.report.joints += 1
                continue
            types = [int(t) for t in m.jnt_type[adr : adr + num]]
            if _J.mjJNT_FREE in types:
                continue  # floating base: Newton adds the free joint itself
            if num > 1:
                self.check_multi_joint(b, adr, types)
            for j in range(adr, adr + num):
                self.joint(j, parent, b, pose, scope)

    def connect(self, joint, parent: int, child: int, pose, frame, welded: bool = False) -> None:
        """Bodies and frames of a joint: ``frame`` (pos, quat) in the child, ``pose * frame`` in the parent.

        collisionEnabled=false filters the two bodies, as MuJoCo's filterparent (and welding) does.
        """
        if parent > 0:
            joint.CreateBody0Rel().SetTargets([self.body_path[parent]])
        joint.CreateBody1Rel().SetTargets([self.body_path[child]])
        pos0, rot0 = _mul(pose, frame)
        joint.CreateLocalPos0Attr(_vec3f(pos0))
        joint.CreateLocalRot0Attr(_quatf(rot0))
        joint.CreateLocalPos1Attr(_vec3f(frame[0]))
        joint.CreateLocalRot1Attr(_quatf(frame[1]))
        filtered = welded or self.filterparent
        joint.CreateCollisionEnabledAttr(not filtered)
        if filtered and parent > 0:
            self.parent_child.add((min(parent, child), max(parent, child)))

    def joint(self, j: int, parent: int, b: int, pose, scope: Sdf.Path) -> None:
        m, jtype = self.m, int(self.m.jnt_type[j])
        if jtype == _J.mjJNT_BALL:
            joint = self.define(UsdPhysics.SphericalJoint, scope, _JOINT, j)
            self.connect(joint, parent, b, pose, (m.jnt_pos[j], _IDENTITY))
            if m.jnt_limited[j]:
                self.warn(f"ball joint {self.label(_JOINT, j)}: its cone limit is not converted")
        else:
            hinge = jtype == _J.mjJNT_HINGE
            joint = self.define(UsdPhysics.RevoluteJoint if hinge else UsdPhysics.PrismaticJoint, scope, _JOINT, j)
            axis, rot = _joint_axis(m.jnt_axis[j])
            joint.CreateAxisAttr(axis)
            self.connect(joint, parent, b, pose, (m.jnt_pos[j], rot))
            if m.jnt_limited[j]:
                scale = 180.0 / math.pi if hinge else 1.0  # UsdPhysics revolute limits are in degrees
                joint.CreateLowerLimitAttr(float(m.jnt_range[j, 0]) * scale)
                joint.CreateUpperLimitAttr(float(m.jnt_range[j, 1]) * scale)
        prim, dof, qadr = joint.GetPrim(), int(m.jnt_dofadr[j]), int(m.jnt_qposadr[j])
        self.joint_path[j] = prim.GetPath()
        _set(prim, "mjc:armature", float(m.dof_armature[dof]))
        _set(prim, "mjc:damping", float(m.dof_damping[dof]))  # SI (per rad), unlike newton:damping
        _set(prim, "mjc:frictionloss", float(m.dof_frictionloss[dof]))
        scalar = jtype != _J.mjJNT_BALL
        for key, value in (
            ("stiffness", m.jnt_stiffness[j]),
            ("springref", m.qpos_spring[qadr] if scalar else 0.0),
            ("ref", m.qpos0[qadr] if scalar else 0.0),  # Newton shifts the limits by it, as add_mjcf does
            ("margin", m.jnt_margin[j]),
        ):
            if value != 0.0:
                _set(prim, f"mjc:{key}", float(value))
        if not np.allclose(m.jnt_solref[j], _DEFAULT_SOLREF):
            _set(prim, "mjc:solreflimit", m.jnt_solref[j])
        if not np.allclose(m.jnt_solimp[j], _DEFAULT_SOLIMP):
            _set(prim, "mjc:solimplimit", m.jnt_solimp[j])
        if m.jnt_actgravcomp[j]:
            _set(prim, "mjc:actuatorgravcomp", True)
        if m.jnt_actfrclimited[j]:
            _set(prim, "mjc:actuatorfrclimited", "true")
            _set(prim, "mjc:actuatorfrcrange:min", float(m.jnt_actfrcrange[j, 0]))
            _set(prim, "mjc:actuatorfrcrange:max", float(m.jnt_actfrcrange[j, 1]))
        self.report.joints += 1

    def check_multi_joint(self, b: int, adr: int, types: list[int]) -> None:
        """Newton merges a body's joints into one D6 with linear DOFs first, anchored at the first joint."""
        name = self.label(_BODY, b)
        if _J.mjJNT_BALL in types:
            raise ValueError(f"mjcf_path: body {name} has a ball joint among other joints; Newton cannot merge them")
        first_hinge = types.index(_J.mjJNT_HINGE) if _J.mjJNT_HINGE in types else len(types)
        if _J.mjJNT_SLIDE in types[first_hinge:]:
            self.warn(f"body {name}: a slide joint follows a hinge; Newton orders linear DOFs first (FK differs)")
        if not np.allclose(self.m.jnt_pos[adr : adr + len(types)], self.m.jnt_pos[adr], atol=1e-9):
            self.warn(f"body {name}: its joints have different anchors; Newton's merged D6 uses the first one")

    # ---- geoms, sites, materials ----------------------------------------------------------------------------

    def geoms_and_sites(self) -> None:
        m, big_hulls = self.m, []
        for g in range(m.ngeom):
            collider, gtype = bool(m.geom_contype[g] | m.geom_conaffinity[g]), int(m.geom_type[g])
            if gtype in (_G.mjGEOM_HFIELD, _G.mjGEOM_SDF):
                if collider:
                    raise ValueError(f"mjcf_path: collision geom {self.label(_GEOM, g)} is an hfield/sdf (unsupported)")
                self.warn(f"visual geom {self.label(_GEOM, g)}: hfield/sdf not converted")
                continue
            body = self.body_path[int(m.geom_bodyid[g])]
            shape = self.shape(body, _GEOM, g, gtype, m.geom_size[g], m.geom_pos[g], m.geom_quat[g], m.geom_dataid[g])
            prim = shape.GetPrim()
            _set(prim, "mjc:group", int(m.geom_group[g]))
            rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
            shape.CreateDisplayColorAttr(Vt.Vec3fArray([_vec3f(rgba[:3])]))
            shape.CreateDisplayOpacityAttr(Vt.FloatArray([float(rgba[3])]))
            if not collider:
                self.report.visuals += 1
                continue
            self.collider(g, prim, gtype)
            if gtype == _G.mjGEOM_MESH and m.mesh_graphadr[m.geom_dataid[g]] >= 0:
                hull = int(m.mesh_graph[m.mesh_graphadr[m.geom_dataid[g]]])  # vertex count of MuJoCo's hull
                _set(prim, "mjc:maxhullvert", hull)
                if hull > _NEWTON_HULL_VERTICES:
                    big_hulls.append(f"{self.label(_GEOM, g)} ({hull})")
        if big_hulls:
            self.warn(
                f"mesh colliders whose MuJoCo hull has > {_NEWTON_HULL_VERTICES} vertices: {', '.join(big_hulls)}; "
                f"mjc:maxhullvert keeps the full hull (add_mjcf would cap it at {_NEWTON_HULL_VERTICES})"
            )
        for s in range(m.nsite):
            body = self.body_path[int(m.site_bodyid[s])]
            shape = self.shape(body, _SITE, s, int(m.site_type[s]), m.site_size[s], m.site_pos[s], m.site_quat[s])
            shape.CreatePurposeAttr(UsdGeom.Tokens.guide)
            shape.GetPrim().AddAppliedSchema("MjcSiteAPI")  # Newton loads it as a non-colliding SITE shape
            self.report.sites += 1

    def shape(self, body: Sdf.Path, objtype, i: int, gtype: int, size, pos, quat, mesh: int = -1) -> UsdGeom.Gprim:
        """A UsdGeom prim for a MuJoCo geom/site type, posed in its body frame (the MJCF axis is local Z)."""
        scale, size = None, [float(x) for x in size]
        if gtype == _G.mjGEOM_PLANE:
            geom = self.define(UsdGeom.Plane, body, objtype, i)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateWidthAttr(2.0 * size[0] or 100.0)  # 0 is infinite in MuJoCo
            geom.CreateLengthAttr(2.0 * size[1] or 100.0)
        elif gtype == _G.mjGEOM_SPHERE:
            geom = self.define(UsdGeom.Sphere, body, objtype, i)
            geom.CreateRadiusAttr(size[0])
        elif gtype in (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER):
            geom = self.define(UsdGeom.Capsule if gtype == _G.mjGEOM_CAPSULE else UsdGeom.Cylinder, body, objtype, i)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateRadiusAttr(size[0])
            geom.CreateHeightAttr(2.0 * size[1])  # the cylinder part; MuJoCo's size[1] is its half
        elif gtype == _G.mjGEOM_BOX:
            geom = self.define(UsdGeom.Cube, body, objtype, i)
            geom.CreateSizeAttr(2.0)
            scale = size  # half-extents
        elif gtype in (_G.mjGEOM_MESH, _G.mjGEOM_ELLIPSOID):
            m = self.m
            if gtype == _G.mjGEOM_MESH:
                v0, f0 = int(m.mesh_vertadr[mesh]), int(m.mesh_faceadr[mesh])
                verts = m.mesh_vert[v0 : v0 + m.mesh_vertnum[mesh]]
                faces = m.mesh_face[f0 : f0 + m.mesh_facenum[mesh]]
            else:
                verts, faces = _ellipsoid_mesh(np.asarray(size))
            geom = self.define(UsdGeom.Mesh, body, objtype, i)
            geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(verts, dtype=np.float32)))
            geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
            geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel()))
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # the triangles as they are, not Catmull-Clark
            geom.CreateExtentAttr(Vt.Vec3fArray([_vec3f(verts.min(axis=0)), _vec3f(verts.max(axis=0))]))
        else:
            raise ValueError(f"mjcf_path: {self.label(objtype, i)} has type {gtype}, which is not converted")
        _set_pose(geom, pos, quat, scale)
        return geom

    def collider(self, g: int, prim: Usd.Prim, gtype: int) -> None:
        """CollisionAPI, the geom's contact attributes and a bound physics material."""
        m = self.m
        UsdPhysics.CollisionAPI.Apply(prim)
        self.geom_path[g] = prim.GetPath()
        if m.geom_group[g] >= 3:  # hidden in MuJoCo's viewer by default: keep it out of renders too
            UsdGeom.Imageable(prim).CreatePurposeAttr(UsdGeom.Tokens.guide)
        if gtype in (_G.mjGEOM_MESH, _G.mjGEOM_ELLIPSOID):
            # MuJoCo collides with the convex hull: say so, and keep the mesh itself for renders and other engines
            UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
            if gtype == _G.mjGEOM_ELLIPSOID:
                self.warn(f"ellipsoid geom {self.label(_GEOM, g)}: authored as a 162-vertex convex mesh")
        _set(prim, "mjc:condim", int(m.geom_condim[g]))
        _set(prim, "mjc:contype", int(m.geom_contype[g]))
        _set(prim, "mjc:conaffinity", int(m.geom_conaffinity[g]))
        _set(prim, "mjc:margin", float(m.geom_margin[g]))
        for key, default in (("gap", 0.0), ("solmix", 1.0), ("priority", 0)):
            if getattr(m, f"geom_{key}")[g] != default:
                _set(prim, f"mjc:{key}", getattr(m, f"geom_{key}")[g])
        if not np.allclose(m.geom_solref[g], _DEFAULT_SOLREF):
            prim.CreateAttribute("mjc:solref", Sdf.ValueTypeNames.Double2).Set(Gf.Vec2d(*m.geom_solref[g].tolist()))
        if not np.allclose(m.geom_solimp[g], _DEFAULT_SOLIMP):
            _set(prim, "mjc:solimp", m.geom_solimp[g])
        material = self.material(tuple(float(x) for x in m.geom_friction[g]))
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")
        self.report.colliders += 1

    def material(self, friction: tuple[float, float, float]) -> UsdShade.Material:
        """One physics material per friction triple, static = dynamic = MuJoCo's sliding friction.

        UsdPhysics' staticFriction defaults to 0, which PhysX-style engines read as no stiction at all.
        """
        if friction not in self.materials:
            path = self.root.AppendChild("materials").AppendChild(f"friction{len(self.materials)}")
            mat = UsdShade.Material.Define(self.stage, path)
            api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
            api.CreateStaticFrictionAttr(friction[0])
            api.CreateDynamicFrictionAttr(friction[0])
            api.CreateRestitutionAttr(0.0)
            _set(mat.GetPrim(), "mjc:torsionalfriction", friction[1])
            _set(mat.GetPrim(), "mjc:rollingfriction", friction[2])
            if friction[0] <= 0.0:
                self.warn(f"material {path.name}: MJCF sliding friction is {friction[0]}, contacts are frictionless")
            self.materials[friction] = mat
        return self.materials[friction]

    # ---- collision filtering -----------------------------------------------------------------------------------

    def filters(self) -> None:
        """<exclude> as body FilteredPairsAPI, and every other pair MuJoCo never collides as collider pairs.

        Newton's USD import ignores mjc:contype/conaffinity and filters joint parent/child only, but MuJoCo
        also drops pairs with disjoint masks and pairs across welded bodies: a fingertip body without a joint
        is welded to its distal link, so MuJoCo filters it against the middle link too; Newton would not.
        A <contact><pair> has no USD form: its two geoms are left unfiltered, so they still collide (with
        their own contact parameters, not the pair's).
        """
        m = self.m
        excluded = {tuple(sorted((int(s) >> 16, int(s) & 0xFFFF))) for s in m.exclude_signature}
        for b1, b2 in sorted(excluded):
            if b1 > 0:
                api = UsdPhysics.FilteredPairsAPI.Apply(self.stage.GetPrimAtPath(self.body_path[b1]))
                api.CreateFilteredPairsRel().AddTarget(self.body_path[b2])
        self.report.excluded_pairs = len(excluded)
        explicit = {(min(p), max(p)) for p in zip(m.pair_geom1.tolist(), m.pair_geom2.tolist())}
        geoms, reasons = sorted(self.geom_path), {}
        for i, g1 in enumerate(geoms):
            targets = []
            for g2 in geoms[i + 1 :]:
                b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
                pair = (min(b1, b2), max(b1, b2))
                if b1 == b2 or (pair in excluded and b1 and b2) or pair in self.parent_child:
                    continue  # Newton filters these already
                reason = _mujoco_filter(m, g1, g2, excluded)
                if reason and (g1, g2) not in explicit:
                    targets.append(self.geom_path[g2])
                    reasons[reason] = reasons.get(reason, 0) + 1
            if targets:
                prim = self.stage.GetPrimAtPath(self.geom_path[g1])
                UsdPhysics.FilteredPairsAPI.Apply(prim).CreateFilteredPairsRel().SetTargets(targets)
                self.report.filtered_pairs += len(targets)
        if reasons:  # e.g. a jointless fingertip body and the middle link: MuJoCo filters it, Newton would not
            counts = ", ".join(f"{n} by {why}" for why, n in sorted(reasons.items()))
            self.warn(f"collider pairs MuJoCo never collides, authored as filtered pairs: {counts}")
        if m.npair:
            self.warn(
                f"{m.npair} <contact><pair> entries: their geoms are left unfiltered so they collide, but with the "
                "geoms' condim/friction/solref (USD has no per-pair contact parameters)"
            )

    # ---- tendons, actuators ----------------------------------------------------------------------------------

    def tendons(self) -> None:
        m, scope = self.m, self.root.AppendChild("tendons")
        for t in range(m.ntendon):
            adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
            if np.any(m.wrap_type[adr : adr + num] != int(mujoco.mjtWrap.mjWRAP_JOINT)):
                self.warn(f"spatial tendon {self.label(_TENDON, t)}: not converted")
                continue
            joints = [int(j) for j in m.wrap_objid[adr : adr + num]]
            merged = [self.label(_JOINT, j) for j in joints if m.body_jntnum[m.jnt_bodyid[j]] > 1]
            if merged:
                self.warn(f"tendon {self.label(_TENDON, t)}: {merged} are merged into a D6 by Newton; may not resolve")
            prim = self.define("MjcTendon", scope, _TENDON, t)
            unique = list(dict.fromkeys(joints))  # a relationship drops repeated targets; the indices keep them
            _set(prim, "mjc:type", "fixed")
            prim.CreateRelationship("mjc:path").SetTargets([self.joint_path[j] for j in unique])
            indices = Vt.IntArray([unique.index(j) for j in joints])
            prim.CreateAttribute("mjc:path:indices", Sdf.ValueTypeNames.IntArray).Set(indices)
            _set(prim, "mjc:path:coef", m.wrap_prm[adr : adr + num])
            _set(prim, "mjc:limited", "true" if m.tendon_limited[t] else "false")
            if m.tendon_limited[t]:
                _set(prim, "mjc:range:min", float(m.tendon_range[t, 0]))
                _set(prim, "mjc:range:max", float(m.tendon_range[t, 1]))
            for key in ("stiffness", "damping", "frictionloss", "armature", "margin"):
                value = float(getattr(m, f"tendon_{key}")[t])
                if value != 0.0:
                    _set(prim, f"mjc:{key}", value)
            self.tendon_path[t] = prim.GetPath()
            self.report.tendons += 1

    def actuators(self) -> None:
        """MjcActuator with compiled gains; ctrlLimited/forceLimited stay unauthored ("auto"), as add_mjcf has them."""
        m, scope = self.m, self.root.AppendChild("actuators")
        for a in range(m.nu):
            trn, target = int(m.actuator_trntype[a]), int(m.actuator_trnid[a, 0])
            if trn in _JOINT_TRN and target in self.joint_path:
                target_path = self.joint_path[target]
            elif trn == _T.mjTRN_TENDON and target in self.tendon_path:
                target_path = self.tendon_path[target]
            else:
                self.warn(f"actuator {self.label(_ACTUATOR, a)}: transmission {_T(trn).name} not converted")
                continue
            prim = self.define("MjcActuator", scope, _ACTUATOR, a)
            prim.CreateRelationship("mjc:target").SetTargets([target_path])
            _set(prim, "mjc:gainPrm", m.actuator_gainprm[a])
            _set(prim, "mjc:biasPrm", m.actuator_biasprm[a])
            _set(prim, "mjc:gainType", _token(mujoco.mjtGain, m.actuator_gaintype[a]))
            _set(prim, "mjc:biasType", _token(mujoco.mjtBias, m.actuator_biastype[a]))
            if m.actuator_dyntype[a] != 0:
                _set(prim, "mjc:dynType", _token(mujoco.mjtDyn, m.actuator_dyntype[a]))
                _set(prim, "mjc:dynPrm", m.actuator_dynprm[a])
            if not np.allclose(m.actuator_gear[a], [1, 0, 0, 0, 0, 0]):
                _set(prim, "mjc:gear", m.actuator_gear[a])
            for key, limited, rng in (
                ("ctrlRange", m.actuator_ctrllimited[a], m.actuator_ctrlrange[a]),
                ("forceRange", m.actuator_forcelimited[a], m.actuator_forcerange[a]),
                ("actRange", m.actuator_actlimited[a], m.actuator_actrange[a]),
            ):
                if limited:  # an unauthored range reads (0, 0): unlimited under "auto"
                    _set(prim, f"mjc:{key}:min", float(rng[0]))
                    _set(prim, f"mjc:{key}:max", float(rng[1]))
            self.report.actuators += 1

    # ---- pitfall checks ----------------------------------------------------------------------------------------

    def check(self) -> None:
        """Checks of the authored stage: no lost collider, no zero static friction, no phantom actuator."""
        m = self.m
        prims = list(Usd.PrimRange(self.stage.GetPrimAtPath(self.root)))
        colliders = [p for p in prims if p.HasAPI(UsdPhysics.CollisionAPI)]
        expected = int(np.count_nonzero(m.geom_contype | m.geom_conaffinity))
        if len(colliders) != expected:
            raise ValueError(f"mjcf_path: {expected} collision geoms in the MJCF but {len(colliders)} in the USD")
        for p in colliders:
            mat, _ = UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial("physics")
            if not mat or not UsdPhysics.MaterialAPI(mat.GetPrim()).GetStaticFrictionAttr().HasAuthoredValue():
                raise ValueError(f"mjcf_path: collider {p.GetPath()} has no physics material with static friction")
        actuated = {int(m.actuator_trnid[a, 0]) for a in range(m.nu) if int(m.actuator_trntype[a]) in _JOINT_TRN}
        joint_of = {path: j for j, path in self.joint_path.items()}
        for p in prims:
            if p.GetTypeName() == "MjcActuator":
                target = p.GetRelationship("mjc:target").GetTargets()[0]
                if target in joint_of and joint_of[target] not in actuated:
                    raise ValueError(f"mjcf_path: phantom actuator {p.GetPath()} on unactuated joint {target.name}")
        for a in np.flatnonzero(m.actuator_trntype == int(_T.mjTRN_TENDON)):
            t = int(m.actuator_trnid[a, 0])
            actuated.update(int(j) for j in m.wrap_objid[m.tendon_adr[t] : m.tendon_adr[t] + m.tendon_num[t]])
        passive = [self.label(_JOINT, j) for j in self.joint_path if j not in actuated]
        if passive:
            self.warn(f"joints without an actuator in the MJCF (none authored): {', '.join(passive)}")
        self.warn("MJCF has no joint velocity limits; none authored (Newton applies its default)")
        counts = [f"{key}={getattr(m, key)}" for key in _NOT_CONVERTED if getattr(m, key)]
        if counts:
            self.warn(f"not converted: {', '.join(counts)}")

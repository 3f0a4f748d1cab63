"""MJCF -> USD robot converter for Newton: UsdPhysics prims plus the ``mjc:*`` attributes of MuJoCo's USD schema.

Everything is authored from the COMPILED MuJoCo model, not the XML: defaults and childclasses are resolved,
mesh scale is applied, inertias are computed and MuJoCo has re-centred each mesh on its own frame and moved
the geom pose to match, so ``mesh_vert`` at the compiled geom pose is the exact geometry.

Layout of the stage (metres, kilograms, Z up, ``defaultPrim`` = the robot)::

    /physicsScene                       gravity and mjc:option:* from <option>
    /<robot>                            ArticulationRootAPI
        /<body>                         one flat Xform per body at its qpos0 world pose: RigidBodyAPI + MassAPI
            /<geom>, /<site>            colliders (CollisionAPI, purpose guide when MJCF group >= 3), visuals, sites
        /world                          geoms of <worldbody> itself (static colliders, no rigid body)
        /joints/<joint>                 Revolute / Prismatic / Spherical / Fixed (a free joint is no prim)
        /tendons/<tendon>               MjcTendon (fixed tendons)
        /actuators/<actuator>           MjcActuator (MuJoCo's compiled gain/bias form)
        /materials/<material>           physics materials, one per distinct friction triple

Load it with ``SolverMuJoCo.register_custom_attributes(builder)`` and
``builder.add_usd(path, schema_resolvers=[SchemaResolverMjc(), SchemaResolverNewton()])``: the ``mjc:*``
attributes (armature, damping, condim, tendons, actuators, ...) are only read through ``SchemaResolverMjc``.
Each prim made from a MuJoCo element carries ``dexrep:mjcf_id`` (its compiled index) and, when the element
is named, ``dexrep:mjcf_name`` (prim names are sanitised, e.g. ``robot0:hand mount`` -> ``robot0_hand_mount``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

_G, _J, _O = mujoco.mjtGeom, mujoco.mjtJoint, mujoco.mjtObj
_BODY, _JOINT, _GEOM, _SITE = _O.mjOBJ_BODY, _O.mjOBJ_JOINT, _O.mjOBJ_GEOM, _O.mjOBJ_SITE
_TENDON, _ACTUATOR = _O.mjOBJ_TENDON, _O.mjOBJ_ACTUATOR
_JOINT_TRN = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))  # ints: numpy ints fail `in`
_AXES = ("X", "Y", "Z")
_DEFAULT_SOLREF = (0.02, 1.0)
_DEFAULT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
# Newton's collision hull keeps at most this many vertices unless mjc:maxhullvert says otherwise.
_NEWTON_HULL_VERTICES = 64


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
    """Convert the robot in ``mjcf_path`` to a USD file at ``out_path`` (.usda text, .usdc/.usd binary).

    ``root_name`` names the robot prim; by default the MJCF model name (or the file name). Raises a one-line
    ValueError for an unreadable MJCF, a bad ``out_path`` or ``root_name``, or a stage that would lose a
    collider or invent an actuator.
    """
    model = _compile(mjcf_path)
    out = Path(out_path)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"out_path: {out} must end in .usda, .usdc or .usd")
    root = root_name or Tf.MakeValidIdentifier(_model_name(model, Path(mjcf_path)))
    if not Tf.IsValidIdentifier(root):
        raise ValueError(f"root_name: {root!r} is not a valid USD prim name (letters, digits, '_')")
    report = RobotReport(usd_path=str(out))
    conv = _Converter(model, root, report)
    conv.run()
    out.parent.mkdir(parents=True, exist_ok=True)
    if not conv.stage.GetRootLayer().Export(str(out)):
        raise ValueError(f"out_path: could not write {out}")
    return report


def _compile(mjcf_path) -> mujoco.MjModel:
    path = Path(mjcf_path)
    if not path.is_file():
        raise ValueError(f"mjcf_path: no MJCF file at {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as err:  # MuJoCo raises ValueError with a multi-line message
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"mjcf_path: MuJoCo cannot compile {path}: {first}") from None


def _model_name(model: mujoco.MjModel, path: Path) -> str:
    """The <mujoco model=...> name (first entry of MuJoCo's name buffer), or the file stem if unset."""
    name = model.names[: model.names.index(b"\0")].decode()
    return name if name and name != "MuJoCo Model" else path.stem


def _quat_from_x(axis: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) turning +X onto ``axis`` (unit vector)."""
    d = float(axis[0])
    if d < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])  # half turn about Z
    q = np.array([1.0 + d, 0.0, -axis[2], axis[1]])
    return q / np.linalg.norm(q)


def _joint_axis(axis: np.ndarray) -> tuple[str, np.ndarray]:
    """USD joint axis token and the joint-frame rotation that puts that axis on the MJCF ``axis``.

    An axis along +X/+Y/+Z keeps an identity frame so the USD reads like the MJCF; any other axis becomes X
    of a rotated frame, because UsdPhysics joints can only turn about a frame axis.
    """
    for k, name in enumerate(_AXES):
        if axis[k] > 1.0 - 1e-9:
            return name, np.array([1.0, 0.0, 0.0, 0.0])
    return "X", _quat_from_x(axis)


def _mul(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Compose poses a * b, each (pos, quat wxyz)."""
    pos, quat = np.zeros(3), np.zeros(4)
    mujoco.mju_rotVecQuat(pos, np.asarray(b[0], float), np.asarray(a[1], float))
    mujoco.mju_mulQuat(quat, np.asarray(a[1], float), np.asarray(b[1], float))
    return np.asarray(a[0], float) + pos, quat


def _vec3f(v) -> Gf.Vec3f:
    return Gf.Vec3f(*(float(x) for x in v))


def _quatf(q) -> Gf.Quatf:
    return Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _set(prim: Usd.Prim, name: str, value, type_name=Sdf.ValueTypeNames.Double) -> None:
    prim.CreateAttribute(name, type_name).Set(value)


def _set_pose(xformable: UsdGeom.Xformable, pos, quat, scale=None) -> None:
    xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*(float(x) for x in pos)))
    xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(*(float(x) for x in quat)))
    if scale is not None:
        xformable.AddScaleOp().Set(_vec3f(scale))


def _ellipsoid_mesh(radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 162-vertex convex triangle mesh of an ellipsoid (USD has no ellipsoid primitive)."""
    from scipy.spatial import ConvexHull

    n = 162
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (1.0 + 5**0.5) * k
    r = np.sqrt(1.0 - z * z)
    verts = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1) * radii
    faces = ConvexHull(verts).simplices
    a, b, c = (verts[faces[:, i]] for i in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a) < 0.0  # make every face point outwards
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


class _Converter:
    """Authors one compiled MjModel onto an in-memory stage; ``run`` does every step in order."""

    def __init__(self, model: mujoco.MjModel, root: str, report: RobotReport):
        self.m, self.report = model, report
        self.root = Sdf.Path("/" + root)
        self.stage = Usd.Stage.CreateInMemory()
        self.taken: dict[Sdf.Path, set[str]] = {}
        self.body_path: dict[int, Sdf.Path] = {}
        self.joint_path: dict[int, Sdf.Path] = {}
        self.tendon_path: dict[int, Sdf.Path] = {}
        self.geom_path: dict[int, Sdf.Path] = {}
        self.joint_parent_child: set[tuple[int, int]] = set()
        self.materials: dict[tuple, UsdShade.Material] = {}
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)  # world poses at qpos0, where every joint coordinate is 0 (or ref)
        self.xpos, self.xquat = data.xpos.copy(), data.xquat.copy()

    def warn(self, text: str) -> None:
        self.report.warnings.append(text)

    def name(self, objtype, i: int) -> str:
        return mujoco.mj_id2name(self.m, objtype, i) or ""

    def child(self, parent: Sdf.Path, name: str, fallback: str) -> Sdf.Path:
        """A fresh child path of ``parent`` named after the MJCF name (sanitised, made unique)."""
        base = Tf.MakeValidIdentifier(name or fallback)
        taken = self.taken.setdefault(parent, set())
        label, k = base, 1
        while label in taken:
            k += 1
            label = f"{base}_{k}"
        taken.add(label)
        return parent.AppendChild(label)

    def tag(self, prim: Usd.Prim, objtype, i: int) -> None:
        """Record the MuJoCo element a prim came from, so names survive sanitising."""
        _set(prim, "dexrep:mjcf_id", int(i), Sdf.ValueTypeNames.Int)
        name = self.name(objtype, i)
        if name:
            _set(prim, "dexrep:mjcf_name", name, Sdf.ValueTypeNames.String)

    def run(self) -> None:
        self.scene()
        self.bodies()
        self.joints()
        self.geoms_and_sites()
        self.filters()
        self.tendons()
        self.actuators()
        self.check()

    # ---- stage, bodies -------------------------------------------------------------------------------------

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
        _set(p, "mjc:compiler:angle", "radian", Sdf.ValueTypeNames.Token)  # mjc:ref / springref below are rad
        _set(p, "mjc:option:timestep", float(m.opt.timestep))
        _set(p, "mjc:option:impratio", float(m.opt.impratio))
        _set(p, "mjc:option:iterations", int(m.opt.iterations), Sdf.ValueTypeNames.Int)
        _set(p, "mjc:option:ls_iterations", int(m.opt.ls_iterations), Sdf.ValueTypeNames.Int)
        for key, enum in (("cone", mujoco.mjtCone), ("integrator", mujoco.mjtIntegrator)):
            token = enum(int(getattr(m.opt, key))).name.split("_", 1)[1].lower()
            _set(p, f"mjc:option:{key}", token, Sdf.ValueTypeNames.Token)
        if int(m.opt.solver) != int(mujoco.mjtSolver.mjSOL_PGS):  # Newton's MuJoCo solver has no PGS
            token = mujoco.mjtSolver(int(m.opt.solver)).name.split("_", 1)[1].lower()
            _set(p, "mjc:option:solver", token, Sdf.ValueTypeNames.Token)
        robot = UsdGeom.Xform.Define(stage, self.root)
        stage.SetDefaultPrim(robot.GetPrim())
        for scope in ("joints", "tendons", "actuators", "materials"):
            UsdGeom.Scope.Define(stage, self.root.AppendChild(scope))
        self.taken[self.root] = {"joints", "tendons", "actuators", "materials", "world"}

    def bodies(self) -> None:
        """One flat Xform per body: flat so each collider's nearest rigid-body ancestor is its own body."""
        m = self.m
        self.body_path[0] = self.root.AppendChild("world")
        UsdGeom.Xform.Define(self.stage, self.body_path[0])
        for b in range(1, m.nbody):
            path = self.child(self.root, self.name(_BODY, b), f"body{b}")
            xf = UsdGeom.Xform.Define(self.stage, path)
            _set_pose(xf, self.xpos[b], self.xquat[b])
            prim = xf.GetPrim()
            self.tag(prim, _BODY, b)
            UsdPhysics.RigidBodyAPI.Apply(prim)
            if m.body_parentid[b] == 0:
                self.tree_root(b, prim)
            if m.body_mass[b] > 0.0:  # explicit mass properties win over Newton's collider-based estimate
                mass = UsdPhysics.MassAPI.Apply(prim)
                mass.CreateMassAttr(float(m.body_mass[b]))
                mass.CreateCenterOfMassAttr(_vec3f(m.body_ipos[b]))
                mass.CreateDiagonalInertiaAttr(_vec3f(m.body_inertia[b]))
                mass.CreatePrincipalAxesAttr(_quatf(m.body_iquat[b]))
            elif np.any((m.geom_bodyid == b) & ((m.geom_contype | m.geom_conaffinity) > 0)):
                self.warn(f"body {self.name(_BODY, b) or b}: mass 0 in MJCF; Newton will derive one from its colliders")
            if m.body_mocapid[b] >= 0:
                self.warn(f"mocap body {self.name(_BODY, b) or b}: converted as fixed to the world (USD has no mocap)")
            self.body_path[b] = path
        self.report.bodies = m.nbody - 1

    def tree_root(self, b: int, prim: Usd.Prim) -> None:
        """One articulation per kinematic tree (Newton sorts each into a single-root tree).

        UsdPhysics does not articulate a lone body jointed only to the world, so Newton leaves such joints out
        of every articulation and eval_fk does not move that body: say so when it has degrees of freedom.
        """
        m = self.m
        if np.count_nonzero(m.body_rootid == b) > 1:
            UsdPhysics.ArticulationRootAPI.Apply(prim)
        elif m.body_jntnum[b] and m.jnt_type[m.body_jntadr[b]] != _J.mjJNT_FREE:
            self.warn(f"body {self.name(_BODY, b) or b}: jointed to the world alone; Newton will not articulate it")

    # ---- joints ----------------------------------------------------------------------------------------------

    def joints(self) -> None:
        """Hinge -> Revolute, slide -> Prismatic, ball -> Spherical, none -> Fixed, free -> no joint.

        Several MJCF joints in one body become several USD joints between the same two bodies, which Newton
        merges back into one D6 joint, as its MJCF importer does.
        """
        m = self.m
        scope = self.root.AppendChild("joints")
        for b in range(1, m.nbody):
            parent = int(m.body_parentid[b])
            body_pose = (m.body_pos[b], m.body_quat[b])  # child frame in the parent frame at qpos0
            adr, num = int(m.body_jntadr[b]), int(m.body_jntnum[b])
            if num == 0:
                path = self.child(scope, self.name(_BODY, b) + "_fixed", f"body{b}_fixed")
                joint = UsdPhysics.FixedJoint.Define(self.stage, path)
                self.connect(joint, parent, b, body_pose, (np.zeros(3), np.array([1.0, 0, 0, 0])))
                self.report.joints += 1
                continue
            types = [int(m.jnt_type[j]) for j in range(adr, adr + num)]
            if _J.mjJNT_FREE in types:
                continue  # a floating base: Newton adds the free joint itself
            if num > 1:
                self.check_multi_joint(b, adr, num, types)
            for j in range(adr, adr + num):
                self.joint(j, parent, b, body_pose, scope)

    def connect(self, joint: UsdPhysics.Joint, parent: int, child: int, body_pose, frame) -> None:
        """body0/body1 and the joint frame: ``frame`` in the child, ``body_pose * frame`` in the parent."""
        if parent > 0:
            joint.CreateBody0Rel().SetTargets([self.body_path[parent]])
            self.joint_parent_child.add((min(parent, child), max(parent, child)))
        joint.CreateBody1Rel().SetTargets([self.body_path[child]])
        pos0, rot0 = _mul(body_pose, frame)
        joint.CreateLocalPos0Attr(_vec3f(pos0))
        joint.CreateLocalRot0Attr(_quatf(rot0))
        joint.CreateLocalPos1Attr(_vec3f(frame[0]))
        joint.CreateLocalRot1Attr(_quatf(frame[1]))
        joint.CreateCollisionEnabledAttr(False)  # parent and child never collide, as in MuJoCo

    def joint(self, j: int, parent: int, b: int, body_pose, scope: Sdf.Path) -> None:
        m = self.m
        jtype = int(m.jnt_type[j])
        path = self.child(scope, self.name(_JOINT, j), f"joint{j}")
        self.joint_path[j] = path
        if jtype == _J.mjJNT_BALL:
            joint = UsdPhysics.SphericalJoint.Define(self.stage, path)
            self.connect(joint, parent, b, body_pose, (m.jnt_pos[j], np.array([1.0, 0, 0, 0])))
            if m.jnt_limited[j]:
                self.warn(f"ball joint {self.name(_JOINT, j) or j}: its cone limit is not converted")
        else:
            revolute = jtype == _J.mjJNT_HINGE
            kind = UsdPhysics.RevoluteJoint if revolute else UsdPhysics.PrismaticJoint
            joint = kind.Define(self.stage, path)
            axis, rot = _joint_axis(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
            joint.CreateAxisAttr(axis)
            self.connect(joint, parent, b, body_pose, (m.jnt_pos[j], rot))
            if m.jnt_limited[j]:
                lo, hi = (float(x) for x in m.jnt_range[j])
                scale = 180.0 / math.pi if revolute else 1.0  # UsdPhysics revolute limits are degrees
                joint.CreateLowerLimitAttr(lo * scale)
                joint.CreateUpperLimitAttr(hi * scale)
        prim = joint.GetPrim()
        self.tag(prim, _JOINT, j)
        dof = int(m.jnt_dofadr[j])
        _set(prim, "mjc:armature", float(m.dof_armature[dof]))
        _set(prim, "mjc:damping", float(m.dof_damping[dof]))  # SI (per rad), unlike newton:damping
        _set(prim, "mjc:frictionloss", float(m.dof_frictionloss[dof]))
        optional = {
            "mjc:stiffness": (m.jnt_stiffness[j], 0.0),
            "mjc:springref": (m.qpos_spring[m.jnt_qposadr[j]] if jtype in (2, 3) else 0.0, 0.0),
            "mjc:ref": (m.qpos0[m.jnt_qposadr[j]] if jtype in (2, 3) else 0.0, 0.0),
            "mjc:margin": (m.jnt_margin[j], 0.0),
        }
        for key, (value, default) in optional.items():
            if not np.isclose(value, default):
                _set(prim, key, float(value))
        if not np.allclose(m.jnt_solref[j], _DEFAULT_SOLREF):
            _set(prim, "mjc:solreflimit", Vt.DoubleArray(m.jnt_solref[j].tolist()), Sdf.ValueTypeNames.DoubleArray)
        if not np.allclose(m.jnt_solimp[j], _DEFAULT_SOLIMP):
            _set(prim, "mjc:solimplimit", Vt.DoubleArray(m.jnt_solimp[j].tolist()), Sdf.ValueTypeNames.DoubleArray)
        if m.jnt_actfrclimited[j]:
            _set(prim, "mjc:actuatorfrclimited", "true", Sdf.ValueTypeNames.Token)
            _set(prim, "mjc:actuatorfrcrange:min", float(m.jnt_actfrcrange[j, 0]))
            _set(prim, "mjc:actuatorfrcrange:max", float(m.jnt_actfrcrange[j, 1]))
        self.report.joints += 1

    def check_multi_joint(self, b: int, adr: int, num: int, types: list[int]) -> None:
        """Newton merges a multi-joint body into one D6 with linear DOFs first and one anchor."""
        name = self.name(_BODY, b) or str(b)
        if _J.mjJNT_BALL in types:
            raise ValueError(f"mjcf_path: body {name} mixes a ball joint with other joints; Newton cannot merge that")
        first_hinge = types.index(_J.mjJNT_HINGE) if _J.mjJNT_HINGE in types else num
        if _J.mjJNT_SLIDE in types[first_hinge:]:
            self.warn(f"body {name}: a slide joint follows a hinge; Newton orders linear DOFs first (FK differs)")
        if not np.allclose(self.m.jnt_pos[adr : adr + num], self.m.jnt_pos[adr], atol=1e-9):
            self.warn(f"body {name}: its joints have different anchors; Newton's merged D6 uses the first one")

    # ---- geoms, sites, materials ----------------------------------------------------------------------------

    def geoms_and_sites(self) -> None:
        m = self.m
        big_hulls = []
        for g in range(m.ngeom):
            collider = bool(m.geom_contype[g] | m.geom_conaffinity[g])
            gtype, name = int(m.geom_type[g]), self.name(_GEOM, g)
            if gtype in (_G.mjGEOM_HFIELD, _G.mjGEOM_SDF):
                if collider:
                    raise ValueError(f"mjcf_path: collision geom {name or g} is an hfield/sdf, which is not converted")
                self.warn(f"visual geom {name or g}: hfield/sdf not converted")
                continue
            path = self.child(self.body_path[int(m.geom_bodyid[g])], name, f"geom{g}")
            prim = self.shape(path, gtype, m.geom_size[g], m.geom_pos[g], m.geom_quat[g], int(m.geom_dataid[g]))
            self.tag(prim, _GEOM, g)
            _set(prim, "mjc:group", int(m.geom_group[g]), Sdf.ValueTypeNames.Int)
            rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
            gprim = UsdGeom.Gprim(prim)
            gprim.CreateDisplayColorAttr(Vt.Vec3fArray([_vec3f(rgba[:3])]))
            gprim.CreateDisplayOpacityAttr(Vt.FloatArray([float(rgba[3])]))
            if not collider:
                self.report.visuals += 1
                continue
            self.collider(g, prim, gtype)
            self.geom_path[g] = path
            if gtype == _G.mjGEOM_MESH and m.mesh_graphadr[m.geom_dataid[g]] >= 0:
                hull_verts = int(m.mesh_graph[m.mesh_graphadr[m.geom_dataid[g]]])
                _set(prim, "mjc:maxhullvert", hull_verts, Sdf.ValueTypeNames.Int)
                if hull_verts > _NEWTON_HULL_VERTICES:
                    big_hulls.append(f"{name or g} ({hull_verts})")
        if big_hulls:
            self.warn(
                f"mesh colliders whose MuJoCo hull has > {_NEWTON_HULL_VERTICES} vertices: {', '.join(big_hulls)}; "
                "mjc:maxhullvert keeps MuJoCo's full hull (Newton's add_mjcf would cap it at 64)"
            )
        for s in range(m.nsite):
            path = self.child(self.body_path[int(m.site_bodyid[s])], self.name(_SITE, s), f"site{s}")
            prim = self.shape(path, int(m.site_type[s]), m.site_size[s], m.site_pos[s], m.site_quat[s], -1)
            self.tag(prim, _SITE, s)
            UsdGeom.Imageable(prim).CreatePurposeAttr(UsdGeom.Tokens.guide)
            prim.AddAppliedSchema("MjcSiteAPI")  # Newton loads it as a non-colliding SITE shape
            self.report.sites += 1

    def shape(self, path: Sdf.Path, gtype: int, size, pos, quat, mesh: int) -> Usd.Prim:
        """A UsdGeom prim for a MuJoCo geom/site type, posed in its body frame (MJCF axis = local Z)."""
        stage, scale = self.stage, None
        if gtype == _G.mjGEOM_PLANE:
            geom = UsdGeom.Plane.Define(stage, path)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateWidthAttr(2.0 * float(size[0]) or 100.0)  # 0 = infinite in MuJoCo
            geom.CreateLengthAttr(2.0 * float(size[1]) or 100.0)
        elif gtype == _G.mjGEOM_SPHERE:
            geom = UsdGeom.Sphere.Define(stage, path)
            geom.CreateRadiusAttr(float(size[0]))
        elif gtype in (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER):
            geom = (UsdGeom.Capsule if gtype == _G.mjGEOM_CAPSULE else UsdGeom.Cylinder).Define(stage, path)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateRadiusAttr(float(size[0]))
            geom.CreateHeightAttr(2.0 * float(size[1]))  # cylinder part only, MuJoCo size[1] is its half
        elif gtype == _G.mjGEOM_BOX:
            geom = UsdGeom.Cube.Define(stage, path)
            geom.CreateSizeAttr(2.0)
            scale = size  # half-extents
        elif gtype in (_G.mjGEOM_MESH, _G.mjGEOM_ELLIPSOID):
            if gtype == _G.mjGEOM_MESH:
                m = self.m
                v0, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
                f0, nf = int(m.mesh_faceadr[mesh]), int(m.mesh_facenum[mesh])
                verts, faces = m.mesh_vert[v0 : v0 + nv], m.mesh_face[f0 : f0 + nf]
            else:
                verts, faces = _ellipsoid_mesh(np.asarray(size, float))
            geom = UsdGeom.Mesh.Define(stage, path)
            geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(verts, dtype=np.float32)))
            geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
            geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, dtype=np.int32).ravel()))
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # triangles as they are, not Catmull-Clark
            geom.CreateExtentAttr(Vt.Vec3fArray([_vec3f(verts.min(axis=0)), _vec3f(verts.max(axis=0))]))
        else:
            raise ValueError(f"mjcf_path: geom/site type {gtype} at {path} is not supported")
        _set_pose(geom, pos, quat, scale)
        return geom.GetPrim()

    def collider(self, g: int, prim: Usd.Prim, gtype: int) -> None:
        """CollisionAPI, the contact attributes of the geom and a bound physics material."""
        m = self.m
        UsdPhysics.CollisionAPI.Apply(prim)
        if m.geom_group[g] >= 3:  # hidden in MuJoCo's viewer by default: keep it out of renders too
            UsdGeom.Imageable(prim).CreatePurposeAttr(UsdGeom.Tokens.guide)
        if gtype in (_G.mjGEOM_MESH, _G.mjGEOM_ELLIPSOID):
            # MuJoCo collides with a mesh's convex hull; the mesh itself is kept for rendering and other engines
            UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
            if gtype == _G.mjGEOM_ELLIPSOID:
                self.warn(f"ellipsoid geom {self.name(_GEOM, g) or g}: authored as a 162-vertex convex mesh")
        _set(prim, "mjc:condim", int(m.geom_condim[g]), Sdf.ValueTypeNames.Int)
        _set(prim, "mjc:contype", int(m.geom_contype[g]), Sdf.ValueTypeNames.Int)
        _set(prim, "mjc:conaffinity", int(m.geom_conaffinity[g]), Sdf.ValueTypeNames.Int)
        _set(prim, "mjc:margin", float(m.geom_margin[g]))
        if m.geom_gap[g] != 0.0:
            _set(prim, "mjc:gap", float(m.geom_gap[g]))
        if m.geom_priority[g] != 0:
            _set(prim, "mjc:priority", int(m.geom_priority[g]), Sdf.ValueTypeNames.Int)
        if m.geom_solmix[g] != 1.0:
            _set(prim, "mjc:solmix", float(m.geom_solmix[g]))
        if not np.allclose(m.geom_solref[g], _DEFAULT_SOLREF):
            _set(prim, "mjc:solref", Gf.Vec2d(*m.geom_solref[g].tolist()), Sdf.ValueTypeNames.Double2)
        if not np.allclose(m.geom_solimp[g], _DEFAULT_SOLIMP):
            _set(prim, "mjc:solimp", Vt.DoubleArray(m.geom_solimp[g].tolist()), Sdf.ValueTypeNames.DoubleArray)
        material = self.material(tuple(float(x) for x in m.geom_friction[g]))
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")
        self.report.colliders += 1

    def material(self, friction: tuple[float, float, float]) -> UsdShade.Material:
        """One physics material per friction triple: static = dynamic = sliding friction.

        UsdPhysics' staticFriction defaults to 0, which PhysX-style engines read as "no stiction": author it.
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
                self.warn(f"material {path.name}: MJCF sliding friction is {friction[0]}, contacts will be frictionless")
            self.materials[friction] = mat
        return self.materials[friction]

    # ---- collision filtering ----------------------------------------------------------------------------------

    def filters(self) -> None:
        """<exclude> as body FilteredPairsAPI, and every other pair MuJoCo never collides as collider pairs.

        Newton's USD importer ignores mjc:contype/conaffinity and filters only joint parent/child, while
        MuJoCo also drops pairs with incompatible masks and pairs across welded bodies (a fingertip body
        without a joint is welded to its distal link, and so filtered against the middle link too).
        """
        m = self.m
        excluded = {(int(s) >> 16, int(s) & 0xFFFF) for s in m.exclude_signature}
        excluded = {(min(p), max(p)) for p in excluded}
        for b1, b2 in sorted(excluded):
            if b1 > 0:
                api = UsdPhysics.FilteredPairsAPI.Apply(self.stage.GetPrimAtPath(self.body_path[b1]))
                api.CreateFilteredPairsRel().AddTarget(self.body_path[b2])
        self.report.excluded_pairs = len(excluded)
        geoms = sorted(self.geom_path)
        welded = 0
        for i, g1 in enumerate(geoms):
            targets = []
            for g2 in geoms[i + 1 :]:
                b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
                pair = (min(b1, b2), max(b1, b2))
                if b1 == b2 or (pair in excluded and pair[0] > 0) or pair in self.joint_parent_child:
                    continue  # Newton filters these already
                if not _mujoco_collides(m, g1, g2, excluded):
                    targets.append(self.geom_path[g2])
                    welded += bool(m.body_weldid[b1] != b1 or m.body_weldid[b2] != b2)
            if targets:
                prim = self.stage.GetPrimAtPath(self.geom_path[g1])
                UsdPhysics.FilteredPairsAPI.Apply(prim).CreateFilteredPairsRel().SetTargets(targets)
                self.report.filtered_pairs += len(targets)
        if welded:
            self.warn(f"{welded} collider pairs on welded (jointless) bodies filtered explicitly, as MuJoCo does")
        if m.npair:
            self.warn(f"{m.npair} <contact><pair> entries not converted (Newton's USD import has no form for them)")

    # ---- tendons, actuators ---------------------------------------------------------------------------------

    def tendons(self) -> None:
        m = self.m
        scope = self.root.AppendChild("tendons")
        for t in range(m.ntendon):
            adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
            name = self.name(_TENDON, t)
            if np.any(m.wrap_type[adr : adr + num] != int(mujoco.mjtWrap.mjWRAP_JOINT)):
                self.warn(f"spatial tendon {name or t}: not converted")
                continue
            joints = [int(j) for j in m.wrap_objid[adr : adr + num]]
            merged = [self.name(_JOINT, j) for j in joints if m.body_jntnum[m.jnt_bodyid[j]] > 1]
            if merged:
                self.warn(f"tendon {name or t}: joints {merged} are merged into a D6 in Newton; it may not resolve")
            path = self.child(scope, name, f"tendon{t}")
            prim = self.stage.DefinePrim(path, "MjcTendon")
            self.tag(prim, _TENDON, t)
            unique = list(dict.fromkeys(joints))  # relationships drop repeated targets; indices keep them
            _set(prim, "mjc:type", "fixed", Sdf.ValueTypeNames.Token)
            prim.CreateRelationship("mjc:path").SetTargets([self.joint_path[j] for j in unique])
            indices = Vt.IntArray([unique.index(j) for j in joints])
            _set(prim, "mjc:path:indices", indices, Sdf.ValueTypeNames.IntArray)
            coef = Vt.DoubleArray([float(c) for c in m.wrap_prm[adr : adr + num]])
            _set(prim, "mjc:path:coef", coef, Sdf.ValueTypeNames.DoubleArray)
            _set(prim, "mjc:limited", "true" if m.tendon_limited[t] else "false", Sdf.ValueTypeNames.Token)
            if m.tendon_limited[t]:
                _set(prim, "mjc:range:min", float(m.tendon_range[t, 0]))
                _set(prim, "mjc:range:max", float(m.tendon_range[t, 1]))
            for key, value in (
                ("stiffness", m.tendon_stiffness[t]),
                ("damping", m.tendon_damping[t]),
                ("frictionloss", m.tendon_frictionloss[t]),
                ("armature", m.tendon_armature[t]),
                ("margin", m.tendon_margin[t]),
            ):
                if value != 0.0:
                    _set(prim, f"mjc:{key}", float(value))
            self.tendon_path[t] = path
            self.report.tendons += 1

    def actuators(self) -> None:
        """MjcActuator in compiled form; ctrlLimited/forceLimited stay unauthored ("auto"), as add_mjcf leaves them."""
        m = self.m
        scope = self.root.AppendChild("actuators")
        for a in range(m.nu):
            name = self.name(_ACTUATOR, a)
            trn, target = int(m.actuator_trntype[a]), int(m.actuator_trnid[a, 0])
            if trn in _JOINT_TRN and target in self.joint_path:
                target_path = self.joint_path[target]
            elif trn == mujoco.mjtTrn.mjTRN_TENDON and target in self.tendon_path:
                target_path = self.tendon_path[target]
            else:
                self.warn(f"actuator {name or a}: transmission {mujoco.mjtTrn(trn).name} not converted")
                continue
            path = self.child(scope, name, f"actuator{a}")
            prim = self.stage.DefinePrim(path, "MjcActuator")
            self.tag(prim, _ACTUATOR, a)
            prim.CreateRelationship("mjc:target").SetTargets([target_path])
            _set(prim, "mjc:gainPrm", Vt.DoubleArray(m.actuator_gainprm[a].tolist()), Sdf.ValueTypeNames.DoubleArray)
            _set(prim, "mjc:biasPrm", Vt.DoubleArray(m.actuator_biasprm[a].tolist()), Sdf.ValueTypeNames.DoubleArray)
            for key, enum, value, default in (
                ("gainType", mujoco.mjtGain, m.actuator_gaintype[a], None),
                ("biasType", mujoco.mjtBias, m.actuator_biastype[a], None),
                ("dynType", mujoco.mjtDyn, m.actuator_dyntype[a], 0),
            ):
                if value != default:
                    token = enum(int(value)).name.split("_", 1)[1].lower()
                    _set(prim, f"mjc:{key}", token, Sdf.ValueTypeNames.Token)
            if m.actuator_dyntype[a] != 0:
                _set(prim, "mjc:dynPrm", Vt.DoubleArray(m.actuator_dynprm[a].tolist()), Sdf.ValueTypeNames.DoubleArray)
            if not np.allclose(m.actuator_gear[a], [1, 0, 0, 0, 0, 0]):
                _set(prim, "mjc:gear", Vt.DoubleArray(m.actuator_gear[a].tolist()), Sdf.ValueTypeNames.DoubleArray)
            for key, limited, rng in (
                ("ctrlRange", m.actuator_ctrllimited[a], m.actuator_ctrlrange[a]),
                ("forceRange", m.actuator_forcelimited[a], m.actuator_forcerange[a]),
                ("actRange", m.actuator_actlimited[a], m.actuator_actrange[a]),
            ):
                if limited:  # an unauthored range reads as (0, 0): unlimited under "auto"
                    _set(prim, f"mjc:{key}:min", float(rng[0]))
                    _set(prim, f"mjc:{key}:max", float(rng[1]))
            self.report.actuators += 1

    # ---- pitfall checks ---------------------------------------------------------------------------------------

    def check(self) -> None:
        """Checks on the authored stage: no lost collider, no phantom actuator, no zero static friction."""
        m, stage = self.m, self.stage
        prims = list(Usd.PrimRange(stage.GetPrimAtPath(self.root)))
        n_mjcf = int(np.count_nonzero((m.geom_contype | m.geom_conaffinity) > 0))
        n_usd = sum(p.HasAPI(UsdPhysics.CollisionAPI) for p in prims)
        if n_usd != n_mjcf:
            raise ValueError(f"mjcf_path: {n_mjcf} collision geoms in MJCF but {n_usd} collision prims in USD")
        for p in prims:
            if p.HasAPI(UsdPhysics.CollisionAPI):
                mat, _ = UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial("physics")
                api = UsdPhysics.MaterialAPI(mat.GetPrim()) if mat else None
                if api is None or not api.GetStaticFrictionAttr().HasAuthoredValue():
                    raise ValueError(f"mjcf_path: collider {p.GetPath()} has no physics material with static friction")
        actuated = {int(m.actuator_trnid[a, 0]) for a in range(m.nu) if int(m.actuator_trntype[a]) in _JOINT_TRN}
        path_to_joint = {path: j for j, path in self.joint_path.items()}
        for p in prims:
            if p.GetTypeName() == "MjcActuator":
                target = p.GetRelationship("mjc:target").GetTargets()[0]
                if target in path_to_joint and path_to_joint[target] not in actuated:
                    raise ValueError(f"mjcf_path: phantom actuator {p.GetPath()} on unactuated joint {target.name}")
        for a in range(m.nu):
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON:
                t = int(m.actuator_trnid[a, 0])
                actuated.update(int(j) for j in m.wrap_objid[m.tendon_adr[t] : m.tendon_adr[t] + m.tendon_num[t]])
        passive = [self.name(_JOINT, j) or str(j) for j in self.joint_path if j not in actuated]
        if passive:
            self.warn(f"joints without an actuator in MJCF (none authored in USD): {', '.join(passive)}")
        self.warn("MJCF has no joint velocity limits; none authored (Newton applies its default)")
        skipped = {
            "equality constraints": m.neq,
            "sensors": m.nsensor,
            "keyframes": m.nkey,
            "cameras": m.ncam,
            "lights": m.nlight,
            "flexes": m.nflex,
            "skins": m.nskin,
        }
        missing = [f"{n} {what}" for what, n in skipped.items() if n]
        if missing:
            self.warn(f"not converted: {', '.join(missing)}")


def _mujoco_collides(m: mujoco.MjModel, g1: int, g2: int, excluded: set[tuple[int, int]]) -> bool:
    """MuJoCo's own filter for a geom pair (explicit <pair>s aside): weld bodies, filterparent, masks, excludes."""
    b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
    w1, w2 = int(m.body_weldid[b1]), int(m.body_weldid[b2])
    if w1 == w2:
        return False
    filterparent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    wp1, wp2 = int(m.body_weldid[m.body_parentid[w1]]), int(m.body_weldid[m.body_parentid[w2]])
    if filterparent and w1 and w2 and (w1 == wp2 or w2 == wp1):
        return False
    if not (m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1]):
        return False
    return (min(b1, b2), max(b1, b2)) not in excluded

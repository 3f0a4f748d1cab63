"""Mesh (STL/OBJ) -> USD rigid object for Newton: visual mesh, CoACD collision parts, mass, friction and the
2048-point surface cloud that DexRep reads.

Layout of one converted object ``<name>.usda``::

    /<name>                 Xform, RigidBodyAPI + MassAPI, customData: source, licence, scale, category, ...
                            (the name made a valid identifier: "012_strawberry" -> "_012_strawberry")
    /<name>/visual          Mesh (decimated), no collision
    /<name>/collision/part_k  Mesh per convex part, CollisionAPI + MeshCollisionAPI(convexHull), purpose guide
    /<name>/surface_points  Points with a vertex "normals" primvar (object frame), purpose guide: the DexRep cloud
    /<name>/physics_material  UsdShade.Material with PhysicsMaterialAPI

The object frame is the source mesh's frame shifted so that the bounding-box centre is the origin (YCB
meshes have their origin outside the object; a centred frame makes spawn poses meaningful).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from dexrep_warp.assets.paths import check_usd_out_path
from dexrep_warp.clouds import sample_surface

MAX_EXTENT_M = 1.0  # anything larger is a unit mix-up (millimetres) for a hand-held object
COACD_DEFAULTS = {"threshold": 0.08, "max_convex_hull": 16, "preprocess_resolution": 30, "seed": 0}


def _hull_volume(closed: trimesh.Trimesh | None, mesh: trimesh.Trimesh) -> float | None:
    """Volume of ``closed`` if given, else of ``mesh``'s convex hull; None where that is (about) zero: a sheet,
    a line or a point, for which qhull raises or trimesh returns a flat hull."""
    from scipy.spatial import QhullError

    try:
        with np.errstate(divide="ignore", invalid="ignore"):  # trimesh's centre of mass of a flat hull: 0 / 0
            volume = float(abs((closed if closed is not None else mesh.convex_hull).volume))
    except QhullError:
        return None
    return volume if volume > 1e-9 * float(mesh.extents.max()) ** 3 else None


_CLI_FLAGS = {"mass": "--mass", "density": "--density", "friction": "--friction", "scale": "--scale"}


def _check_number(arg: str, value, *, zero_ok: bool = False, unit: str = "") -> float:
    """``value`` as a finite float > 0 (>= 0 with ``zero_ok``), else a one-line ValueError naming the argument
    and its ``dexrep-usd object`` flag: a negative or NaN mass would reach the USD and Newton would replace it."""
    shown = repr(value.item() if isinstance(value, np.generic) else value)
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if isinstance(value, bool) or not np.isfinite(number) or number < 0.0 or (number == 0.0 and not zero_ok):
        bound = ">= 0" if zero_ok else "> 0"
        raise ValueError(f"{arg} (CLI {_CLI_FLAGS[arg]}) must be a finite number {bound}{unit}, got {shown}")
    return number


@dataclass
class ObjectReport:
    """What a conversion produced and measured (also stored in the manifest)."""

    name: str
    usd: str
    extents: list[float]
    watertight: bool
    volume: float  # m^3, of the mesh if watertight, else of its convex hull
    mass: float
    num_collision_parts: int
    collision_volume_ratio: float  # sum of part volumes / reference volume
    cloud_max_distance: float  # max distance of the cloud to the mesh surface (m)
    visual_faces: int
    source: dict = field(default_factory=dict)


def load_mesh(path: str | os.PathLike, scale: float = 1.0) -> trimesh.Trimesh:
    """One trimesh from a mesh file (multi-part files are concatenated), with one-line errors."""
    scale = _check_number("scale", scale)
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"mesh file not found: {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except ImportError as exc:
        kind = path.suffix[1:].upper() or "mesh"
        if path.suffix.lower() in (".stl", ".obj"):  # junk that is no binary STL is decoded as text, and
            # trimesh's text decoder imports charset_normalizer, which may be absent: the file is the problem
            raise ValueError(f"cannot read mesh {path}: not a valid {kind} file (corrupt or not a mesh)") from None
        raise ValueError(
            f"cannot read mesh {path}: trimesh needs the Python module {exc.name!r} for {kind} files "
            "(install it, or convert the mesh to STL or OBJ)"
        ) from None
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"cannot read mesh {path}: {exc}".splitlines()[0]) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh {path} has no faces")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"mesh {path} has non-finite vertices")
    if scale != 1.0:
        mesh.apply_scale(scale)
    if mesh.extents.max() > MAX_EXTENT_M:
        raise ValueError(
            f"mesh {path} is {mesh.extents.max():.3g} units across: larger than {MAX_EXTENT_M} m, so probably not in "
            "metres; pass scale=0.001 (CLI: --scale 0.001) for millimetres"
        )
    return mesh


ICOSPHERE_SUBDIVISIONS = 3  # 642 vertices, 1280 faces: face centres at most 0.45 % (of the semi-axes) inside


def geom_mesh(mjcf_path: str | os.PathLike, geom: str,
              subdivisions: int = ICOSPHERE_SUBDIVISIONS) -> tuple[trimesh.Trimesh, dict]:  # fmt: skip
    """A triangle mesh of the primitive geom ``geom`` of an MJCF file, in its body's frame, and the geom's parameters
    as MuJoCo compiles them (defaults and includes resolved).

    Ellipsoids (USD has no ellipsoid primitive): an icosphere scaled to the semi-axes, so every vertex lies on the
    ellipsoid, the six axis points among them (the bounding box is the ellipsoid's); posed by the geom's pos and quat.
    """
    import mujoco

    path = Path(mjcf_path)
    if not path.is_file():
        raise ValueError(f"MJCF file not found: {path}")
    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ValueError(f"cannot compile {path}: {exc}".splitlines()[0]) from None
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
    if g < 0:
        raise ValueError(f"{path} has no geom named {geom!r}")
    kind = mujoco.mjtGeom(int(m.geom_type[g])).name.removeprefix("mjGEOM_").lower()
    if kind != "ellipsoid":
        raise ValueError(f"geom {geom!r} of {path} is a {kind}; only ellipsoid geoms are meshed")
    size, pos, quat = (np.asarray(a[g], dtype=np.float64) for a in (m.geom_size, m.geom_pos, m.geom_quat))
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh.apply_transform(np.diag([*size, 1.0]))
    pose = trimesh.transformations.quaternion_matrix(quat)  # MuJoCo's (w, x, y, z), as trimesh's
    pose[:3, 3] = pos
    mesh.apply_transform(pose)
    params = {"name": geom, "type": kind, "size": size.tolist(), "pos": pos.tolist(), "quat": quat.tolist(),
              "mesh": f"icosphere, {subdivisions} subdivisions ({len(mesh.vertices)} vertices)"}  # fmt: skip
    return mesh, params


def mesh_hash(mesh: trimesh.Trimesh, params: dict) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()[:20]


def convex_parts(mesh: trimesh.Trimesh, cache_dir: Path | None, **coacd_kwargs) -> list[trimesh.Trimesh]:
    """CoACD convex decomposition, cached on disk by mesh and parameter hash (it takes seconds per mesh)."""
    import coacd

    params = {**COACD_DEFAULTS, **coacd_kwargs}
    cache = None
    if cache_dir is not None:
        cache = Path(cache_dir) / f"{mesh_hash(mesh, params)}.npz"
        if cache.is_file():
            data = np.load(cache)
            n = int(data["num_parts"])
            return [trimesh.Trimesh(data[f"v{k}"], data[f"f{k}"], process=False) for k in range(n)]
    coacd.set_log_level("error")
    try:
        result = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), **params)
    except Exception as exc:
        raise ValueError(f"CoACD rejected the mesh ({exc}); repair it (e.g. trimesh.repair) or pass parts") from None
    parts = [trimesh.Trimesh(np.asarray(v), np.asarray(f), process=False) for v, f in result]
    if not parts:
        raise ValueError("CoACD returned no convex parts")
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"v{k}": p.vertices for k, p in enumerate(parts)} | {f"f{k}": p.faces for k, p in enumerate(parts)}
        np.savez_compressed(cache, num_parts=len(parts), **arrays)
    return parts


def convert_object(
    mesh_path: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    name: str | None = None,
    source: dict | None = None,
    category: str = "",
    scale: float = 1.0,
    mass: float | None = None,
    density: float = 500.0,
    friction: float = 1.0,
    num_points: int = 2048,
    seed: int = 0,
    visual_faces: int = 2000,
    parts: list[trimesh.Trimesh] | None = None,
    cache_dir: str | os.PathLike | None = None,
    coacd_options: dict | None = None,
    full_hulls: bool = False,
) -> ObjectReport:
    """Convert one mesh into a Newton-ready rigid-object USD.

    mass: total mass in kg (the paper uses 0.5 kg for grasping); None uses ``density`` (kg/m^3).
    parts: convex collision parts in the mesh's frame (e.g. shipped with the source); None runs CoACD with
        COACD_DEFAULTS updated by ``coacd_options`` (its run time varies a lot from mesh to mesh).
    full_hulls: author each part's hull vertex count as ``mjc:maxhullvert``, so that MuJoCo collides with the whole
        hull; unauthored, Newton caps it at 64 vertices (fine for CoACD parts, coarse for a smooth shape: the egg).
    """
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

    out_path = check_usd_out_path(out_path, "object.usdc")
    if mass is not None:
        mass = _check_number("mass", mass, unit=" kg")
    density = _check_number("density", density, unit=" kg/m^3")
    friction = _check_number("friction", friction, zero_ok=True)
    if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)) or num_points < 1:
        shown = repr(num_points.item() if isinstance(num_points, np.generic) else num_points)
        raise ValueError(f"num_points (CLI --points) must be a whole number >= 1 (points in the cloud), got {shown}")
    mesh = load_mesh(mesh_path, scale)
    name = name or Path(mesh_path).stem
    offset = -0.5 * (mesh.bounds[0] + mesh.bounds[1])
    mesh.apply_translation(offset)
    watertight = bool(mesh.is_watertight)
    volume = _hull_volume(mesh if watertight else None, mesh)
    if volume is None:  # a sheet would become a massless body (mass = density * 0) or a qhull traceback
        raise ValueError(f"mesh {mesh_path} encloses no volume (flat or degenerate): a rigid object needs a 3-D mesh")
    if parts is None:
        parts = convex_parts(mesh, Path(cache_dir) if cache_dir else None, **(coacd_options or {}))
    else:
        parts = [p.copy() for p in parts]
        for p in parts:
            if scale != 1.0:
                p.apply_scale(scale)
            p.apply_translation(offset)

    # the simulator collides with each part's hull: volumes and inertia come from the hulls, computed once
    props = []
    for k, p in enumerate(parts):
        if _hull_volume(None, p) is None:
            raise ValueError(f"parts[{k}] encloses no volume (flat or degenerate): pass 3-D convex parts")
        props.append(p.convex_hull)
    part_volumes = np.array([abs(h.volume) for h in props])
    total_mass = float(mass) if mass is not None else density * volume
    # inertia from the convex parts at uniform density
    com = sum(p.center_mass * v for p, v in zip(props, part_volumes)) / part_volumes.sum()
    inertia = np.zeros((3, 3))
    for p, v in zip(props, part_volumes):
        m_k = total_mass * v / part_volumes.sum()
        d = p.center_mass - com
        inertia += p.moment_inertia / p.mass * m_k + m_k * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    principal, axes = np.linalg.eigh(inertia)  # inertia = axes @ diag(principal) @ axes.T
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    qx, qy, qz, qw = Rotation.from_matrix(axes).as_quat()

    points, normals = sample_surface(mesh, num_points, seed=seed)
    _, cloud_dist, _ = trimesh.proximity.closest_point(mesh, points)
    visual = mesh.simplify_quadric_decimation(face_count=visual_faces) if len(mesh.faces) > visual_faces else mesh

    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out_path: cannot create the folder {out_path.parent}: {exc.strerror or exc}") from None
    stage = Usd.Stage.CreateNew(str(out_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    prim_name = Tf.MakeValidIdentifier(name)  # "012_strawberry" -> "_012_strawberry"
    root = UsdGeom.Xform.Define(stage, f"/{prim_name}")
    stage.SetDefaultPrim(root.GetPrim())
    UsdPhysics.RigidBodyAPI.Apply(root.GetPrim())
    mass_api = UsdPhysics.MassAPI.Apply(root.GetPrim())
    mass_api.CreateMassAttr(total_mass)
    mass_api.CreateCenterOfMassAttr(Gf.Vec3f(*com))
    mass_api.CreateDiagonalInertiaAttr(Gf.Vec3f(*principal))
    mass_api.CreatePrincipalAxesAttr(Gf.Quatf(float(qw), float(qx), float(qy), float(qz)))

    def add_mesh(path, m, purpose=None):
        g = UsdGeom.Mesh.Define(stage, path)
        g.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(m.vertices, dtype=np.float32)))
        g.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(m.faces), 3, dtype=np.int32)))
        g.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(m.faces, dtype=np.int32).reshape(-1)))
        g.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        if purpose:
            g.CreatePurposeAttr(purpose)
        return g

    add_mesh(f"/{prim_name}/visual", visual)
    material = UsdShade.Material.Define(stage, f"/{prim_name}/physics_material")
    mat_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    # static = dynamic: importers that read only one of them must not see zero static friction
    mat_api.CreateStaticFrictionAttr(friction)
    mat_api.CreateDynamicFrictionAttr(friction)
    mat_api.CreateRestitutionAttr(0.0)
    UsdGeom.Scope.Define(stage, f"/{prim_name}/collision")
    for k, part in enumerate(parts):
        g = add_mesh(f"/{prim_name}/collision/part_{k}", part, purpose=UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(g.GetPrim())
        UsdPhysics.MeshCollisionAPI.Apply(g.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
        if full_hulls:
            g.GetPrim().CreateAttribute("mjc:maxhullvert", Sdf.ValueTypeNames.Int).Set(len(props[k].vertices))
        UsdShade.MaterialBindingAPI.Apply(g.GetPrim()).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")
    cloud = UsdGeom.Points.Define(stage, f"/{prim_name}/surface_points")
    cloud.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    normals_pv = UsdGeom.PrimvarsAPI(cloud).CreatePrimvar(
        "normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.vertex
    )
    normals_pv.Set(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
    cloud.CreateWidthsAttr(Vt.FloatArray([0.002]))
    cloud.CreatePurposeAttr(UsdGeom.Tokens.guide)

    report = ObjectReport(
        name=name,
        usd=out_path.name,
        extents=[round(float(x), 6) for x in mesh.extents],
        watertight=watertight,
        volume=volume,
        mass=total_mass,
        num_collision_parts=len(parts),
        collision_volume_ratio=float(part_volumes.sum() / volume),
        cloud_max_distance=float(cloud_dist.max()),
        visual_faces=int(len(visual.faces)),
        source=dict(source or {}, category=category, scale=scale, origin_offset=[float(x) for x in offset]),
    )
    root.GetPrim().SetCustomDataByKey("dexrep", json.dumps(asdict(report)))
    stage.GetRootLayer().Save()
    return report


def read_surface_points(usd_path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The DexRep cloud (points, normals) stored in a converted object, in its object frame."""
    from pxr import Usd, UsdGeom

    usd_path = Path(usd_path)
    if not usd_path.is_file():
        raise ValueError(f"object USD not found: {usd_path}; run `dexrep-usd build-all` to regenerate assets_usd/")
    stage = Usd.Stage.Open(str(usd_path))
    prim = stage.GetDefaultPrim()
    pts = UsdGeom.Points(stage.GetPrimAtPath(prim.GetPath().AppendChild("surface_points")))
    if not pts:
        raise ValueError(f"{usd_path} has no surface_points prim; it was not made by dexrep_warp.assets.objects")
    normals = UsdGeom.PrimvarsAPI(pts).GetPrimvar("normals").Get()
    return np.asarray(pts.GetPointsAttr().Get(), dtype=np.float64), np.asarray(normals, dtype=np.float64)


def read_bounding_radius(usd_path: str | os.PathLike) -> float:
    """The largest distance of a converted object's visual-mesh vertices from its frame origin (m)."""
    from pxr import Usd, UsdGeom

    usd_path = Path(usd_path)
    if not usd_path.is_file():
        raise ValueError(f"object USD not found: {usd_path}; run `dexrep-usd build-all` to regenerate assets_usd/")
    stage = Usd.Stage.Open(str(usd_path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(stage.GetDefaultPrim().GetPath().AppendChild("visual")))
    if not mesh:
        raise ValueError(f"{usd_path} has no visual mesh; it was not made by dexrep_warp.assets.objects")
    return float(np.linalg.norm(np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64), axis=1).max())

"""A retargeted grasp beside the human one: one frame of a demo drawn twice by MuJoCo's renderer (headless: EGL, or
``MUJOCO_GL=osmesa``, as tasks/render.py),
the MyoHand of the source clip (myosuite's ``myohand_tabletop.xml`` at the clip's qpos) and the Adroit
(``adroit_relocate.xml`` at the demo's joints), each with the object's mesh at its pose in that world.

    image = grasp_picture(load_demo("logs/demos/apple.npz"))            # (H, 2W, 3) uint8, the lift frame
    imageio.imwrite("apple.png", image)

Each world is drawn as it is: the clip's (the MyoHand on its mount) and the demo's (the Adroit on its arm, the scene
turned by the placement's yaw and moved by the table shift), so the camera turns with the placement to show both
hands from the same side of the object.
"""

from __future__ import annotations

import numpy as np

from dexrep_warp.demos import myodm
from dexrep_warp.demos.retarget import adroit_xml

_OBJECT_RGBA = (0.93, 0.55, 0.18, 1.0)


def _with_object(xml, vertices: np.ndarray, faces: np.ndarray, hide_geoms: tuple[str, ...] = ()):
    """The model of ``xml`` with a mocap body carrying the mesh (its own frame: ``vertices``); ``hide_geoms`` are
    drawn transparent (adroit_relocate.xml's own ball object)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(xml))
    # scale 1: adroit_assets.xml's default class scales meshes by 1e-3 (its files are in mm)
    spec.add_mesh(name="demo_object_mesh", uservert=vertices.astype(np.float32).ravel().tolist(),
                  userface=faces.astype(np.int32).ravel().tolist(), scale=[1.0, 1.0, 1.0])  # fmt: skip
    body = spec.worldbody.add_body(name="demo_object", mocap=True)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="demo_object_mesh", contype=0, conaffinity=0,
                  rgba=list(_OBJECT_RGBA), group=0)  # fmt: skip
    model = spec.compile()
    for name in hide_geoms:
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g >= 0:
            model.geom_rgba[g, 3] = 0.0
    return model


def _render(model, qpos: dict[int, float] | np.ndarray, object_pose: np.ndarray, azimuth: float, size: int,
            distance: float, elevation: float) -> np.ndarray:  # fmt: skip
    """(size, size, 3) uint8: ``model`` at ``qpos`` (the first entries, or {address: value}), the object's mocap body
    at ``object_pose`` (position, quaternion (w, x, y, z)), seen from a free camera on the object."""
    import mujoco

    from dexrep_warp.tasks.render import gl_context

    data = mujoco.MjData(model)
    if isinstance(qpos, dict):
        for adr, value in qpos.items():
            data.qpos[adr] = value
    else:
        data.qpos[: len(qpos)] = qpos
    m = model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "demo_object")]
    data.mocap_pos[m], data.mocap_quat[m] = object_pose[:3], object_pose[3:]
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.lookat[:], camera.distance, camera.azimuth, camera.elevation = object_pose[:3], distance, azimuth, elevation
    option = mujoco.MjvOption()
    option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = False  # the MyoHand's muscle paths
    option.sitegroup[:] = 0  # targets and markers
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
    model.vis.global_.offheight = max(model.vis.global_.offheight, size)
    gl = gl_context(size, size)
    gl.make_current()
    try:
        scene = mujoco.MjvScene(model, maxgeom=2 * model.ngeom + 100)
        context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
        viewport = mujoco.MjrRect(0, 0, size, size)
        mujoco.mjr_render(viewport, scene, context)
        pixels = np.empty((size, size, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(pixels, None, viewport, context)
        context.free()
    finally:
        gl.free()
    return np.flipud(pixels).copy()  # OpenGL's rows run bottom-up


def grasp_picture(demo: dict, frame: int = -1, size: int = 360, azimuth: float = 90.0, elevation: float = -25.0,
                  distance: float = 0.45) -> np.ndarray:  # fmt: skip
    """(size, 2 size, 3) uint8: the MyoHand at the clip's frame behind demo frame ``frame`` (default: the last, the
    lift) beside the Adroit at the demo's joints there; ``azimuth`` (degrees) is the human view's, the Adroit's is
    turned by the demo's placement yaw. ``demo`` as :func:`dexrep_warp.demos.load_demo` returns it."""
    import mujoco

    T = len(demo["q"])
    if not -T <= frame < T:
        raise ValueError(f"grasp_picture: frame {frame} is not in the demo's {T} frames")
    clip = myodm.read_clip(str(demo["clip"]).removeprefix("MyoHand_").removesuffix(".npz"))
    mesh = myodm.object_mesh(str(demo["object"]))
    k = int(demo["clip_frames"][frame])
    # the clip's object pose is the mesh file's frame; the demo's the bounding-box centre's (the mesh here)
    human = _with_object(myodm.myosuite_dir() / myodm.HAND_XML, mesh.mesh.vertices - mesh.shift, mesh.mesh.faces)
    left = _render(human, clip.robot[k], clip.object_pose[k], azimuth, size, distance, elevation)
    robot = _with_object(adroit_xml(), mesh.mesh.vertices, mesh.mesh.faces, hide_geoms=("sphere",))
    qpos = {}
    for name, value in zip(demo["joint_names"], demo["q"][frame]):
        j = mujoco.mj_name2id(robot, mujoco.mjtObj.mjOBJ_JOINT, str(name))
        if j < 0:
            raise ValueError(f"grasp_picture: the demo's joint {name!r} is not in {adroit_xml().name}")
        qpos[int(robot.jnt_qposadr[j])] = float(value)
    yaw = float(demo["settings"].get("placement", {}).get("yaw_deg", 0.0))
    right = _render(robot, qpos, np.asarray(demo["object_pose"][frame], np.float64), azimuth + yaw, size, distance,
                    elevation)  # fmt: skip
    return np.concatenate([left, right], axis=1)

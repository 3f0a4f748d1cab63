"""Rollout videos: worlds of a HandObjectScene drawn by MuJoCo's renderer, headless (EGL: a GPU or Mesa).

    recorder = RolloutRecorder(env, worlds=4)            # the first 4 worlds, tiled, 30 frames per simulated second
    for _ in range(300):
        env.step(policy(obs)); recorder.capture()        # keeps every k-th step (k = 2 at 60 Hz control)
    recorder.save("rollout.gif"); recorder.close()

``WorldCamera`` draws one world (``render(goal_quat, caption)`` -> (H, W, 3) uint8); the task says what to show over
it through ``env.video_overlay(n)``: the goal rotations of the first n worlds and a caption for each.

The world is drawn from MuJoCo Warp's own state and model rows (qpos, and the per-world geom rows that hold the
world's object), so the picture is exactly what the physics simulates: the hand's collision geoms and the object's
convex parts. The goal orientation is a translucent green copy of the object, turned to the goal about the
object's origin: when the two coincide the goal is reached.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import torch

# MuJoCo Warp's per-world model rows that say which object a world holds and where its convex parts sit
_WORLD_GEOM_ROWS = ("geom_dataid", "geom_size", "geom_pos", "geom_quat", "geom_rbound")
_HIDDEN_GROUP = 5  # geom group of the padded (empty) mesh slots; not drawn
_HAND_RGBA = (0.55, 0.62, 0.72, 1.0)
_OBJECT_RGBA = (0.93, 0.55, 0.18, 1.0)
_GOAL_RGBA = (0.2, 0.85, 0.3, 0.35)
_FLOOR_RGBA = (0.82, 0.84, 0.86, 1.0)


def gl_context(width: int, height: int):
    """MuJoCo's GL context for ``MUJOCO_GL`` (default egl: no display needed). Chosen here rather than at
    ``import mujoco``, which Newton does long before a video is asked for."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend in ("glfw", "glx"):
        from mujoco.glfw import GLContext
    else:
        raise ValueError(f"MUJOCO_GL={backend!r}: use egl (headless, default), osmesa or glfw")
    return GLContext(width, height)


class WorldCamera:
    """Renders world ``world`` of ``scene`` as it is now (call after a step); ``close()`` frees the GL context."""

    def __init__(self, scene, world: int = 0, width: int = 400, height: int = 400, distance: float = 0.42,
                 azimuth: float = 150.0, elevation: float = -35.0):  # fmt: skip
        import mujoco

        if not 0 <= world < scene.num_envs:
            raise ValueError(f"WorldCamera: world {world} is not in 0..{scene.num_envs - 1}")
        self.scene, self.world, self.width, self.height = scene, world, width, height
        self.model = copy.copy(scene.solver.mj_model)  # the one-world template; recoloured and re-filled per frame
        self.data = mujoco.MjData(self.model)
        to_newton = scene.solver.mjc_body_to_newton.numpy().reshape(-1, self.model.nbody)[0]  # world 0: local ids
        self._object_body = int(np.flatnonzero(to_newton == scene.object_body)[0])  # its MuJoCo body
        self._object_geoms = np.flatnonzero(self.model.geom_bodyid == self._object_body)
        self._geom_group = self.model.geom_group.copy()
        hand = (self.model.geom_bodyid > 0) & (self.model.geom_bodyid != self._object_body)
        self.model.geom_rgba[hand] = _HAND_RGBA
        self.model.geom_rgba[self._object_geoms] = _OBJECT_RGBA
        self.model.geom_rgba[self.model.geom_bodyid == 0] = _FLOOR_RGBA
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.model.vis.headlight.ambient = (0.45, 0.45, 0.45)
        self.model.vis.headlight.diffuse = (0.6, 0.6, 0.6)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1
        self.option.geomgroup[_HIDDEN_GROUP] = 0
        self.option.sitegroup[:] = 0  # fingertip and keypoint sites would clutter the picture
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = scene.spawn_pos
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        self._gl = gl_context(width, height)
        self._gl.make_current()
        font = mujoco.mjtFontScale.mjFONTSCALE_150 if width >= 360 else mujoco.mjtFontScale.mjFONTSCALE_100
        self._scene = mujoco.MjvScene(self.model, maxgeom=2 * self.model.ngeom + 100)
        self._context = mujoco.MjrContext(self.model, font)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def _load_world(self) -> None:
        """This world's state and object rows into the CPU model (the object changes at a re-draw)."""
        import mujoco

        mjw_model, mjw_data, w = self.scene.solver.mjw_model, self.scene.solver.mjw_data, self.world
        m = self.model
        for name in _WORLD_GEOM_ROWS:
            rows = getattr(mjw_model, name)
            if rows.shape[0] > 1:  # per-world rows (a batch of one world keeps one row)
                getattr(m, name)[:] = rows[w].numpy().reshape(getattr(m, name).shape)
        empty = (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (m.geom_dataid < 0)
        m.geom_group[:] = np.where(empty, _HIDDEN_GROUP, self._geom_group)
        self.data.qpos[:] = mjw_data.qpos[w].numpy()
        mujoco.mj_kinematics(m, self.data)  # poses only: nothing here needs contacts or dynamics

    def _add_goal(self, goal_quat_xyzw: np.ndarray) -> None:
        """Append to the scene a translucent copy of the object's geoms, turned to the goal about the object's
        origin (goal quaternion in Newton's x, y, z, w order)."""
        import mujoco
        from scipy.spatial.transform import Rotation

        body = self._object_body
        origin = self.data.xpos[body]
        turn = Rotation.from_quat(goal_quat_xyzw).as_matrix() @ self.data.xmat[body].reshape(3, 3).T
        scn = self._scene
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype != mujoco.mjtObj.mjOBJ_GEOM or g.objid not in self._object_geoms or scn.ngeom >= scn.maxgeom:
                continue
            ghost = scn.geoms[scn.ngeom]
            mat = turn @ g.mat.reshape(3, 3)
            mujoco.mjv_initGeom(ghost, g.type, g.size, origin + turn @ (g.pos - origin), mat.ravel(),
                                np.asarray(_GOAL_RGBA, dtype=np.float32))  # fmt: skip
            ghost.dataid = g.dataid
            ghost.category = mujoco.mjtCatBit.mjCAT_DECOR
            scn.ngeom += 1

    def render(self, goal_quat: torch.Tensor | np.ndarray | None = None, caption: str = "") -> np.ndarray:
        """The world now, as an (height, width, 3) uint8 image; ``goal_quat`` (x, y, z, w) adds the goal ghost."""
        import mujoco

        self._load_world()
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, self.data, self.option, None, self.camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)  # fmt: skip
        if goal_quat is not None:
            q = goal_quat.detach().cpu().numpy() if isinstance(goal_quat, torch.Tensor) else np.asarray(goal_quat)
            self._add_goal(q.astype(np.float64))
        viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjr_render(viewport, self._scene, self._context)
        if caption:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, viewport, caption, "",
                               self._context)  # fmt: skip
        mujoco.mjr_readPixels(self._pixels, None, viewport, self._context)
        return np.flipud(self._pixels).copy()  # OpenGL's rows run bottom-up

    def close(self) -> None:
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None


class RolloutRecorder:
    """The first ``worlds`` worlds of a task env, tiled, one frame every k control steps (``fps`` frames per
    simulated second), as an MP4 (H.264 by imageio-ffmpeg) and a GIF. The env provides ``scene`` and
    ``video_overlay(n) -> (goals (n, 4) or None, captions)``."""

    def __init__(self, env, worlds: int = 1, fps: float = 30.0):
        n = min(worlds, env.num_envs)
        size = 400 if n == 1 else 280
        self.env = env
        self.cameras = [WorldCamera(env.scene, world=w, width=size, height=size) for w in range(n)]
        control_dt = env.scene.cfg.control_dt
        self.every = max(1, round(1.0 / (fps * control_dt)))
        self.fps = 1.0 / (self.every * control_dt)
        self.frames: list[np.ndarray] = []
        self._steps = 0

    def capture(self) -> None:
        """Call after each env step."""
        if self._steps % self.every == 0:
            goals, captions = self.env.video_overlay(len(self.cameras))
            goal = (lambda w: None) if goals is None else (lambda w: goals[w])  # noqa: E731
            self.frames.append(tile([c.render(goal(w), captions[w]) for w, c in enumerate(self.cameras)]))
        self._steps += 1

    def save(self, stem: str | Path) -> list[Path]:
        """Write the frames so far as ``stem``.mp4 and ``stem``.gif; returns the two paths."""
        stem = Path(stem)
        paths = [stem.with_name(stem.name + ".mp4"), stem.with_name(stem.name + ".gif")]
        write_mp4(self.frames, paths[0], self.fps)
        write_gif(self.frames, paths[1], self.fps)
        return paths

    def close(self) -> None:
        for c in self.cameras:
            c.close()


def tile(images: list[np.ndarray], columns: int | None = None) -> np.ndarray:
    """Same-size (H, W, 3) images in a grid, row by row (default: as square as it goes); empty cells stay black."""
    columns = columns or int(np.ceil(np.sqrt(len(images))))
    rows = -(-len(images) // columns)
    h, w, c = images[0].shape
    grid = np.zeros((rows * h, columns * w, c), dtype=images[0].dtype)
    for i, image in enumerate(images):
        r, k = divmod(i, columns)
        grid[r * h : (r + 1) * h, k * w : (k + 1) * w] = image
    return grid


def write_gif(frames: list[np.ndarray], path: str | Path, fps: float = 30.0) -> None:
    """Frames (H, W, 3) uint8 as a looping GIF (Pillow, no video codec needed)."""
    from PIL import Image

    if not frames:
        raise ValueError(f"write_gif: no frames for {path}")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000.0 / fps), loop=0)


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: float = 30.0) -> None:
    """Frames (H, W, 3) uint8 as an H.264 MP4 (imageio with its bundled ffmpeg; the tiles are multiples of 8 px)."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError(f"write_mp4: no frames for {path}")
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
        for f in frames:
            writer.append_data(f)

"""What every hand task shares: the rsl-rl VecEnv plumbing around a :class:`HandObjectScene`.

A task subclasses :class:`HandEnv` and implements four things (and ``_init_task`` for its buffers):

- ``_reset_task(mask)``: write the masked envs' new joint state, targets and goals (``_reset_hands`` and ``_place``
  help);
- ``_evaluate(unstable)``: after the physics, the reward, the task's terminations and the per-episode outcome;
- ``_task_observations()``: the task's own observation groups (``prop``);
- class attributes ``obs_presets`` (preset -> observation groups) and ``split_task`` (its object splits).

The base does the rest, in one order: clamp the actions to PD targets, simulate, find unstable worlds (non-finite
or exploding state, contact/constraint overflow: reset, counted, never handed to the learner), ask the task,
time-outs, episode statistics, resets (objects re-drawn, then the task's), DexRep (one extractor per hand whose
groups the preset uses, over the same object clouds, Local-Geo gathered for each), observations as copies. On the
GPU everything runs on Warp's stream without host syncs (one host read every ``capacity_check_interval`` steps), and
with ``step_graph`` the whole control step is replayed as one CUDA graph.

Observation groups: the task's (``prop``), and per hand ``dexrep`` (Surface + Occupancy) and ``localgeo`` (Local-Geo),
suffixed with the hand's name (``dexrep_throw``) when the scene holds several hands. ``dexrep_partial`` and
``localgeo_partial`` (``dexrep_partial_throw``, ...) are the same features from what a depth camera sees
(:class:`CameraCfg`, ``dexrep_warp.camera``): a student distilled from a full-cloud teacher reads them.
"""

from __future__ import annotations

import dataclasses
import time

import torch
import warp as wp
from tensordict import TensorDict

import dexrep_warp as dw
from dexrep_warp.assets import manifest as mf
from dexrep_warp.config import DexRepConfig
from dexrep_warp.tasks.scene import HandObjectScene, SceneCfg

LOCALGEO_MODES = ("cached", "per_step")
CAMERA_LOCALGEO = ("cached", "partial")
PARTIAL = "partial"  # a group <kind>_partial[_hand] is what the camera shows of <kind>[_hand]


@dataclasses.dataclass
class CameraCfg:
    """The depth camera behind the partial-cloud groups: for each hand whose ``dexrep_partial`` / ``localgeo_partial``
    groups the preset uses, one third-person pinhole camera in every env at ``eye_offset`` from the hand's target
    (the task's: the object's spawn point, for the catching hand the goal) looking at it. The object's pixels,
    with Gaussian depth noise along each ray, are the cloud all three features are computed from every step."""

    width: int = 64  # pixels
    height: int = 64
    fovy: float = 45.0  # vertical field of view, degrees (square pixels, centred principal point)
    near: float = 0.05  # m: nearer geometry is clipped
    far: float = 1.5  # m: farther is nothing
    eye_offset: tuple[float, float, float] = (0.0, -0.3, 0.3)  # m, from the target: in front of the fingers, above
    target_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, added to the task's target
    noise_sigma: float = 0.002  # m, depth noise (the paper's 2 mm)
    max_points: int = 1024  # cloud capacity per env (more object pixels: an even subsample over the pixels)
    # Local-Geo of the partial groups: "cached" gathers the cached row of the full-cloud point nearest to each
    # keypoint's nearest seen point (needs localgeo_mode="cached"); "partial" runs the encoder on the partial cloud
    # every step (what a robot computes; an encoder pass over every env's cloud per step)
    localgeo: str = "cached"
    localgeo_every: int = 1  # with localgeo="partial": the encoder every N-th step, the steps between gather from it
    bvh: bool = False  # cast through MuJoCo Warp's BVHs (the same images; faster with many geoms)

    def spec(self):
        """The pinhole intrinsics (a one-line ValueError for bad ones)."""
        return dw.CameraSpec.from_fov(self.width, self.height, self.fovy, self.near, self.far)


@dataclasses.dataclass
class HandEnvCfg:
    """The fields every hand task has; a task's config subclasses it and sets its defaults."""

    num_envs: int = 8192
    device: str = "cuda:0"
    seed: int = 0
    split: str = "train"  # object split of the task (train: seen, test: unseen)
    objects: tuple[str, ...] | None = None  # override the split's objects
    obs: str = "dexrep"  # observation preset (the task's obs_presets)
    episode_length: int = 600  # control steps
    obs_clip: float = 5.0
    max_joint_speed: float = 1e3  # rad/s or m/s; beyond it (or non-finite) an env counts as unstable and is reset
    dexrep: DexRepConfig = dataclasses.field(default_factory=DexRepConfig)  # sigma_max, l_v, ... of this task
    localgeo_mode: str = "cached"  # cached (per object, rotation-invariant) | per_step (the authors' rotated clouds)
    localgeo_encoder: str | None = None  # weights; default: the shipped encoder
    capacity_check_interval: int = 60  # steps between host reads of the solver's overflow flags
    # GPU: the whole control step (physics, reward, resets, DexRep, observations) replayed as one CUDA graph,
    # captured at the second step; the config is read at capture (see HandEnv._graphed_step)
    step_graph: bool = False
    # time each part of the control step (HandEnv.step_times(); CUDA events on the GPU, no host syncs): costs a few
    # microseconds per step; with step_graph only the whole step and the time between steps are timed
    time_parts: bool = False
    camera: CameraCfg = dataclasses.field(default_factory=CameraCfg)  # of the *_partial groups only
    scene: SceneCfg = dataclasses.field(default_factory=SceneCfg)


class HandEnv:
    """Batched hand task on Newton; implements rsl-rl 6.1's VecEnv interface."""

    obs_presets: dict[str, tuple[str, ...]] = {}
    split_task: str = ""

    def __init__(self, cfg: HandEnvCfg, verbose: bool = True):
        name = type(self).__name__
        if cfg.obs not in self.obs_presets:
            raise ValueError(f"{name}: unknown obs preset {cfg.obs!r}; use one of {sorted(self.obs_presets)}")
        if cfg.localgeo_mode not in LOCALGEO_MODES:
            raise ValueError(f"{name}: localgeo_mode={cfg.localgeo_mode!r}; use one of {LOCALGEO_MODES}")
        if any(f"_{PARTIAL}" in g for g in self.obs_presets[cfg.obs]):  # checked before the scene is built
            if cfg.camera.localgeo not in CAMERA_LOCALGEO:
                raise ValueError(f"{name}: camera.localgeo={cfg.camera.localgeo!r}; use one of {CAMERA_LOCALGEO}")
            if cfg.camera.localgeo == "cached" and cfg.localgeo_mode != "cached":
                raise ValueError(f"{name}: camera.localgeo='cached' reads the cached Local-Geo table, but "
                                 f"localgeo_mode={cfg.localgeo_mode!r}; set env.localgeo_mode=cached or "
                                 "env.camera.localgeo=partial")  # fmt: skip
            every = cfg.camera.localgeo_every
            if isinstance(every, bool) or not isinstance(every, int) or every < 1:
                raise ValueError(f"{name}: camera.localgeo_every={every!r}; use a whole number >= 1")
            if every > 1 and cfg.camera.localgeo != "partial":
                raise ValueError(f"{name}: camera.localgeo_every={every} runs the encoder on the partial clouds every "
                                 f"{every} steps: set env.camera.localgeo=partial too")  # fmt: skip
            if every > 1 and cfg.step_graph:
                raise ValueError(f"{name}: camera.localgeo_every={every} picks the encoder's steps on the host, and a "
                                 "CUDA graph replays one captured step: set env.step_graph=False")  # fmt: skip
            cfg.camera.spec()  # the intrinsics
        self.cfg = cfg
        wp.init()
        names = list(cfg.objects) if cfg.objects else mf.split_objects(self.split_task, cfg.split)
        self.scene = sc = HandObjectScene(cfg.scene, cfg.num_envs, names, device=cfg.device, verbose=verbose)
        self.num_envs, self.num_actions = cfg.num_envs, sc.num_actuators
        self.max_episode_length = cfg.episode_length
        self.device = sc.torch_device
        dev, E = self.device, self.num_envs
        self._gen = torch.Generator(device=dev).manual_seed(cfg.seed)
        self._init_dexrep(names)
        self._init_task()

        self.episode_length_buf = torch.zeros(E, dtype=torch.long, device=dev)
        self.actions = torch.zeros(E, self.num_actions, device=dev)
        self.last_episode: dict[str, torch.Tensor] = {}  # per env, the outcome of an episode that ended this step
        self._unstable_total = torch.zeros((), dtype=torch.long, device=dev)
        self._episode_stats: dict[str, torch.Tensor] = {}
        self._episodes_seen = torch.zeros((), device=dev)  # finished episodes in _episode_stats, up to num_envs
        self._step_count = 0
        self._step_graph, self._graph_warm, self._capturing = None, False, False  # cfg.step_graph
        self.last_log: dict[str, torch.Tensor] = {}
        self.last_reward_mean = torch.zeros((), device=dev)
        self._stream = None
        self._timer = None  # a StepTimer once cfg.time_parts is on
        if self.device.type == "cuda":
            self._stream = torch.cuda.ExternalStream(wp.get_stream(cfg.device).cuda_stream, device=self.device)
            with torch.cuda.stream(self._stream):
                self.reset()
            torch.cuda.current_stream(self.device).wait_stream(self._stream)
        else:
            self.reset()

    # ------------------------------------------------------------------------------------------- DexRep
    def _dexrep_group(self, kind: str, hand) -> str:
        return kind if len(self.scene.hands) == 1 else f"{kind}_{hand.name}"

    def _init_dexrep(self, names: list[str]) -> None:
        """Object clouds in object frames (scaled as simulated), one extractor per hand whose groups the preset uses."""
        from dexrep_warp.assets.objects import read_surface_points

        cfg, sc = self.cfg, self.scene
        manifest = mf.load_manifest()
        clouds = [read_surface_points(mf.ASSETS_DIR / manifest["objects"][n]["usd"]) for n in names]
        points = [c[0] * s for c, s in zip(clouds, sc.object_scales)]  # as simulated (SceneCfg.object_scale)
        self.clouds = dw.ObjectClouds(points, [c[1] for c in clouds], cfg.dexrep.hash_cell_size, device=cfg.device,
                                      names=names)  # fmt: skip
        groups = self.obs_presets[cfg.obs]
        self.dexrep: dict[str, dw.DexRepExtractor] = {}  # hand name -> its extractor
        self._localgeo_hands: list[str] = []
        for hand in sc.hands:
            dexrep, localgeo = self._dexrep_group("dexrep", hand), self._dexrep_group("localgeo", hand)
            if dexrep not in groups and localgeo not in groups:
                continue
            spec = self._dexrep_spec(hand)
            self.dexrep[hand.name] = dw.DexRepExtractor(spec, hand.world_body_names(sc.bodies_per_world), self.clouds,
                                                        self.num_envs)  # fmt: skip
            if localgeo in groups:
                self._localgeo_hands.append(hand.name)
        partial = [h for h in sc.hands if any(self._partial_group(k, h) in groups for k in ("dexrep", "localgeo"))]
        self.localgeo = None
        if self._localgeo_hands or any(self._partial_group("localgeo", h) in groups for h in partial):
            from dexrep_warp import localgeo as lg

            encoder, _ = lg.load_encoder(cfg.localgeo_encoder or lg.SHIPPED_ENCODER, device=self.device)
            self.localgeo = lg.LocalGeoFeatures(encoder, self.clouds, mode=cfg.localgeo_mode)
        self._init_cameras(partial)

    def _partial_group(self, kind: str, hand) -> str:
        return self._dexrep_group(f"{kind}_{PARTIAL}", hand)

    def _camera_target(self, hand_index: int):
        """Where the camera of the scene's ``hand_index``-th hand looks (world frame, every env): the object's spawn
        point; a task with several hands aims them where each handles the object."""
        return self.scene.spawn_pos

    def _init_cameras(self, hands) -> None:
        """One CameraDexRep per hand whose partial groups the preset uses (CameraCfg)."""
        groups = self.obs_presets[self.cfg.obs]
        self.cameras = {}  # hand name -> its CameraDexRep
        self._partial_obs: dict[str, dict[str, torch.Tensor]] = {}
        for hand in hands:
            localgeo = self.cfg.camera.localgeo if self._partial_group("localgeo", hand) in groups else "none"
            self.cameras[hand.name] = self.camera_features(hand, localgeo)

    def camera_features(self, hand, localgeo: str):
        """A CameraDexRep of ``hand``'s camera as CameraCfg places it, on the env's clouds and encoder, with Local-Geo
        ``localgeo`` ("cached", "partial": every ``camera.localgeo_every``-th step, or "none"); seeded from the env's
        seed, one noise stream per hand. The env computes the cameras of ``self.cameras`` every step."""
        import numpy as np

        from dexrep_warp.camera import CameraDexRep

        cam, k = self.cfg.camera, self.scene.hands.index(hand)
        target = np.asarray(self._camera_target(k), dtype=np.float64) + np.asarray(cam.target_offset)
        pose = dw.look_at(target + np.asarray(cam.eye_offset), target)
        return CameraDexRep.from_env(
            self, cam.spec(), pose[None], cam.max_points, hand=hand.name, localgeo=localgeo,
            localgeo_every=cam.localgeo_every if localgeo == "partial" else 1, noise_sigma=cam.noise_sigma,
            seed=(self.cfg.seed * 7919 + k) % 2**31, bvh=cam.bvh)  # fmt: skip

    def _dexrep_spec(self, hand) -> dw.HandSpec:
        """A hand's keypoints and anchor (its record's) with the task's feature parameters; a task may reduce them."""
        return hand.cfg.dexrep.with_config(self.cfg.dexrep)

    def _compute_features(self) -> None:
        if not self.dexrep and not self.cameras:
            return
        sc = self.scene
        obj = sc.body_q[:, sc.object_body]
        for ex in self.dexrep.values():
            ex.compute(sc.body_q, obj, sc.object_id)
        if self._localgeo_hands:
            rows = self.localgeo() if self.localgeo.mode == "cached" else self.localgeo(obj, sc.object_id)
            for name in self._localgeo_hands:
                self.dexrep[name].gather_local_geo(rows)
        for name, cam in self.cameras.items():
            self._partial_obs[name] = cam.compute_env()

    def _dexrep_observations(self) -> dict[str, torch.Tensor]:
        groups, want = {}, self.obs_presets[self.cfg.obs]
        for hand in self.scene.hands:
            ex = self.dexrep.get(hand.name)
            if ex is None:
                continue
            g = self._dexrep_group("dexrep", hand)
            if g in want:
                groups[g] = torch.cat([wp.to_torch(ex.surface), wp.to_torch(ex.occupancy)], 1)
            if hand.name in self._localgeo_hands:
                groups[self._dexrep_group("localgeo", hand)] = wp.to_torch(ex.local_geo)
        for hand in self.scene.hands:
            for kind, x in self._partial_obs.get(hand.name, {}).items():
                if self._partial_group(kind, hand) in want:
                    groups[self._partial_group(kind, hand)] = x
        return groups

    def observation_slices(self) -> dict[str, tuple[str, slice]]:
        """Each feature set's place in the observation: name -> (group, columns); what eval.py --shuffle cuts."""
        slices = {g: (g, slice(None)) for g in self._task_group_names()}
        for hand in self.scene.hands:
            ex = self.dexrep.get(hand.name)
            if ex is None:
                continue
            suffix = "" if len(self.scene.hands) == 1 else f"_{hand.name}"
            g, s = self._dexrep_group("dexrep", hand), ex.surface.shape[1]
            if g in self.obs_presets[self.cfg.obs]:
                slices |= {f"surface{suffix}": (g, slice(0, s)), f"occupancy{suffix}": (g, slice(s, None))}
            if hand.name in self._localgeo_hands:
                slices[f"localgeo{suffix}"] = (self._dexrep_group("localgeo", hand), slice(None))
        for hand in self.scene.hands:
            if hand.name not in self.cameras:
                continue
            suffix = "" if len(self.scene.hands) == 1 else f"_{hand.name}"
            want, s = self.obs_presets[self.cfg.obs], self.cameras[hand.name].surface.shape[1]
            g = self._partial_group("dexrep", hand)
            if g in want:
                slices[f"surface_{PARTIAL}{suffix}"] = (g, slice(0, s))
                slices[f"occupancy_{PARTIAL}{suffix}"] = (g, slice(s, None))
            if self._partial_group("localgeo", hand) in want:
                slices[f"localgeo_{PARTIAL}{suffix}"] = (self._partial_group("localgeo", hand), slice(None))
        return slices

    def _task_group_names(self) -> list[str]:
        return [g for g in self.obs_presets[self.cfg.obs] if not g.startswith(("dexrep", "localgeo"))]

    # -------------------------------------------------------------------------------------------- reset
    def reset(self) -> TensorDict:
        """Reset every env (the runner never calls it; construction does)."""
        self._reset_envs(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._compute_features()
        self._obs = self._observations()
        return self._obs

    def _uniform(self, *shape) -> torch.Tensor:
        return torch.rand(shape, generator=self._gen, device=self.device)

    def _reset_envs(self, mask: torch.Tensor) -> None:
        """Re-spawn the masked envs: a new object (``scene.redraw_objects``), then the task's reset. Device-only."""
        sc = self.scene
        if self.cfg.scene.redraw_objects:
            drawn = torch.randint(len(sc.object_names), (self.num_envs,), generator=self._gen, device=self.device)
            sc.redraw_objects(torch.where(mask, drawn, -1))
        self._reset_task(mask)
        sc.reset_worlds(mask)
        for cam in self.cameras.values():
            cam.forget(mask)
        hand_q = sc.joint_q[:, : sc.hand_coords]
        self.actions.copy_(torch.where(mask[:, None], self._actions_of(hand_q), self.actions))
        self.episode_length_buf.copy_(torch.where(mask, 0, self.episode_length_buf))

    def _reset_hands(self, noise: float) -> torch.Tensor:
        """New hand joint positions for a reset (E, hand DOFs): every hand at its default pose plus ``noise`` x a
        uniform draw over each joint's range, clamped to the limits. The task writes them where its reset mask is."""
        sc, E = self.scene, self.num_envs
        lo, hi = sc.hand_lower, sc.hand_upper
        default = sc.default_joint_q[: sc.hand_dofs]
        hand_q = default + noise * ((lo - default) + (hi - lo) * self._uniform(E, sc.hand_dofs))
        return torch.minimum(torch.maximum(hand_q, lo), hi)

    def _place(self, mask: torch.Tensor, hand_q: torch.Tensor, obj_pos: torch.Tensor, obj_quat: torch.Tensor) -> None:
        """Write the masked envs' new state: hands at ``hand_q`` with their targets there, the object at
        (``obj_pos``, ``obj_quat``), everything at rest."""
        sc, m = self.scene, mask[:, None]
        q = torch.cat([hand_q, obj_pos, obj_quat], dim=1)
        sc.joint_q.copy_(torch.where(m, q, sc.joint_q))
        sc.joint_qd.copy_(torch.where(m, torch.zeros_like(sc.joint_qd), sc.joint_qd))
        sc.joint_target_q.copy_(torch.where(m, q, sc.joint_target_q))

    def _actions_of(self, hand_q: torch.Tensor) -> torch.Tensor:
        """The actions whose targets are this hand pose (so last_actions is consistent after a reset)."""
        sc = self.scene
        q = hand_q[:, sc.actuated_index]
        return 2.0 * (q - sc.actuator_lower) / (sc.actuator_upper - sc.actuator_lower) - 1.0

    # --------------------------------------------------------------------------------------------- step
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        """One control step. On the GPU the torch work runs on Warp's stream (the one the physics graph and
        the DexRep kernels use), ordered after the caller's stream and before its next use of the results."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"{type(self).__name__}.step: actions must be ({self.num_envs}, {self.num_actions}), got "
                             f"{tuple(actions.shape)}")  # fmt: skip
        if self._stream is None:
            self._mark("start")
            out = self._step(actions)
        else:
            caller = torch.cuda.current_stream(self.device)
            self._stream.wait_stream(caller)
            with torch.cuda.stream(self._stream):
                self._mark("start")
                out = self._graphed_step(actions) if self.cfg.step_graph else self._step(actions)
                self._mark("step graph" if self.cfg.step_graph else None)
            caller.wait_stream(self._stream)
        self._step_count += 1
        if self._step_count % self.cfg.capacity_check_interval == 0:
            self.scene.check_capacity()
        return out

    def _graphed_step(self, actions: torch.Tensor):
        """_step replayed as one CUDA graph: one launch instead of several hundred (torch's and Warp's work are
        captured together: torch.cuda.graph, Warp's launches joining it as an external capture). The first call
        runs eagerly (kernels load, lazy buffers allocate), the second captures. The graph's outputs are
        overwritten by the next replay, and rsl-rl keeps an observation and the logs across steps: it gets copies."""
        if self._step_graph is None:
            if not self._graph_warm:
                self._graph_warm = True
                return self._step(actions)
            self._graph_actions = actions.clone()
            graph = torch.cuda.CUDAGraph()
            graph.register_generator_state(self._gen)
            self._capturing = True
            try:
                with torch.cuda.graph(graph, stream=self._stream, capture_error_mode="thread_local"):
                    with wp.ScopedCapture(device=self.cfg.device, stream=wp.get_stream(self.cfg.device), external=True):
                        self._graph_out = self._step(self._graph_actions)
            finally:
                self._capturing = False
            self._step_graph = graph
        self._graph_actions.copy_(actions)
        self._step_graph.replay()
        obs, reward, done, extras = self._graph_out
        self._obs = obs.clone()
        self.last_log = {k: v.clone() for k, v in extras["log"].items()}
        self.last_episode = {k: v.clone() for k, v in self._graph_episode.items()}
        extras = {"time_outs": extras["time_outs"].clone(), "log": self.last_log}
        return self._obs, reward.clone(), done.clone(), extras

    def _mark(self, part: str | None) -> None:
        """The end of ``part`` of the step (None: nothing to time there), when cfg.time_parts; never inside a
        graph capture."""
        if self.cfg.time_parts and part is not None and not self._capturing:
            if self._timer is None:
                self._timer = StepTimer(self.device)
            self._timer.mark(part)

    def step_times(self) -> dict[str, float]:
        """cfg.time_parts: the mean milliseconds of each part of the control step since the last call, and of
        "between steps" (the caller's work from one step's end to the next step's start: the policy and rsl-rl's
        storage); syncs with the device once. Empty without cfg.time_parts or before a step."""
        return {} if self._timer is None else self._timer.read()

    def _step(self, actions: torch.Tensor):
        sc = self.scene
        self.actions.copy_(torch.clamp(actions, -1.0, 1.0))
        targets = sc.actuator_lower + 0.5 * (self.actions + 1.0) * (sc.actuator_upper - sc.actuator_lower)
        sc.set_targets(targets)
        self._mark("actions")
        sc.simulate(in_capture=self._capturing)
        self._mark("physics")
        self.episode_length_buf += 1

        unstable = self._unstable()
        reward, terminated, outcome, step_log = self._evaluate(unstable)
        reward = torch.where(unstable, 0.0, reward)
        time_out = self.episode_length_buf >= self.max_episode_length
        done = terminated | time_out | unstable
        self.last_episode = self._graph_episode = outcome
        self.last_log = self._log(done, unstable, outcome, step_log)
        self.last_reward_mean = reward.mean()
        self._mark("reward and logs")
        self._reset_envs(done)
        self._mark("resets")
        self._compute_features()
        self._mark("dexrep")
        self._obs = self._observations()
        self._mark("observations")
        extras = {"time_outs": time_out & ~terminated & ~unstable, "log": self.last_log}
        return self._obs, reward, done, extras

    def _unstable(self) -> torch.Tensor:
        """Worlds whose state went non-finite or exploded, or whose physics dropped constraints (capacity
        overflow): reset and counted, never handed to the learner."""
        sc = self.scene
        unstable = ~torch.isfinite(sc.joint_q).all(1) | ~torch.isfinite(sc.joint_qd).all(1) | sc.overflowed
        return unstable | (sc.joint_qd.abs().amax(1) > self.cfg.max_joint_speed)

    def _log(self, done, unstable, outcome: dict, step_log: dict) -> dict[str, torch.Tensor]:
        """extras["log"]: each per-episode outcome as a running mean over about num_envs recent episodes (device-only:
        no branch on whether any episode ended this step; rsl-rl averages every step's value over the iteration).
        Until num_envs episodes have finished it is the plain mean of all of them, so a fresh or resumed run logs
        its first episodes as they are instead of a curve that climbs from zero. Then the task's per-step values
        and the resets."""
        finished = done.float()
        n_done = finished.sum()
        w = n_done / (n_done + self._episodes_seen).clamp(min=1.0)
        self._episodes_seen.add_(n_done).clamp_(max=self.num_envs)
        for k, v in outcome.items():
            mean = (v * finished).sum() / n_done.clamp(min=1.0)
            stat = self._episode_stats.setdefault(k, torch.zeros((), device=self.device))
            stat += w * (mean - stat)
        log = {k: v.clone() for k, v in self._episode_stats.items()}
        log |= step_log
        log["episodes_done"] = n_done
        log["unstable_resets"] = unstable.sum()
        log["capacity_overflow_resets"] = self.scene.overflowed_count
        self._unstable_total += unstable.sum()
        log["unstable_resets_total"] = self._unstable_total.clone()
        return log

    # ---------------------------------------------------------------------------------------- observations
    def _observations(self) -> TensorDict:
        """Copies (rsl-rl keeps the previous observation while the next step runs), clipped to +-obs_clip."""
        groups = self._task_observations() | self._dexrep_observations()
        clip = self.cfg.obs_clip
        groups = {k: torch.clamp(v, -clip, clip) for k, v in groups.items()}
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    # ------------------------------------------------------------------------------------------ the task's
    def _init_task(self) -> None:
        """The task's buffers (the scene exists; the first reset comes next)."""

    def _reset_task(self, mask: torch.Tensor) -> None:
        raise NotImplementedError

    def _evaluate(self, unstable: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict, dict]:
        """After the physics step: (reward (E,), terminated (E,) bool (the task's own ends, not time-outs), the
        outcome of the episode each env would end now {metric: (E,) float}, per-step log values {name: scalar})."""
        raise NotImplementedError

    def _task_observations(self) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def video_overlay(self, worlds: int) -> tuple[torch.Tensor | None, list[str]]:
        """What a rollout video (tasks/render.py) shows over the first ``worlds`` worlds: goal rotations (the green
        ghosts; None for none) and a caption per world."""
        sc = self.scene
        ids, steps = sc.object_id[:worlds].tolist(), self.episode_length_buf[:worlds].tolist()
        return None, [f"{sc.object_names[ids[w]]}  step {steps[w]}" for w in range(len(ids))]


class StepTimer:
    """Times between marks, averaged per part name: CUDA events on the current stream (read() syncs once) or host
    time on the CPU, where Warp and torch run synchronously. A "start" mark opens a step; the time from the last
    mark of one step to the next step's "start" is "between steps" (not across a read(): the runner reads after
    its PPO update)."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"
        self.marks: list[tuple[str, object]] = []

    def mark(self, part: str) -> None:
        if self.cuda:
            stamp = torch.cuda.Event(enable_timing=True)
            stamp.record()
        else:
            stamp = time.perf_counter()
        self.marks.append((part, stamp))

    def read(self) -> dict[str, float]:
        """Milliseconds per step of each part since the last read: its total over all the steps, also those it did
        not run in (the eager step before a CUDA graph's capture has parts its replays do not), so that the parts add
        up to the mean step; "between steps" per gap between two steps."""
        if not self.marks:
            return {}
        if self.cuda:
            self.marks[-1][1].synchronize()
        totals: dict[str, float] = {}
        prev = None
        for part, stamp in self.marks:
            name = "between steps" if part == "start" else part
            if prev is not None:
                totals[name] = totals.get(name, 0.0) + (prev.elapsed_time(stamp) if self.cuda else 1e3 * (stamp - prev))
            prev = stamp
        steps = sum(part == "start" for part, _ in self.marks)
        self.marks = []
        return {name: ms / max(steps - (name == "between steps"), 1) for name, ms in totals.items()}

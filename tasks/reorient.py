"""In-hand reorientation (REFERENCE.md section 1): turn the object on the upturned palm to a random goal rotation.

    env = ReorientEnv(ReorientEnvCfg(num_envs=8192))       # an rsl-rl VecEnv
    obs = env.get_observations()                            # TensorDict: prop (211), dexrep (1080), localgeo (1280)
    obs, reward, done, extras = env.step(actions)           # actions (E, 20) in [-1, 1]

Each step: absolute PD targets scaled from [-1, 1] to the actuators' ranges -> ``substeps`` physics steps
(CUDA graph) -> reward, success (goal re-drawn in place), fall / timeout / non-finite resets (device masks)
-> DexRep of the new state -> observations. Everything stays on the env's device; the one host read is the
capacity check's, every ``capacity_check_interval`` steps.
"""

from __future__ import annotations

import dataclasses

import torch
import warp as wp
from tensordict import TensorDict

import dexrep_warp as dw
from dexrep_warp import quat
from dexrep_warp.assets import manifest as mf
from dexrep_warp.features import resolve_links
from dexrep_warp.tasks import mdp
from dexrep_warp.tasks.scene import HandObjectScene, SceneCfg

OBS_PRESETS = {
    "dexrep": ("prop", "dexrep", "localgeo"),  # the paper's DexRep policy
    "base": ("prop",),  # the paper's Base: proprioception, object and goal state only
}
ROTATION_SAMPLERS = {"uniform": quat.random_quat, "authors": quat.random_quat_xy}
FINGERTIPS = ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal")
FEATURE_SETS = ("prop", "surface", "occupancy", "localgeo")  # observation_slices() of a DexRep policy, in order


@dataclasses.dataclass
class RewardCfg:
    """The authors' reorientation reward (IsaacGymEnvs ShadowHand values)."""

    dist_scale: float = -10.0
    rot_eps: float = 0.1
    action_penalty: float = -0.0002
    success_tolerance: float = 0.1  # rad
    success_bonus: float = 250.0
    fall_distance: float = 0.24  # m from the goal position
    fall_penalty: float = 0.0


@dataclasses.dataclass
class ReorientEnvCfg:
    num_envs: int = 8192
    device: str = "cuda:0"
    seed: int = 0
    split: str = "train"  # reorientation object split: train (seen) or test (unseen)
    objects: tuple[str, ...] | None = None  # override the split's objects
    obs: str = "dexrep"  # observation preset: dexrep | base
    episode_length: int = 600  # control steps
    reset_position_noise: float = 0.01  # m, object spawn
    # spawn and goal rotations: "uniform" on SO(3) (the paper's "random rotation"), or "authors" (their code's, from
    # IsaacGymEnvs: a rotation about x times one about y, each angle uniform in [-pi, pi]; not uniform on SO(3))
    rotation_sampling: str = "uniform"
    reset_dof_pos_noise: float = 0.2  # fraction of each joint's range
    goal_position_offset: tuple[float, float, float] = (0.0, 0.0, -0.04)  # goal position = spawn + this (authors)
    obs_clip: float = 5.0
    vel_obs_scale: float = 0.2
    force_obs_scale: float = 10.0
    max_joint_speed: float = 1e3  # rad/s or m/s; beyond it (or non-finite) an env counts as unstable and is reset
    localgeo_mode: str = "cached"  # cached (per object, rotation-invariant) | per_step (the authors' rotated clouds)
    localgeo_encoder: str | None = None  # weights; default: the shipped encoder
    capacity_check_interval: int = 60  # steps between host reads of the solver's overflow flags
    # GPU: the whole control step (physics, reward, resets, DexRep, observations) replayed as one CUDA graph,
    # captured at the second step; the config is read at capture (see ReorientEnv._graphed_step)
    step_graph: bool = False
    reward: RewardCfg = dataclasses.field(default_factory=RewardCfg)
    scene: SceneCfg = dataclasses.field(default_factory=SceneCfg)


class ReorientEnv:
    """Batched Shadow-hand reorientation; implements rsl-rl 6.1's VecEnv interface."""

    def __init__(self, cfg: ReorientEnvCfg, verbose: bool = True):
        if cfg.obs not in OBS_PRESETS:
            raise ValueError(f"ReorientEnv: unknown obs preset {cfg.obs!r}; use one of {sorted(OBS_PRESETS)}")
        if cfg.rotation_sampling not in ROTATION_SAMPLERS:
            raise ValueError(f"ReorientEnv: rotation_sampling={cfg.rotation_sampling!r}; use one of "
                             f"{sorted(ROTATION_SAMPLERS)}")  # fmt: skip
        if cfg.localgeo_mode not in ("cached", "per_step"):
            raise ValueError(f"ReorientEnv: localgeo_mode={cfg.localgeo_mode!r}; use 'cached' or 'per_step'")
        self.cfg = cfg
        wp.init()
        names = list(cfg.objects) if cfg.objects else mf.split_objects("reorient", cfg.split)
        self.scene = sc = HandObjectScene(cfg.scene, cfg.num_envs, names, device=cfg.device, verbose=verbose)
        self.num_envs, self.num_actions = cfg.num_envs, sc.num_actuators
        self.max_episode_length = cfg.episode_length
        self.device = sc.torch_device
        dev, E = self.device, self.num_envs
        self._gen = torch.Generator(device=dev).manual_seed(cfg.seed)
        self._spawn = torch.tensor(sc.spawn_pos, dtype=torch.float32, device=dev).expand(E, 3)
        self._goal_pos = self._spawn + torch.tensor(cfg.goal_position_offset, dtype=torch.float32, device=dev)
        tips = resolve_links(FINGERTIPS, sc.hand_body_names, "ReorientEnv fingertips")
        self._fingertips = torch.tensor(tips, dtype=torch.long, device=dev)
        self._hand_dofs = sc.hand_dofs

        # object clouds in object frames, one hash grid per object type (DexRep's, and the rollout video's)
        from dexrep_warp.assets.objects import read_surface_points

        manifest = mf.load_manifest()
        clouds = [read_surface_points(mf.ASSETS_DIR / manifest["objects"][n]["usd"]) for n in names]
        hand = dw.SHADOW_HAND
        points = [c[0] * s for c, s in zip(clouds, sc.object_scales)]  # as simulated (SceneCfg.object_scale)
        self.clouds = dw.ObjectClouds(points, [c[1] for c in clouds], hand.config.hash_cell_size, device=cfg.device,
                                      names=names)  # fmt: skip
        self._use_dexrep = cfg.obs == "dexrep"
        self.dexrep = self.localgeo = None
        if self._use_dexrep:
            from dexrep_warp import localgeo as lg

            self.dexrep = dw.DexRepExtractor(hand, sc.hand_body_names + ["object"], self.clouds, E)
            encoder, _ = lg.load_encoder(cfg.localgeo_encoder or lg.SHIPPED_ENCODER, device=dev)
            self.localgeo = lg.LocalGeoFeatures(encoder, self.clouds, mode=cfg.localgeo_mode)

        # episode state
        self.episode_length_buf = torch.zeros(E, dtype=torch.long, device=dev)
        self.goal_quat = torch.zeros(E, 4, device=dev)
        self.actions = torch.zeros(E, self.num_actions, device=dev)
        self.successes = torch.zeros(E, device=dev)  # goals reached this episode
        self.last_episode_success = torch.zeros(E, dtype=torch.bool, device=dev)
        self.last_episode_fell = torch.zeros(E, dtype=torch.bool, device=dev)
        self.last_episode_goals = torch.zeros(E, device=dev)
        self._unstable_total = torch.zeros((), dtype=torch.long, device=dev)
        episode_stats = ("success_rate", "goal_reached_rate", "successes_per_episode", "fall_rate")
        self._episode_stats = {k: torch.zeros((), device=dev) for k in episode_stats}
        self._episodes_seen = torch.zeros((), device=dev)  # finished episodes in _episode_stats, up to num_envs
        self._step_count = 0
        self._step_graph, self._graph_warm, self._capturing = None, False, False  # cfg.step_graph
        self.last_log: dict[str, torch.Tensor] = {}
        self.last_reward_mean = torch.zeros((), device=dev)
        self._stream = None
        if self.device.type == "cuda":
            self._stream = torch.cuda.ExternalStream(wp.get_stream(cfg.device).cuda_stream, device=self.device)
            with torch.cuda.stream(self._stream):
                self.reset()
            torch.cuda.current_stream(self.device).wait_stream(self._stream)
        else:
            self.reset()

    # ----------------------------------------------------------------------------------------- reset
    def reset(self) -> TensorDict:
        """Reset every env (the runner never calls it; construction does)."""
        self._reset_envs(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._compute_features()
        self._obs = self._observations()
        return self._obs

    def _uniform(self, *shape) -> torch.Tensor:
        return torch.rand(shape, generator=self._gen, device=self.device)

    def _random_rotations(self) -> torch.Tensor:
        """(E, 4) spawn or goal rotations, as ReorientEnvCfg.rotation_sampling says."""
        return ROTATION_SAMPLERS[self.cfg.rotation_sampling](self.num_envs, self._gen, self.device)

    def _reset_envs(self, mask: torch.Tensor) -> None:
        """Re-spawn the masked envs: hand near its default pose, object above the palm, new goal. Device-only."""
        sc, cfg, E = self.scene, self.cfg, self.num_envs
        m = mask[:, None]
        if cfg.scene.redraw_objects:
            drawn = torch.randint(len(sc.object_names), (E,), generator=self._gen, device=self.device)
            sc.redraw_objects(torch.where(mask, drawn, -1))
        lo, hi = sc.hand_lower, sc.hand_upper
        default = sc.default_joint_q[: self._hand_dofs]
        hand_q = default + cfg.reset_dof_pos_noise * ((lo - default) + (hi - lo) * self._uniform(E, self._hand_dofs))
        hand_q = torch.minimum(torch.maximum(hand_q, lo), hi)
        obj_pos = self._spawn + cfg.reset_position_noise * (2.0 * self._uniform(E, 3) - 1.0)
        obj_quat = self._random_rotations()
        q = torch.cat([hand_q, obj_pos, obj_quat], dim=1)
        sc.joint_q.copy_(torch.where(m, q, sc.joint_q))
        sc.joint_qd.copy_(torch.where(m, torch.zeros_like(sc.joint_qd), sc.joint_qd))
        sc.joint_target_q.copy_(torch.where(m, q, sc.joint_target_q))
        sc.reset_worlds(mask)
        self.goal_quat.copy_(torch.where(m, self._random_rotations(), self.goal_quat))
        self.actions.copy_(torch.where(m, self._actions_of(hand_q), self.actions))
        zero = torch.zeros((), device=self.device)
        self.episode_length_buf.copy_(torch.where(mask, 0, self.episode_length_buf))
        self.successes.copy_(torch.where(mask, zero, self.successes))

    def _actions_of(self, hand_q: torch.Tensor) -> torch.Tensor:
        """The actions whose targets are this hand pose (so last_actions is consistent after a reset)."""
        sc = self.scene
        q = hand_q[:, sc.actuated_index]
        return 2.0 * (q - sc.actuator_lower) / (sc.actuator_upper - sc.actuator_lower) - 1.0

    # ------------------------------------------------------------------------------------------ step
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        """One control step. On the GPU the torch work runs on Warp's stream (the one the physics graph and
        the DexRep kernels use), ordered after the caller's stream and before its next use of the results."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"ReorientEnv.step: actions must be ({self.num_envs}, {self.num_actions}), got "
                             f"{tuple(actions.shape)}")  # fmt: skip
        if self._stream is None:
            out = self._step(actions)
        else:
            caller = torch.cuda.current_stream(self.device)
            self._stream.wait_stream(caller)
            with torch.cuda.stream(self._stream):
                out = self._graphed_step(actions) if self.cfg.step_graph else self._step(actions)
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
        extras = {"time_outs": extras["time_outs"].clone(), "log": self.last_log}
        return self._obs, reward.clone(), done.clone(), extras

    def _step(self, actions: torch.Tensor):
        sc, cfg = self.scene, self.cfg
        self.actions.copy_(torch.clamp(actions, -1.0, 1.0))
        targets = sc.actuator_lower + 0.5 * (self.actions + 1.0) * (sc.actuator_upper - sc.actuator_lower)
        sc.set_targets(targets)
        sc.simulate(in_capture=self._capturing)
        self.episode_length_buf += 1

        unstable = self._unstable()
        obj = sc.body_q[:, sc.object_body]
        # an unstable world's pose is garbage: score it at the goal, then zero its reward and drop it from the logs
        obj_pos = torch.where(unstable[:, None], self._goal_pos, obj[:, :3])
        obj_quat = torch.where(unstable[:, None], self.goal_quat, obj[:, 3:7])
        r = mdp.reorient_reward(obj_pos, obj_quat, self._goal_pos, self.goal_quat, self.actions,
                                **dataclasses.asdict(cfg.reward))  # fmt: skip
        stable = ~unstable
        reward = torch.where(unstable, 0.0, r["reward"])
        success = r["success"] & stable
        self.successes += success.float()
        # success: a new goal, same episode
        self.goal_quat.copy_(torch.where(success[:, None], self._random_rotations(), self.goal_quat))
        time_out = self.episode_length_buf >= self.max_episode_length
        fell = r["fell"] & stable
        done = fell | time_out | unstable
        # per env, of the step just taken (read where done, before the resets below): the episode's outcome
        self.last_episode_success = success & ~fell  # final rotation within tolerance, object still on the hand
        self.last_episode_goals = self.successes.clone()  # goals reached in the episode (each re-drawn in place)
        self.last_episode_fell = fell  # the object dropped past the fall distance (not a timeout, not unstable)
        self.last_log = self._log(r, done, fell, unstable)
        self.last_reward_mean = reward.mean()
        self._reset_envs(done)
        self._compute_features()
        self._obs = self._observations()
        extras = {"time_outs": time_out & ~fell & stable, "log": self.last_log}
        return self._obs, reward, done, extras

    def _unstable(self) -> torch.Tensor:
        """Worlds whose state went non-finite or exploded, or whose physics dropped constraints (capacity
        overflow): reset and counted, never handed to the learner."""
        sc = self.scene
        unstable = ~torch.isfinite(sc.joint_q).all(1) | ~torch.isfinite(sc.joint_qd).all(1) | sc.overflowed
        return unstable | (sc.joint_qd.abs().amax(1) > self.cfg.max_joint_speed)

    def _log(self, r: dict, done, fell, unstable) -> dict[str, torch.Tensor]:
        """extras["log"]: per-episode metrics as running means over about num_envs recent episodes (device-only:
        no branch on whether any episode ended this step; rsl-rl averages every step's value over the iteration).
        Until num_envs episodes have finished it is the plain mean of all of them, so a fresh or resumed run logs
        its first episodes as they are instead of a curve that climbs from zero."""
        stable = ~unstable
        finished = done.float()
        n_done = finished.sum()
        w = n_done / (n_done + self._episodes_seen).clamp(min=1.0)
        self._episodes_seen.add_(n_done).clamp_(max=self.num_envs)
        episode = {
            "success_rate": self.last_episode_success.float(),
            # the authors' code's success rate (its `successes` flag): the episode reached at least one goal
            "goal_reached_rate": (self.last_episode_goals > 0).float(),
            "successes_per_episode": self.last_episode_goals,
            "fall_rate": fell.float(),
        }
        for k, v in episode.items():
            mean = (v * finished).sum() / n_done.clamp(min=1.0)
            self._episode_stats[k] += w * (mean - self._episode_stats[k])
        n_stable = stable.sum().clamp(min=1)
        log = {k: v.clone() for k, v in self._episode_stats.items()}
        # IsaacGym's "consecutive successes": goals reached in a row in the running episodes
        log["consecutive_successes"] = self.successes.mean()
        log["mean_theta"] = (r["theta"] * stable).sum() / n_stable
        log["episodes_done"] = n_done
        log["unstable_resets"] = unstable.sum()
        log["capacity_overflow_resets"] = self.scene.overflowed_count
        self._unstable_total += unstable.sum()
        log["unstable_resets_total"] = self._unstable_total.clone()
        for k, v in r["terms"].items():
            log[f"reward/{k}"] = (v * stable).sum() / n_stable
        return log

    def video_overlay(self, worlds: int) -> tuple[torch.Tensor, list[str]]:
        """What a rollout video (tasks/render.py) shows over the first ``worlds`` worlds: their goal rotations (the
        green ghosts) and a caption each (object, episode step, rotation to the goal, goals reached)."""
        sc, n = self.scene, worlds
        theta = quat.rotation_distance(sc.body_q[:n, sc.object_body, 3:7], self.goal_quat[:n]).tolist()
        ids, steps = sc.object_id[:n].tolist(), self.episode_length_buf[:n].tolist()
        goals = self.successes[:n].tolist()
        captions = [f"{sc.object_names[ids[w]]}  step {steps[w]}\nto goal {theta[w]:.2f} rad  goals {int(goals[w])}"
                    for w in range(n)]  # fmt: skip
        return self.goal_quat[:n], captions

    # ----------------------------------------------------------------------------------- observations
    def _compute_features(self) -> None:
        if not self._use_dexrep:
            return
        sc = self.scene
        self.dexrep.compute(sc.body_q, sc.body_q[:, sc.object_body], sc.object_id)
        if self.localgeo.mode == "cached":
            self.dexrep.gather_local_geo(self.localgeo())
        else:
            self.dexrep.gather_local_geo(self.localgeo(sc.body_q[:, sc.object_body], sc.object_id))

    def observation_slices(self) -> dict[str, tuple[str, slice]]:
        """Each feature set's place in the observation: name -> (group, columns); what eval.py --shuffle cuts."""
        slices = {"prop": ("prop", slice(None))}
        if self._use_dexrep:
            s = self.dexrep.surface.shape[1]
            slices |= {"surface": ("dexrep", slice(0, s)), "occupancy": ("dexrep", slice(s, None)),
                       "localgeo": ("localgeo", slice(None))}  # fmt: skip
        return slices

    def _observations(self) -> TensorDict:
        """Copies (rsl-rl keeps the previous observation while the next step runs)."""
        sc, cfg = self.scene, self.cfg
        n = self._hand_dofs
        q, qd = sc.joint_q[:, :n], sc.joint_qd[:, :n]
        obj = sc.body_q[:, sc.object_body]
        obj_vel = sc.body_qd[:, sc.object_body]
        tips = torch.cat([sc.body_q[:, self._fingertips], sc.body_qd[:, self._fingertips]], dim=-1)
        goal = torch.cat([self._goal_pos, self.goal_quat], dim=1)
        prop = torch.cat(
            [
                2.0 * (q - sc.hand_lower) / (sc.hand_upper - sc.hand_lower) - 1.0,  # 24
                cfg.vel_obs_scale * qd,  # 24
                cfg.force_obs_scale * sc.qfrc_actuator[:, :n],  # 24
                obj,  # 7
                obj_vel[:, :3],  # 3
                cfg.vel_obs_scale * obj_vel[:, 3:],  # 3
                goal,  # 7
                quat.quat_mul(obj[:, 3:7], quat.quat_conjugate(self.goal_quat)),  # 4
                tips.reshape(self.num_envs, -1),  # 5 x 13
                cfg.force_obs_scale * sc.body_parent_f[:, self._fingertips].reshape(self.num_envs, -1),  # 5 x 6
                self.actions,  # 20
            ],
            dim=1,
        )
        groups = {"prop": prop}
        if self._use_dexrep:
            groups["dexrep"] = torch.cat([wp.to_torch(self.dexrep.surface), wp.to_torch(self.dexrep.occupancy)], 1)
            groups["localgeo"] = wp.to_torch(self.dexrep.local_geo)
        clip = cfg.obs_clip
        groups = {k: torch.clamp(v, -clip, clip) for k, v in groups.items()}
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

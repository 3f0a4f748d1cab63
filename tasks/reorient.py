"""In-hand reorientation (docs/paper_fidelity.md): turn the object on the upturned palm to a random goal rotation.

    env = ReorientEnv(ReorientEnvCfg(num_envs=8192))       # an rsl-rl VecEnv
    obs = env.get_observations()                            # TensorDict: prop (211), dexrep (1080), localgeo (1280)
    obs, reward, done, extras = env.step(actions)           # actions (E, 20) in [-1, 1]

The task on :class:`HandEnv`: its resets (hand near its default pose, object above the palm, a random goal), its
reward (the authors': distance, rotation, action penalty, success bonus; a reached goal is re-drawn in place), the
fall termination and the per-episode outcome (goals reached, final pose, fall).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from dexrep_warp import quat
from dexrep_warp.config import DexRepConfig
from dexrep_warp.tasks import TaskSpec, agents, mdp
from dexrep_warp.tasks.hand_env import HandEnv, HandEnvCfg
from dexrep_warp.tasks.scene import SceneCfg, mount

OBS_PRESETS = {
    "dexrep": ("prop", "dexrep", "localgeo"),  # the paper's DexRep policy
    "base": ("prop",),  # the paper's Base: proprioception, object and goal state only
    # a student distilled from a dexrep teacher (run.py --teacher): it sees prop and the depth camera's features, the
    # teacher its own groups from the full cloud
    "dexrep_partial": ("prop", "dexrep", "localgeo", "dexrep_partial", "localgeo_partial"),
}
ROTATION_SAMPLERS = {"uniform": quat.random_quat, "authors": quat.random_quat_xy}
# observation_slices() of a DexRep policy, in order, then of the partial-cloud groups
FEATURE_SETS = ("prop", "surface", "occupancy", "localgeo", "surface_partial", "occupancy_partial", "localgeo_partial")
# per-episode outcomes (extras["log"], eval.py): the paper's success rate is goal_reached_rate (docs/paper_fidelity.md)
METRICS = ("goal_reached_rate", "goals_per_episode", "final_pose_rate", "fall_rate")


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


def authors_scene() -> SceneCfg:
    """The authors' reorientation scene (docs/paper_fidelity.md): every object scaled to a 4.86 cm bounding radius
    with friction 0.8, spawned 11 cm above the palm; the hand without gravity (the Shadow record's default)."""
    return SceneCfg(object_scale="authors", object_friction=0.8, spawn_offset=(0.0, -0.10, 0.11))


@dataclasses.dataclass
class ReorientEnvCfg(HandEnvCfg):
    """Defaults: the authors' task (the paper-comparable setup); ``reorient_real`` keeps the objects' real sizes."""

    dexrep: DexRepConfig = dataclasses.field(default_factory=lambda: DexRepConfig.paper("reorient"))
    scene: SceneCfg = dataclasses.field(default_factory=authors_scene)
    reset_position_noise: float = 0.01  # m, object spawn
    # spawn and goal rotations: "authors" (their code's, from IsaacGymEnvs: a rotation about x times one about y, each
    # angle uniform in [-pi, pi]; not uniform on SO(3)) or "uniform" on SO(3) (the paper's text: "random rotation")
    rotation_sampling: str = "authors"
    reset_dof_pos_noise: float = 0.2  # fraction of each joint's range
    goal_position_offset: tuple[float, float, float] = (0.0, 0.0, -0.04)  # goal position = spawn + this (authors)
    vel_obs_scale: float = 0.2
    force_obs_scale: float = 10.0
    reward: RewardCfg = dataclasses.field(default_factory=RewardCfg)


class ReorientEnv(HandEnv):
    """Batched Shadow-hand reorientation; implements rsl-rl 6.1's VecEnv interface."""

    obs_presets = OBS_PRESETS
    split_task = "reorient"

    def __init__(self, cfg: ReorientEnvCfg, verbose: bool = True):
        if cfg.rotation_sampling not in ROTATION_SAMPLERS:
            raise ValueError(f"ReorientEnv: rotation_sampling={cfg.rotation_sampling!r}; use one of "
                             f"{sorted(ROTATION_SAMPLERS)}")  # fmt: skip
        if len(cfg.scene.hands) != 1:
            raise ValueError(f"ReorientEnv: one hand in scene.hands, got {len(cfg.scene.hands)}")
        super().__init__(cfg, verbose)

    def _init_task(self) -> None:
        sc, E, dev = self.scene, self.num_envs, self.device
        self._spawn = torch.tensor(sc.spawn_pos, dtype=torch.float32, device=dev).expand(E, 3)
        self._goal_pos = self._spawn + torch.tensor(self.cfg.goal_position_offset, dtype=torch.float32, device=dev)
        hand = sc.hands[0]
        self._fingertips = torch.tensor(hand.body_indices(hand.cfg.fingertips, "ReorientEnv fingertips"),
                                        dtype=torch.long, device=dev)  # fmt: skip
        self.goal_quat = torch.zeros(E, 4, device=dev)
        self.successes = torch.zeros(E, device=dev)  # goals reached this episode

    def _random_rotations(self) -> torch.Tensor:
        """(E, 4) spawn or goal rotations, as ReorientEnvCfg.rotation_sampling says."""
        return ROTATION_SAMPLERS[self.cfg.rotation_sampling](self.num_envs, self._gen, self.device)

    # ------------------------------------------------------------------------------------------ reset
    def _reset_task(self, mask: torch.Tensor) -> None:
        """The hand near its default pose, the object above the palm, a new goal."""
        cfg, E = self.cfg, self.num_envs
        m = mask[:, None]
        hand_q = self._reset_hands(cfg.reset_dof_pos_noise)
        obj_pos = self._spawn + cfg.reset_position_noise * (2.0 * self._uniform(E, 3) - 1.0)
        self._place(mask, hand_q, obj_pos, self._random_rotations())
        self.goal_quat.copy_(torch.where(m, self._random_rotations(), self.goal_quat))
        self.successes.copy_(torch.where(mask, torch.zeros((), device=self.device), self.successes))

    # ------------------------------------------------------------------------------------------- step
    def _evaluate(self, unstable: torch.Tensor):
        sc, cfg = self.scene, self.cfg
        obj = sc.body_q[:, sc.object_body]
        # an unstable world's pose is garbage: score it at the goal (HandEnv zeroes its reward and drops it)
        obj_pos = torch.where(unstable[:, None], self._goal_pos, obj[:, :3])
        obj_quat = torch.where(unstable[:, None], self.goal_quat, obj[:, 3:7])
        r = mdp.reorient_reward(obj_pos, obj_quat, self._goal_pos, self.goal_quat, self.actions,
                                **dataclasses.asdict(cfg.reward))  # fmt: skip
        stable = ~unstable
        success = r["success"] & stable
        self.successes += success.float()
        # success: a new goal, same episode
        self.goal_quat.copy_(torch.where(success[:, None], self._random_rotations(), self.goal_quat))
        fell = r["fell"] & stable
        # the outcome of the episode, read where it ends this step (before the resets)
        outcome = {
            # the authors' code's success rate (its `successes` flag): the episode reached at least one goal
            "goal_reached_rate": (self.successes > 0).float(),
            "goals_per_episode": self.successes.clone(),  # each goal is re-drawn in place when reached
            "final_pose_rate": (success & ~fell).float(),  # the paper's text: within tolerance at the last step
            "fall_rate": fell.float(),  # dropped past the fall distance (not a timeout, not unstable)
        }
        n_stable = stable.sum().clamp(min=1)
        step_log = {
            "consecutive_successes": self.successes.mean(),  # IsaacGym's: goals in a row in the running episodes
            "mean_theta": (r["theta"] * stable).sum() / n_stable,
        }
        for k, v in r["terms"].items():
            step_log[f"reward/{k}"] = (v * stable).sum() / n_stable
        return r["reward"], fell, outcome, step_log

    def video_overlay(self, worlds: int) -> tuple[torch.Tensor, list[str]]:
        """The goal rotations of the first ``worlds`` worlds (the green ghosts) and a caption each (object, episode
        step, rotation to the goal, goals reached)."""
        sc, n = self.scene, worlds
        theta = quat.rotation_distance(sc.body_q[:n, sc.object_body, 3:7], self.goal_quat[:n]).tolist()
        ids, steps = sc.object_id[:n].tolist(), self.episode_length_buf[:n].tolist()
        goals = self.successes[:n].tolist()
        captions = [f"{sc.object_names[ids[w]]}  step {steps[w]}\nto goal {theta[w]:.2f} rad  goals {int(goals[w])}"
                    for w in range(n)]  # fmt: skip
        return self.goal_quat[:n], captions

    # ----------------------------------------------------------------------------------- observations
    def _task_observations(self) -> dict[str, torch.Tensor]:
        """prop: the authors' layout (211 for the Shadow hand): joint positions scaled to [-1, 1], 0.2 x velocities,
        10 x actuator forces, the object's pose, velocity and 0.2 x angular velocity, the goal pose, the object-to-goal
        rotation, fingertip poses and velocities, 10 x fingertip forces and torques, the last actions."""
        sc, cfg = self.scene, self.cfg
        n = sc.hand_dofs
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
        return {"prop": prop}


# ------------------------------------------------------------------------------------------------- registry
# each hand palm up, and where the object spawns: from the palm origin, world axes, 11 cm above the palm's face
_S = math.sqrt(0.5)
PALM_UP = {
    "shadow": ({}, (0.0, -0.10, 0.11)),  # the asset's own placement; the authors' spawn
    # the palm faces +x of its frame with the fingers along +z, and the asset turns it by pi about z: this mount puts
    # the face up and the fingers towards -x, its root welded; the palm's centre is then 4.75 cm along +x and its face
    # 1.1 cm above the palm origin (measured on the converted model)
    "allegro": ({"rot": (_S, 0.0, -_S, 0.0), "fixed_base": True}, (0.0475, 0.0, 0.12)),
}


def _env_cfg(hand: str = "shadow", real_size: bool = False) -> ReorientEnvCfg:
    cfg = ReorientEnvCfg()
    placement, spawn = PALM_UP[hand]
    cfg.scene.hands = (mount(hand, **placement),)
    cfg.scene.spawn_offset = spawn
    if real_size:
        cfg.scene.object_scale = "real"
    return cfg


def _agent(preset: str, env_cfg: ReorientEnvCfg):
    return agents.for_groups(preset, OBS_PRESETS[env_cfg.obs])


_COMMON = dict(env=ReorientEnv, agent=_agent, hands=tuple(PALM_UP), obs_presets=OBS_PRESETS, presets=agents.PRESETS,
               metrics=METRICS, feature_sets=FEATURE_SETS)  # fmt: skip
TASKS = {
    "reorient": TaskSpec(name="reorient", env_cfg=_env_cfg, **_COMMON),
    # the harder row: the YCB objects at their real sizes (4-18 cm, 9 g - 1.2 kg), everything else as "reorient"
    "reorient_real": TaskSpec(
        name="reorient_real", env_cfg=lambda hand="shadow": _env_cfg(hand, real_size=True), **_COMMON
    ),
}

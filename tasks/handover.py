"""Two-hand handover (docs/paper_fidelity.md): one Shadow hand throws the object, the other catches it and brings it to
a goal position between them.

    env = HandoverEnv(HandoverEnvCfg(num_envs=4096, obs="dual"))  # an rsl-rl VecEnv
    obs, reward, done, extras = env.step(actions)                 # actions (E, 40): 0:20 throwing, 20:40 catching

The authors' scene in this model's frame: the throwing hand mounted as the asset places it, the catching hand 1 m
along the throwing hand's fingers, turned by pi about z, so both palms face up and the fingers point at each other; a
table under both, 0.4 m below the hand roots. The object starts on the throwing palm (+-1 cm, an Rx.Ry rotation); the
goal is 0.25 m towards the catching hand, drawn once per episode with a random rotation. An episode ends after 75
steps or when the object falls 0.34 m below its start (the authors' z <= 0.2 with the start at 0.54).
"""

from __future__ import annotations

import dataclasses

import torch

from dexrep_warp import quat
from dexrep_warp.config import DexRepConfig
from dexrep_warp.tasks import TaskSpec, agents
from dexrep_warp.tasks.hand_env import HandEnv, HandEnvCfg
from dexrep_warp.tasks.scene import SceneCfg, TableCfg, mount

OBS_PRESETS = {
    "base": ("prop",),
    "throw": ("prop", "dexrep_throw", "localgeo_throw"),  # DexRep of the throwing hand
    "catch": ("prop", "dexrep_catch", "localgeo_catch"),  # of the catching hand
    "dual": ("prop", "dexrep_throw", "localgeo_throw", "dexrep_catch", "localgeo_catch"),
    # a student of a dual teacher (run.py --teacher): one depth camera per hand
    "dual_partial": (
        "prop",
        "dexrep_throw",
        "localgeo_throw",
        "dexrep_catch",
        "localgeo_catch",
        "dexrep_partial_throw",
        "localgeo_partial_throw",
        "dexrep_partial_catch",
        "localgeo_partial_catch",
    ),
}
FEATURE_SETS = ("prop", *(f"{kind}_{hand}" for hand in ("throw", "catch") for kind in ("surface", "occupancy",
                "localgeo", "surface_partial", "occupancy_partial", "localgeo_partial")))  # fmt: skip
# per-episode outcomes: goal_reached_rate is the authors' sticky success flag (the object within 0.02 m of the goal at
# least once), final_pose_rate the same test at the episode's last step
METRICS = ("goal_reached_rate", "final_pose_rate", "fall_rate")
REWARDS = ("authors", "paper")
# The catching hand's mount: its root 1 m from the throwing hand's root, along the throwing hand's fingers (-y of the
# asset frame, whose hand root sits at (1, 1.25, 0.15)), turned by pi about z: p -> Rz(pi) p + (2, 1.5, 0)
CATCH_POSE = {"pos": (2.0, 1.5, 0.0), "rot": (0.0, 0.0, 1.0, 0.0)}


@dataclasses.dataclass
class HandoverRewardCfg:
    """``authors``: exp(-0.2 (50 d + theta)) (their code; its 250 bonus never fires: its condition is d <= 0);
    ``paper``: exp(-10 d) + 250 [d <= success_tolerance]."""

    kind: str = "authors"
    success_tolerance: float = 0.02  # m
    success_bonus: float = 250.0  # the paper's reward only


def handover_scene() -> SceneCfg:
    """The authors' objects (4.86 cm bounding radius, 0.1 kg), the two hands, the table."""
    return SceneCfg(
        hands=(mount("shadow", prefix="throw"), mount("shadow", prefix="catch", **CATCH_POSE)),
        table=TableCfg(top=-0.25, center=(1.0, 0.75), half_extents=(0.3, 0.75, 0.02)),
        spawn_offset=(0.0, -0.10, 0.05),  # on the throwing palm (the authors': hand root + (0, -0.39, 0.04))
        object_scale="authors",
        object_mass=0.1,
    )


@dataclasses.dataclass
class HandoverEnvCfg(HandEnvCfg):
    obs: str = "dual"
    episode_length: int = 75
    dexrep: DexRepConfig = dataclasses.field(default_factory=lambda: DexRepConfig.paper("handover"))
    scene: SceneCfg = dataclasses.field(default_factory=handover_scene)
    reset_position_noise: float = 0.01  # m, object start
    reset_dof_pos_noise: float = 0.2  # fraction of each joint's range
    goal_position_offset: tuple[float, float, float] = (0.0, -0.25, 0.0)  # goal position = start + this
    fall_depth: float = 0.34  # m below the start: the episode ends
    force_obs_scale: float = 10.0
    reward: HandoverRewardCfg = dataclasses.field(default_factory=HandoverRewardCfg)


class HandoverEnv(HandEnv):
    """Batched two-Shadow-hand handover; implements rsl-rl 6.1's VecEnv interface."""

    obs_presets = OBS_PRESETS
    split_task = "handover"

    def __init__(self, cfg: HandoverEnvCfg, verbose: bool = True):
        if [m.prefix for m in cfg.scene.hands] != ["throw", "catch"]:
            raise ValueError(f"HandoverEnv: scene.hands must be the 'throw' and 'catch' hands, got "
                             f"{[m.prefix for m in cfg.scene.hands]}")  # fmt: skip
        if cfg.reward.kind not in REWARDS:
            raise ValueError(f"HandoverEnv: reward.kind={cfg.reward.kind!r}; use one of {REWARDS}")
        super().__init__(cfg, verbose)

    def _init_task(self) -> None:
        sc, E, dev = self.scene, self.num_envs, self.device
        self._start = torch.tensor(sc.spawn_pos, dtype=torch.float32, device=dev).expand(E, 3)
        self._goal_pos = self._start + torch.tensor(self.cfg.goal_position_offset, dtype=torch.float32, device=dev)
        self._fingertips = [torch.tensor(h.body_indices(h.cfg.fingertips, f"HandoverEnv {h.name} fingertips"),
                                         dtype=torch.long, device=dev) for h in sc.hands]  # fmt: skip
        self.goal_quat = torch.zeros(E, 4, device=dev)
        self.reached = torch.zeros(E, dtype=torch.bool, device=dev)  # the sticky success flag

    def _camera_target(self, hand_index: int):
        """The throwing hand's camera looks at the object's start, the catching hand's at the goal."""
        start = torch.tensor(self.scene.spawn_pos, dtype=torch.float64)
        return (start + torch.tensor(self.cfg.goal_position_offset, dtype=torch.float64) * hand_index).tolist()

    def _reset_task(self, mask: torch.Tensor) -> None:
        cfg, E = self.cfg, self.num_envs
        m = mask[:, None]
        hand_q = self._reset_hands(cfg.reset_dof_pos_noise)
        obj_pos = self._start + cfg.reset_position_noise * (2.0 * self._uniform(E, 3) - 1.0)
        self._place(mask, hand_q, obj_pos, quat.random_quat_xy(E, self._gen, self.device))
        self.goal_quat.copy_(torch.where(m, quat.random_quat(E, self._gen, self.device), self.goal_quat))
        self.reached.copy_(self.reached & ~mask)

    def _evaluate(self, unstable: torch.Tensor):
        sc, cfg = self.scene, self.cfg
        obj = sc.body_q[:, sc.object_body]
        d = torch.linalg.norm(obj[:, :3] - self._goal_pos, dim=-1)
        theta = quat.rotation_distance(obj[:, 3:7], self.goal_quat)
        stable = ~unstable
        d = torch.where(stable, d, torch.ones_like(d))  # an unstable world's pose is garbage: far from the goal
        at_goal = (d < cfg.reward.success_tolerance) & stable
        if cfg.reward.kind == "authors":
            reward = torch.exp(-0.2 * (50.0 * d + theta))
        else:
            reward = torch.exp(-10.0 * d) + cfg.reward.success_bonus * at_goal.float()
        self.reached |= at_goal
        fell = (obj[:, 2] < self._start[:, 2] - cfg.fall_depth) & stable
        outcome = {"goal_reached_rate": self.reached.float(), "final_pose_rate": (at_goal & ~fell).float(),
                   "fall_rate": fell.float()}  # fmt: skip
        n_stable = stable.sum().clamp(min=1)
        step_log = {
            "mean_goal_distance": (d * stable).sum() / n_stable,
            "mean_theta": (theta * stable).sum() / n_stable,
        }
        return reward, fell, outcome, step_log

    def _task_observations(self) -> dict[str, torch.Tensor]:
        """prop (338): per hand (throwing, catching) joint positions, velocities, 10 x actuator forces (24 each),
        fingertip poses and velocities (5 x 13) and last actions (20); then the object's pose, linear and angular
        velocity, the goal pose and the object-to-goal rotation (24). The authors' layout, each hand's fingertips its
        own (their code read the catching hand's fingertips from the throwing hand)."""
        sc, cfg = self.scene, self.cfg
        parts = []
        for h, tips in zip(sc.hands, self._fingertips):
            state = torch.cat([sc.body_q[:, tips], sc.body_qd[:, tips]], dim=-1).reshape(self.num_envs, -1)
            force = cfg.force_obs_scale * sc.qfrc_actuator[:, h.dofs]
            parts += [sc.joint_q[:, h.coords], sc.joint_qd[:, h.dofs], force, state, self.actions[:, h.actuators]]
        obj = sc.body_q[:, sc.object_body]
        vel = sc.body_qd[:, sc.object_body]
        goal = torch.cat([self._goal_pos, self.goal_quat], dim=1)
        parts += [obj, vel, goal, quat.quat_mul(obj[:, 3:7], quat.quat_conjugate(self.goal_quat))]
        return {"prop": torch.cat(parts, dim=1)}

    def video_overlay(self, worlds: int):
        sc, n = self.scene, worlds
        d = torch.linalg.norm(sc.body_q[:n, sc.object_body, :3] - self._goal_pos[:n], dim=-1).tolist()
        ids, steps = sc.object_id[:n].tolist(), self.episode_length_buf[:n].tolist()
        captions = [f"{sc.object_names[ids[w]]}  step {steps[w]}\nto goal {100 * d[w]:.1f} cm" for w in range(n)]
        return self.goal_quat[:n], captions


# ------------------------------------------------------------------------------------------------- registry
def _env_cfg(hand: str = "shadow") -> HandoverEnvCfg:
    cfg = HandoverEnvCfg()
    cfg.scene.hands = tuple(mount(hand, prefix=m.prefix, pos=m.pos, rot=m.rot) for m in cfg.scene.hands)
    return cfg


def _agent(preset: str, env_cfg: HandoverEnvCfg):
    return agents.for_groups(preset, OBS_PRESETS[env_cfg.obs], hidden_dims=(1024, 1024, 512))


TASKS = {
    "handover": TaskSpec(
        name="handover",
        env_cfg=_env_cfg,
        env=HandoverEnv,
        agent=_agent,
        hands=("shadow",),
        obs_presets=OBS_PRESETS,
        presets=agents.PRESETS,
        metrics=METRICS,
        feature_sets=FEATURE_SETS,
    ),  # fmt: skip
}

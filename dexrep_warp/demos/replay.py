"""Demos replayed in the grasp env: reset to a demo's first frame, step its joints as position targets, keep it if the
object ends lifted and held, and record the (observation, action) pairs (docs/demos.md).

    env = GraspEnv(GraspEnvCfg(num_envs=len(demos), objects=tuple(d["object"] for d in demos), device="cpu"))
    result = replay_demos(env, [load_demo(p) for p in paths])   # ReplayResult: kept demos' pairs, per-demo outcome

``demo_actions(q)`` turns a demo's joints (its own joint order) into the [-1, 1] actions of the 30 position actuators.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dexrep_warp.demos.retarget import JOINTS, adroit_xml
from dexrep_warp.demos.split import check_train_object


def actuator_ranges() -> tuple[np.ndarray, np.ndarray]:
    """The control ranges of adroit_relocate.xml's 30 position actuators, in the demos' joint order."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    lo, hi = np.zeros(len(JOINTS)), np.zeros(len(JOINTS))
    for a in range(m.nu):
        joint = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[a, 0])
        i = JOINTS.index(joint)
        lo[i], hi[i] = m.actuator_ctrlrange[a]
    return lo, hi


def demo_actions(q: np.ndarray) -> np.ndarray:
    """(T, 30) demo joints -> (T, 30) actions in [-1, 1]: the position targets scaled as the hand envs scale them
    (-1 -> the actuator's lower control limit, +1 -> its upper one)."""
    lo, hi = actuator_ranges()
    return np.clip(2.0 * (np.asarray(q) - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def tendon_limits() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """adroit_relocate.xml's limited fixed tendons that bind inside the joint ranges (each finger's distal coupling,
    0.00705 J0 - 0.00805 J1 in [-0.001, 0.001]: J0 follows 1.14 J1 within 0.14 rad), as rows of a matrix ``A`` over
    the demos' joints with ``lo <= A q <= hi``, and the joint ranges (lower, upper)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    joint = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j): j for j in range(m.njnt)}
    lower = np.array([m.jnt_range[joint[n], 0] for n in JOINTS])
    upper = np.array([m.jnt_range[joint[n], 1] for n in JOINTS])
    rows, lo, hi = [], [], []
    for t in range(m.ntendon):
        if not m.tendon_limited[t]:
            continue
        a = np.zeros(len(JOINTS))
        for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
            if m.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT:
                break
            a[JOINTS.index(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.wrap_objid[w]))] = m.wrap_prm[w]
        else:
            span = np.maximum(a * lower, a * upper).sum(), np.minimum(a * lower, a * upper).sum()
            if span[1] < m.tendon_range[t, 0] or span[0] > m.tendon_range[t, 1]:  # binds somewhere in the box
                rows.append(a)
                lo.append(m.tendon_range[t, 0])
                hi.append(m.tendon_range[t, 1])
    return np.array(rows), np.array(lo), np.array(hi), lower, upper


def project_to_tendons(q: np.ndarray, iterations: int = 50) -> np.ndarray:
    """(T, 30) demo joints moved onto the model's tendon limits and joint ranges (``tendon_limits``) by alternating
    projections: the retargeting bounds each joint alone, so its distal joints can break the coupling the simulated
    tendons enforce, and the fingers then stop short of their targets."""
    A, lo, hi, lower, upper = tendon_limits()
    q = np.clip(np.array(q, dtype=np.float64), lower, upper)
    norm = (A * A).sum(1)
    for _ in range(iterations):
        v = q @ A.T
        excess = v - np.clip(v, lo, hi)
        if not np.any(excess):
            break
        q = np.clip(q - (excess / norm) @ A, lower, upper)
    return q


def resample(q: np.ndarray, fps: float, control_dt: float) -> np.ndarray:
    """(T, J) joints at ``fps`` -> the targets of the control steps that play them in real time: linear
    interpolation at t = k control_dt for k = 1 .. round((T - 1) / (fps control_dt)) (the last one the last frame;
    frame 0 is the reset state)."""
    q = np.asarray(q, dtype=np.float64)
    duration = (len(q) - 1) / fps
    steps = max(1, round(duration / control_dt))
    t = np.minimum(np.arange(1, steps + 1) * control_dt * fps, len(q) - 1)
    i = np.minimum(np.floor(t).astype(int), len(q) - 2)
    w = (t - i)[:, None]
    return (1.0 - w) * q[i] + w * q[i + 1] if len(q) > 1 else np.repeat(q, steps, axis=0)


FINGER_JOINTS = JOINTS[8:]  # the fingers' and thumb's joints (after the arm's six and the wrist's two)


def grip_targets(q: np.ndarray, held: np.ndarray, grip: float, lead: int) -> np.ndarray:
    """(T, 30) demo joints -> targets that squeeze: from ``lead`` frames before the object leaves the table (the first
    ``held`` frame) on, each finger joint is driven ``grip`` x its demo change from the first frame to that one
    further, ramped in linearly. The retargeted fingertips only touch the surface, where position servos press with
    no force; this closes them past it along the demo's own closing motion."""
    q = np.array(q, dtype=np.float64)
    lifted = np.flatnonzero(held)
    if grip == 0.0 or not len(lifted):
        return q
    lift = int(lifted[0])
    fingers = [JOINTS.index(n) for n in FINGER_JOINTS]
    closing = q[lift, fingers] - q[0, fingers]
    ramp = np.clip((np.arange(len(q)) - (lift - lead)) / max(lead, 1), 0.0, 1.0)
    q[:, fingers] += grip * ramp[:, None] * closing
    return q


@dataclasses.dataclass
class ReplayCfg:
    hold_steps: int = 50  # control steps (0.5 s at 100 Hz) at the last frame's targets after the demo
    min_lift: float = 0.03  # m: the object's rise above its start at the end of the hold that keeps a demo
    speed: float = 0.5  # of the demo's real time: the arm's servos lag a fast approach (docs/demos.md)
    grip: float = 0.5  # grip_targets: the fingers closed this much further than the demo from before lift-off on
    grip_lead: int = 5  # frames before lift-off that the grip ramps in over


@dataclasses.dataclass
class ReplayResult:
    """Per demo: its object, whether it was kept, the object's rise at the end (m), its highest rise, the steps
    replayed; ``pairs``: the kept demos' observations per group (N, dim), ``actions`` (N, 30) and ``demo`` (N,)
    (the index of the demo each pair comes from)."""

    objects: list[str]
    kept: np.ndarray
    lift: np.ndarray
    max_lift: np.ndarray
    steps: np.ndarray
    pairs: dict[str, np.ndarray]
    actions: np.ndarray
    demo: np.ndarray


def replay_demos(env, demos: list[dict], cfg: ReplayCfg | None = None) -> ReplayResult:
    """Replay ``demos`` (``load_demo`` dicts) in the grasp env ``env``, up to ``env.num_envs`` at a time (env e plays
    demo e of a batch; the other envs replay the batch's first demo and are ignored). Grasp test objects are refused.

    Each env is reset to its demo's first frame (``GraspEnv.reset_to``: the object at ``object_pose[0]``, the hand at
    ``q[0]``); the demo's joints, resampled to the env's control rate, are the position targets of the following
    steps, then the last frame's targets are held for ``hold_steps``. A demo is kept if its env ran to the end
    without a reset (no fall, no unstable physics) and the object is ``min_lift`` above its start. Every step's
    (observation before it, action) is recorded; the kept demos' pairs are returned."""
    import torch

    cfg = cfg or ReplayCfg()
    if not demos:
        raise ValueError("replay_demos: no demos given")
    for d in demos:
        check_train_object(d["object"])  # the test split never enters the demos
    names = env.scene.object_names
    missing = sorted({d["object"] for d in demos} - set(names))
    if missing:
        raise ValueError(f"replay_demos: the env has no object {missing}; build it with cfg.objects including them")
    perm = [JOINTS.index(n) for n in env.joint_names]  # demo joint order -> the env's hand coordinates
    control_dt = env.scene.cfg.control_dt
    E, dev = env.num_envs, env.device
    kept, lift, max_lift, steps = [], [], [], []
    pairs: dict[str, list[np.ndarray]] = {}
    actions_out, demo_out = [], []
    for first in range(0, len(demos), E):
        batch = demos[first : first + E]
        slots = batch + [batch[0]] * (E - len(batch))
        joints = [project_to_tendons(d["q"])[:, perm] for d in slots]
        squeezed = [project_to_tendons(grip_targets(d["q"], d["held"], cfg.grip, cfg.grip_lead))[:, perm]
                    for d in slots]  # fmt: skip
        targets = [resample(q, d["fps"] * cfg.speed, control_dt) for q, d in zip(squeezed, slots)]
        length = np.array([len(t) + cfg.hold_steps for t in targets])
        if length.max() > env.max_episode_length:
            raise ValueError(f"replay_demos: a demo needs {length.max()} steps, the env's episodes have "
                             f"{env.max_episode_length}; raise env.episode_length or lower hold_steps")  # fmt: skip
        ids = torch.tensor([names.index(d["object"]) for d in slots], device=dev)
        q0 = torch.tensor(np.stack([q[0] for q in joints]), dtype=torch.float32, device=dev)
        pose = np.stack([d["object_pose"][0] for d in slots])
        pose = np.concatenate([pose[:, :3], pose[:, 4:7], pose[:, 3:4]], 1)  # (w, x, y, z) -> (x, y, z, w)
        obs = env.reset_to(ids, q0, torch.tensor(pose, dtype=torch.float32, device=dev))
        start = env.scene.body_q[:, env.scene.object_body, 2].clone()
        alive = torch.ones(E, dtype=torch.bool, device=dev)
        highest, final = torch.zeros(E, device=dev), torch.zeros(E, device=dev)
        ends = torch.as_tensor(length, device=dev)
        record: dict[str, list] = {g: [] for g in obs.keys()}
        rec_actions, rec_mask = [], []
        for k in range(int(length.max())):
            q = torch.tensor(np.stack([t[min(k, len(t) - 1)] for t in targets]), dtype=torch.float32, device=dev)
            action = env._actions_of(q)
            active = alive & (k < ends)
            for g in record:
                record[g].append(obs[g].cpu().numpy())
            rec_actions.append(action.cpu().numpy())
            rec_mask.append(active.cpu().numpy())
            obs, _, done, _ = env.step(action)
            alive &= ~(done & active)  # a reset before its end (fall, unstable, time-out) drops the demo
            rise = env.scene.body_q[:, env.scene.object_body, 2] - start
            highest = torch.where(active & alive, torch.maximum(highest, rise), highest)
            final = torch.where(ends == k + 1, rise, final)
        mask = np.stack(rec_mask)  # (steps, E)
        for e in range(len(batch)):
            ok = bool(alive[e]) and float(final[e]) >= cfg.min_lift
            kept.append(ok)
            lift.append(float(final[e]))
            max_lift.append(float(highest[e]))
            steps.append(int(length[e]))
            if ok:
                rows = mask[:, e]
                for g in record:
                    pairs.setdefault(g, []).append(np.stack(record[g])[rows, e])
                actions_out.append(np.stack(rec_actions)[rows, e])
                demo_out.append(np.full(int(rows.sum()), first + e))
    dims = {g: env.get_observations()[g].shape[1] for g in env.get_observations().keys()}
    return ReplayResult(
        objects=[d["object"] for d in demos],
        kept=np.array(kept),
        lift=np.array(lift),
        max_lift=np.array(max_lift),
        steps=np.array(steps),
        pairs={g: np.concatenate(v) if v else np.zeros((0, dims[g]), np.float32) for g, v in pairs.items()}
        or {g: np.zeros((0, n), np.float32) for g, n in dims.items()},
        actions=np.concatenate(actions_out) if actions_out else np.zeros((0, env.num_actions), np.float32),
        demo=np.concatenate(demo_out) if demo_out else np.zeros(0, np.int64),
    )

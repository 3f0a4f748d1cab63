"""Demos replayed in the grasp env: reset to a demo's first frame, step its joints as position targets, keep it if the
object ends lifted and held, and record the (observation, action) pairs (docs/demos.md).

    env = GraspEnv(GraspEnvCfg(num_envs=len(demos), objects=tuple(d["object"] for d in demos), device="cpu"))
    result = replay_demos(env, [load_demo(p) for p in paths])   # ReplayResult: kept demos' pairs, per-demo outcome

``demo_actions(q)`` turns a demo's joints (its own joint order) into the [-1, 1] actions of the 30 position actuators.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dexrep_warp.demos.retarget import ARM, JOINTS, adroit_xml, project_to_tendons, tendon_limits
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


def lead_targets(q: np.ndarray, frames: float, joints: list[int]) -> np.ndarray:
    """(T, J) demo joints with the columns ``joints`` taken ``frames`` later (linear interpolation, held at the last
    frame): a PD servo follows a target moving at speed v a distance v kd / kp behind, so aiming the arm that far
    ahead of the demo puts it on the demo's path."""
    q = np.array(q, dtype=np.float64)
    t = np.arange(len(q), dtype=np.float64)
    ahead = np.minimum(t + frames, len(q) - 1)
    for j in joints:
        q[:, j] = np.interp(ahead, t, q[:, j])
    return q


def settle_targets(targets: np.ndarray, held: np.ndarray, rate: float, settle: int) -> np.ndarray:
    """(K, J) resampled targets (``resample`` at ``rate`` demo frames per control step) with the target of the last
    frame before the object leaves the table (the first ``held`` frame) repeated ``settle`` more steps: the arm's
    servos lag a moving target by centimetres, so the hand would reach the grasp late and lift before it closed."""
    lifted = np.flatnonzero(held)
    if settle == 0 or not len(lifted) or lifted[0] == 0:
        return targets
    k = min(max(round((lifted[0] - 1) / rate) - 1, 0), len(targets) - 1)  # the step whose target is that frame
    return np.concatenate([targets[: k + 1], np.repeat(targets[k : k + 1], settle, axis=0), targets[k + 1 :]])


def _finger_columns(finger: str) -> list[int]:
    return [j for j, n in enumerate(JOINTS) if n.startswith(finger.upper() + "J")]


def squeeze_offsets(demo: dict, force: float, touch: float, retargeter=None) -> np.ndarray:
    """(30,) joint offsets (demo order) that make the fingertips touching the object press on it with ``force`` (N).

    At the last frame before the object leaves the table, each fingertip sphere within ``touch`` (m) of the object's
    surface gets the offset J^T (force n) / kp on its finger's joints: n the inward surface normal at the sphere's
    nearest surface point, J the sphere centre's Jacobian in those joints, kp their servos' gains. A position servo
    stopped at the surface with its target offset by dq exerts kp dq = J^T F, the torque of the fingertip force F:
    the retargeted fingertips only touch the surface, where servos tracking them press with no force. Zero for a
    demo that never lifts its object. ``retargeter``: an ``AdroitRetargeter`` for the kinematics (one is built)."""
    import mujoco
    from scipy.spatial.transform import Rotation

    from dexrep_warp.demos.myodm import FINGERS, TIP_INDEX, object_mesh, to_object_frame
    from dexrep_warp.demos.retarget import AdroitRetargeter

    if not (np.isfinite(force) and force >= 0 and np.isfinite(touch) and touch >= 0):
        raise ValueError(f"squeeze_offsets: force {force} N, touch {touch} m; give numbers >= 0")
    offsets = np.zeros(len(JOINTS))
    lifted = np.flatnonzero(demo["held"])
    if force == 0.0 or not len(lifted) or lifted[0] == 0:
        return offsets
    t = int(lifted[0]) - 1
    rt = retargeter or AdroitRetargeter(scale=1.0)
    q = project_to_tendons(np.asarray(demo["q"], np.float64))[t]
    points, jac = rt.keypoints(q, jacobian=True)
    pose = np.asarray(demo["object_pose"], np.float64)[t]
    tips = points[list(TIP_INDEX)]
    dist, _, normal = object_mesh(demo["object"]).signed_distance(to_object_frame(tips[None], pose[None])[0])
    inward = -Rotation.from_quat(pose[[4, 5, 6, 3]]).apply(normal)  # object frame -> world
    m = rt.model
    kp = np.zeros(len(JOINTS))
    for a in range(m.nu):
        kp[JOINTS.index(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[a, 0]))] = m.actuator_gainprm[
            a, 0
        ]
    for i, (f, k) in enumerate(zip(FINGERS, TIP_INDEX)):
        if dist[i] - rt.tip_radius[i] > touch:
            continue
        cols = _finger_columns(f)
        offsets[cols] = jac[k][:, cols].T @ (force * inward[i]) / kp[cols]
    return offsets


def squeeze_targets(q: np.ndarray, held: np.ndarray, offsets: np.ndarray, lead: int) -> np.ndarray:
    """(T, 30) demo joints + ``offsets`` (``squeeze_offsets``), ramped in linearly over the ``lead`` frames up to the
    last frame before the object leaves the table (the first ``held`` frame) and kept from there on."""
    q = np.array(q, dtype=np.float64)
    lifted = np.flatnonzero(held)
    if not len(lifted):
        return q
    last = int(lifted[0]) - 1
    ramp = np.clip((np.arange(len(q)) - (last - lead)) / max(lead, 1), 0.0, 1.0)
    return q + ramp[:, None] * np.asarray(offsets)[None]


@dataclasses.dataclass
class ReplayCfg:
    hold_steps: int = 50  # control steps (0.5 s at 100 Hz) at the last targets after the demo and the raise
    min_lift: float = 0.03  # m: the object's rise above its start at the end of the hold that keeps a demo
    speed: float = 0.5  # of the demo's real time: the arm's servos lag a fast approach (docs/demos.md)
    squeeze: float = 5.0  # N each fingertip within touch presses with from before lift-off on (squeeze_offsets)
    touch: float = 0.02  # m: a fingertip sphere this close to the surface before lift-off squeezes
    squeeze_lead: int = 5  # frames up to the last one before lift-off that the squeeze ramps in over
    # s the arm's targets run ahead of the played targets (lead_targets, after the settle pause: a paused target
    # needs no lead): the arm servos' kd / kp
    arm_lead: float = 0.1
    settle_steps: int = 50  # control steps the targets pause at the last frame before lift-off (settle_targets)
    raise_height: float = 0.05  # m the forearm rises after the demo's last frame (raise_targets) ...
    raise_steps: int = 50  # ... over this many control steps, before the hold


def noisy_copy(demo: dict, sigma: float, rng: np.random.Generator, knot_s: float = 0.2) -> dict:
    """A copy of ``demo`` whose joints carry correlated noise (the paper's "correlated sampling"): per joint, Gaussian
    knots every ``knot_s`` seconds of the demo, linearly interpolated, with std ``sigma`` times half the joint's range
    (``joint_lower`` / ``joint_upper``), zero at the first frame (the reset state stays the demo's), the result kept
    within the range. Replayed like the demo, the copies that still lift are further demonstrations of the object."""
    q = np.asarray(demo["q"], np.float64)
    lower, upper = np.asarray(demo["joint_lower"], np.float64), np.asarray(demo["joint_upper"], np.float64)
    if not (np.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"noisy_copy: sigma {sigma}: give a number >= 0 (a fraction of each joint's half range)")
    t = np.arange(len(q)) / float(demo["fps"])
    knots_t = np.arange(0.0, t[-1] + knot_s, knot_s)
    knots = rng.normal(0.0, 1.0, (len(knots_t), q.shape[1]))
    knots[0] = 0.0
    noise = np.stack([np.interp(t, knots_t, knots[:, j]) for j in range(q.shape[1])], axis=1)
    out = dict(demo)
    out["q"] = np.clip(q + sigma * 0.5 * (upper - lower) * noise, lower, upper)
    return out


def raise_targets(targets: np.ndarray, height: float, steps: int) -> np.ndarray:
    """(K, 30) targets followed by ``steps`` more that raise the forearm's vertical slide (ARTy, world +z) by ``height``
    (m) from the last target, linearly, kept within its range: the retargeted hand follows the object's surface, not
    its height (the wrist rises a median 3 cm while GRAB's objects rise 4-10 cm; the slide starts at its lower end in
    many demos), so a replayed grasp is lifted clear of the table before it is judged."""
    if steps == 0 or height == 0.0:
        return targets
    j = JOINTS.index("ARTy")
    lower, upper = tendon_limits()[3:]
    up = np.repeat(targets[-1:], steps, axis=0)
    up[:, j] = np.clip(up[:, j] + height * np.arange(1, steps + 1) / steps, lower[j], upper[j])
    return np.concatenate([targets, up])


def replay_targets(demo: dict, cfg: ReplayCfg, control_dt: float, offsets: np.ndarray | None = None) -> np.ndarray:
    """(K, 30) the position targets (demo joint order) of the K control steps ``replay_demos`` plays ``demo`` for:
    the demo with ``offsets`` squeezed in (``squeeze_targets``; None: none), on the tendon couplings, at ``cfg.speed``
    (``resample``), paused before lift-off (``settle_targets``), then the forearm raised (``raise_targets``) and held
    ``hold_steps``; the arm's columns run ``arm_lead`` ahead (``lead_targets``, last: a paused target needs no
    lead)."""
    q = np.asarray(demo["q"], np.float64)
    if offsets is not None:
        q = squeeze_targets(q, demo["held"], offsets, cfg.squeeze_lead)
    rate = demo["fps"] * cfg.speed * control_dt
    played = settle_targets(resample(project_to_tendons(q), demo["fps"] * cfg.speed, control_dt), demo["held"], rate,
                            cfg.settle_steps)  # fmt: skip
    played = raise_targets(played, cfg.raise_height, cfg.raise_steps)
    played = np.concatenate([played, np.repeat(played[-1:], cfg.hold_steps, axis=0)])
    return lead_targets(played, cfg.arm_lead / control_dt, [JOINTS.index(n) for n in ARM])


def replay_steps(demo: dict, cfg: ReplayCfg, control_dt: float) -> int:
    """The control steps ``replay_demos`` plays ``demo`` for (the env's episodes must be longer: an episode's
    time-out resets the env at its last step)."""
    return len(replay_targets(demo, cfg, control_dt))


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
    retargeter = None
    if cfg.squeeze > 0 and any(np.asarray(d["held"]).any() for d in demos):
        from dexrep_warp.demos.retarget import AdroitRetargeter

        retargeter = AdroitRetargeter(scale=1.0)  # its MuJoCo kinematics only
    offsets = {id(d): squeeze_offsets(d, cfg.squeeze, cfg.touch, retargeter) for d in demos}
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
        targets = [replay_targets(d, cfg, control_dt, offsets[id(d)])[:, perm] for d in slots]
        q0 = torch.tensor(np.stack([project_to_tendons(d["q"])[0, perm] for d in slots]), dtype=torch.float32,
                          device=dev)  # fmt: skip
        length = np.array([len(t) for t in targets])
        if length.max() >= env.max_episode_length:  # the time-out at an episode's last step resets the env
            raise ValueError(f"replay_demos: a demo needs {length.max()} steps, the env's episodes have "
                             f"{env.max_episode_length}; raise env.episode_length above it")  # fmt: skip
        ids = torch.tensor([names.index(d["object"]) for d in slots], device=dev)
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
            # the env's own clamp, applied here so that the pairs hold the actions it acted on (a squeezed finger's
            # target may lie past its joint's range: the servo then pushes towards the range's end)
            action = env._actions_of(q).clamp(-1.0, 1.0)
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

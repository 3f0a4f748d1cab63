"""Human keypoints -> Adroit joints, per frame, as the paper writes it: min_q sum_i w_i ||v_R,i(q) - k_i v_H,i||^2.

The vectors (DexPilot-style, indices into ``myodm.KEYPOINT_NAMES``):

- finger-to-wrist (20): the wrist to each finger's base, middle and distal joint and its tip;
- finger-to-finger (7): the thumb tip to the four other tips, and ff-mf, mf-rf, rf-lf between neighbouring tips;
- finger-to-object (5): each fingertip's nearest point on the object's surface to the fingertip.

Scale factors k_i (the size difference of the hands): the hand vectors (finger-to-wrist and finger-to-finger) take
one factor, ``hand_scale()``: the Adroit's hand length over the MyoHand's, both from the wrist's flexion axis through
the middle finger's joints to its tip in the models' straight poses (193.6 / 174.5 mm = 1.11; the fingers alone are
nearly equal, 94 / 93 mm, the Adroit's palm is longer, 99.6 / 81.5 mm). The object vectors take k = 1: the object is
the same in both worlds, so a fingertip has to be where the human's was to touch it there. They aim the centre of
the Adroit's fingertip sphere (the distal capsule's end cap, radius 7.05 mm, thumb 9.18 mm) at the human tip's
nearest surface point plus the sphere's radius and the tip's distance along the surface normal; a human tip inside
the object (the MyoHand is a skeleton with no finger pulp, so its tips often sit a few mm inside) counts as
touching it, so the robot's target is never inside.

Each frame is one bounded least-squares problem over the 30 joints (the arm's 6 DOFs stand in for the wrist pose)
solved by scipy's ``least_squares`` (trust region reflective) within the joints' ranges, warm-started from the
previous frame, with a smoothness term ``smooth * ||q_t - q_{t-1}||^2``. Positions come from MuJoCo's
``mj_kinematics`` and the Jacobians from ``mj_jac`` on gymnasium-robotics' ``adroit_relocate.xml``, so the gradient
is analytic. The human keypoints are placed in the Adroit world with the object (``myodm``: the two worlds coincide).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dexrep_warp.assets.sources import ROBOTS, package_dir
from dexrep_warp.demos.myodm import (
    FINGERS,
    KEYPOINT_NAMES,
    LINKS,
    TIP_INDEX,
    WRIST_INDEX,
    HumanDemo,
    MyoHandKinematics,
    keypoint_index,
    object_mesh,
    to_object_frame,
    to_world,
)

# The Adroit's 30 joints (the hand record dexrep_warp/hands/adroit.py: 30 actuators, one per joint, same order)
JOINTS = (
    ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz", "WRJ1", "WRJ0")
    + tuple(f"FFJ{i}" for i in (3, 2, 1, 0))
    + tuple(f"MFJ{i}" for i in (3, 2, 1, 0))
    + tuple(f"RFJ{i}" for i in (3, 2, 1, 0))
    + tuple(f"LFJ{i}" for i in (4, 3, 2, 1, 0))
    + tuple(f"THJ{i}" for i in (4, 3, 2, 1, 0))
)
ARM = JOINTS[:6]
# The Adroit's matching keypoints (body; the tips are the distal capsules' end caps, found in __init__): the wrist is
# the palm's origin (WRJ0, the flexion axis); per finger its base (MCP; thumb CMC), middle and distal joints
_ADROIT_FINGER = {
    "ff": ("ffproximal", "ffmiddle", "ffdistal"),
    "mf": ("mfproximal", "mfmiddle", "mfdistal"),
    "rf": ("rfproximal", "rfmiddle", "rfdistal"),
    "lf": ("lfproximal", "lfmiddle", "lfdistal"),
    "th": ("thbase", "thhub", "thdistal"),
}
ADROIT_BODIES = ("palm",) + tuple(
    _ADROIT_FINGER[f][min(i, 2)] for f in FINGERS for i, _ in enumerate(LINKS)
)  # a tip lives on its distal body

WRIST_VECTORS = tuple((WRIST_INDEX, k) for k in range(1, len(KEYPOINT_NAMES)))
FINGER_VECTORS = tuple((keypoint_index("th_tip"), keypoint_index(f"{f}_tip")) for f in FINGERS[:4]) + tuple(
    (keypoint_index(f"{a}_tip"), keypoint_index(f"{b}_tip")) for a, b in zip(FINGERS[:3], FINGERS[1:4])
)
VECTOR_GROUPS = ("wrist", "finger", "object")
WEIGHTS = VECTOR_GROUPS + ("penetration", "tendon")
# per residual group; "penetration" weighs the depth (m) of a fingertip sphere below a tangent plane of the surface,
# "tendon" how far (rad, along the coupling's normal in joint space) a finger's distal pair is outside its tendon
# band: stiff, so the solution lies on the couplings the simulated tendons enforce (then projected exactly)
DEFAULT_WEIGHTS = {"wrist": 1.0, "finger": 1.0, "object": 16.0, "penetration": 100.0, "tendon": 1e4}


def adroit_xml():
    src = ROBOTS["adroit_hand"]
    path = package_dir(src.module) / src.mjcf
    if not path.is_file():
        raise ValueError(f"Adroit model not found: {path}")
    return path


@functools.cache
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


@dataclass
class Retargeted:
    """Per-frame Adroit joints and errors for one HumanDemo (T frames, 50 Hz).

    q: (T, 30) joint positions (JOINTS order; m for the arm's slides, rad otherwise) in adroit_relocate.xml's world,
        where the object has the HumanDemo's ``object_pose``.
    keypoints: (T, 21, 3) the Adroit's keypoints in the object frame.
    vector_error: (T, 3) per group (wrist, finger, object) the mean ||v_R - k v_H|| (m).
    keypoint_error: (T,) mean distance (m) of the 21 keypoints to the human's, scaled by k about the wrist and
        rigidly aligned to them (Kabsch): the hand's shape, without its pose.
    tip_distance: (T, 5) signed distance (m) of each Adroit fingertip (sphere) to the object surface; the
        penetration depth is ``max(0, -tip_distance)``.
    cost: (T,) the objective at the solution; at_bounds: (T,) how many of the arm's 6 joints end on a range limit;
    evaluations: (T,) residual evaluations per frame; lower, upper: (30,) the bounds: the joint ranges less the
        model's limit margin.
    """

    q: np.ndarray
    keypoints: np.ndarray
    vector_error: np.ndarray
    keypoint_error: np.ndarray
    tip_distance: np.ndarray
    cost: np.ndarray
    at_bounds: np.ndarray
    evaluations: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    settings: dict = field(default_factory=dict)

    @property
    def penetration(self) -> np.ndarray:
        return np.maximum(0.0, -self.tip_distance)


def kabsch_error(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between point sets (K, 3) after the rigid motion of ``b`` that best fits it to ``a``."""
    ca, cb = a - a.mean(0), b - b.mean(0)
    u, _, vt = np.linalg.svd(cb.T @ ca)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    return float(np.linalg.norm(cb @ rot - ca, axis=1).mean())


class AdroitRetargeter:
    """Retarget HumanDemos to the Adroit. weights: per vector group; smooth: the weight of ||q_t - q_{t-1}||^2
    (m^2 per rad^2 or m^2: a 0.1 rad step costs as much as a (0.1 sqrt(smooth)) m vector error); press: how far (m)
    the fingertip spheres' targets and non-penetration planes sit inside the surface, so that position servos
    tracking the demo squeeze the object instead of resting on it."""

    def __init__(
        self,
        weights: dict | None = None,
        smooth: float = 3e-2,
        scale: float | None = None,
        max_nfev: int = 100,
        refine: int = 2,
        press: float = 0.0,
    ):
        import mujoco

        self._mj = mujoco
        self.weights = dict(DEFAULT_WEIGHTS) | dict(weights or {})
        if set(self.weights) != set(WEIGHTS) or not all(np.isfinite(v) and v >= 0 for v in self.weights.values()):
            raise ValueError(f"weights {weights}: give non-negative numbers for {', '.join(WEIGHTS)}")
        if not (np.isfinite(smooth) and smooth >= 0):
            raise ValueError(f"smooth {smooth}: give a number >= 0")
        if not (np.isfinite(press) and 0.0 <= press < 0.007):
            raise ValueError(f"press {press}: give metres in [0, 0.007) (less than a fingertip's radius)")
        self.smooth, self.max_nfev, self.refine, self.press = float(smooth), int(max_nfev), int(refine), float(press)
        self.model = mujoco.MjModel.from_xml_path(str(adroit_xml()))
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINTS]
        if min(jid) < 0:
            raise ValueError(f"{adroit_xml()}: missing joints {[n for n, j in zip(JOINTS, jid) if j < 0]}")
        self.qadr = m.jnt_qposadr[jid]
        self.dadr = m.jnt_dofadr[jid]
        # MuJoCo's limit constraints act within jnt_margin (0.01 m or rad on every Adroit joint) of a range's end and
        # hold a servo targeted at the end that far inside: a frame on the vertical slide's lower limit (common: the
        # forearm cannot go lower) would replay 1 cm high. The bounds are the ranges less the margin.
        margin = m.jnt_margin[jid]
        self.lower, self.upper = m.jnt_range[jid, 0] + margin, m.jnt_range[jid, 1] - margin
        self.body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in ADROIT_BODIES])
        self.offset = np.zeros((len(ADROIT_BODIES), 3))
        self.tip_radius = np.zeros(len(FINGERS))
        for f, k in zip(FINGERS, TIP_INDEX):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"C_{f}distal")
            if g < 0 or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE or m.geom_bodyid[g] != self.body[k]:
                raise ValueError(f"{adroit_xml()}: no capsule C_{f}distal on {ADROIT_BODIES[k]}")
            axis = np.zeros(3)
            mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, m.geom_size[g, 1]]), m.geom_quat[g])
            self.offset[k] = m.geom_pos[g] + axis
            self.tip_radius[FINGERS.index(f)] = m.geom_size[g, 0]
        self.pairs = np.array(WRIST_VECTORS + FINGER_VECTORS)
        # the tendon bands as unit rows: A q within [lo, hi] with |A_i| = 1, so an excess is a distance in joint space
        A, lo, hi, _, _ = tendon_limits()
        norm = np.linalg.norm(A, axis=1)
        self.tendon_rows, self.tendon_lo, self.tendon_hi = A / norm[:, None], lo / norm, hi / norm
        self._jacp = np.zeros((3, m.nv))
        self._cache_key = None
        self.scale = float(scale) if scale is not None else self.hand_scale()
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale {scale}: give a positive number")

    # ----- kinematics
    def keypoints(self, q: np.ndarray, jacobian: bool = False):
        """(30,) joints -> (21, 3) world keypoints [and their (21, 3, 30) Jacobians]."""
        key = (q.tobytes(), jacobian)
        if self._cache_key == key:
            return self._cache
        mj, m, d = self._mj, self.model, self.data
        d.qpos[self.qadr] = q
        mj.mj_kinematics(m, d)
        xmat = d.xmat[self.body].reshape(-1, 3, 3)
        pts = d.xpos[self.body] + np.einsum("kij,kj->ki", xmat, self.offset)
        out = pts
        if jacobian:
            mj.mj_comPos(m, d)  # mj_jac reads the bodies' subtree centres of mass
            jac = np.zeros((len(pts), 3, 30))
            for k, (b, p) in enumerate(zip(self.body, pts)):
                mj.mj_jac(m, d, self._jacp, None, p, int(b))
                jac[k] = self._jacp[:, self.dadr]
            out = (pts, jac)
        self._cache_key, self._cache = key, out
        return out

    def hand_scale(self) -> float:
        """Adroit / MyoHand hand length: the wrist through the middle finger's base, middle and distal joints to its
        tip, in both models' zero poses (the fingers straight)."""
        chain = [keypoint_index(n) for n in ("wrist", "mf_base", "mf_middle", "mf_distal", "mf_tip")]

        def length(p):
            return float(np.linalg.norm(np.diff(p[chain], axis=0), axis=1).sum())

        robot = self.keypoints(np.clip(np.zeros(30), self.lower, self.upper))
        human = MyoHandKinematics().keypoints(np.zeros((1, 29)))[0]
        return length(robot) / length(human)

    # ----- the objective
    def _targets(self, demo: HumanDemo) -> list[tuple]:
        """Per frame, in the world: the scaled human hand vectors (27, 3), the fingertip-sphere centres' targets
        (5, 3), and the non-penetration planes: the fingertip each one holds back (P,), a point on it (P, 3) and its
        outward normal (P, 3); to start with, the tangent planes at the human tips' nearest surface points."""
        human = demo.keypoints_world()
        hand = self.scale * (human[:, self.pairs[:, 1]] - human[:, self.pairs[:, 0]])
        # the sphere centre's height over the surface: the human tip's, plus the radius, less the press
        lift = np.maximum(demo.tip_distance, 0.0) + self.tip_radius - self.press
        local = demo.tip_points + lift[..., None] * demo.tip_normals
        tip = to_world(local, demo.object_pose)
        surface = to_world(demo.tip_points, demo.object_pose)
        rot = Rotation.from_quat(demo.object_pose[:, [4, 5, 6, 3]]).as_matrix()
        normal = np.einsum("tij,tkj->tki", rot, demo.tip_normals)
        which = np.arange(len(FINGERS))
        return [(hand[t], tip[t], (which, surface[t], normal[t])) for t in range(len(hand))]

    def _residual(self, q, target, q_prev, smooth, want_jac):
        hand_target, tip_target, (which, surface, normal) = target
        pts = self.keypoints(q, jacobian=want_jac)
        pts, jac = pts if want_jac else (pts, None)
        pairs, tips = self.pairs, np.array(TIP_INDEX)
        n_w = len(WRIST_VECTORS)
        sw = np.where(np.arange(len(pairs)) < n_w, np.sqrt(self.weights["wrist"]), np.sqrt(self.weights["finger"]))
        so, ss, sp = np.sqrt(self.weights["object"]), np.sqrt(smooth), np.sqrt(self.weights["penetration"])
        # how deep each fingertip sphere reaches below its planes
        held = tips[which]
        depth = self.tip_radius[which] - self.press - np.einsum("kj,kj->k", pts[held] - surface, normal)
        inside = depth > 0.0
        st = np.sqrt(self.weights["tendon"])
        v = self.tendon_rows @ q
        excess = v - np.clip(v, self.tendon_lo, self.tendon_hi)
        r = np.concatenate(
            [
                (sw[:, None] * (pts[pairs[:, 1]] - pts[pairs[:, 0]] - hand_target)).ravel(),
                (so * (pts[tips] - tip_target)).ravel(),
                sp * np.where(inside, depth, 0.0),
                st * excess,
                ss * (q - q_prev),
            ]
        )
        if not want_jac:
            return r
        j = np.concatenate(
            [
                (sw[:, None, None] * (jac[pairs[:, 1]] - jac[pairs[:, 0]])).reshape(-1, 30),
                (so * jac[tips]).reshape(-1, 30),
                -sp * inside[:, None] * np.einsum("kj,kjd->kd", normal, jac[held]),
                st * (excess != 0.0)[:, None] * self.tendon_rows,
                ss * np.eye(30),
            ]
        )
        return r, j

    def initial_pose(self) -> np.ndarray:
        """The first frame's start: the model's zero pose inside the joint ranges (arm centred, fingers straight)."""
        return np.clip(np.zeros(30), self.lower, self.upper)

    def _solve(self, q_prev, target, smooth, max_nfev):
        """One frame: bounded least squares (trust region reflective) from ``q_prev`` with the analytic Jacobian."""
        return least_squares(
            lambda x: self._residual(x, target, q_prev, smooth, want_jac=False),
            np.clip(q_prev, self.lower, self.upper),
            jac=lambda x: self._residual(x, target, q_prev, smooth, want_jac=True)[1],
            bounds=(self.lower, self.upper),
            method="trf",
            max_nfev=max_nfev,
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
        )

    def placement_cost(self, demo: HumanDemo, keyframes: int = 3) -> float:
        """The objective summed over a few frames spread over the demo, each solved alone from the zero pose."""
        targets = self._targets(demo)
        frames = np.unique(np.linspace(0, len(demo.frames) - 1, keyframes).round().astype(int))
        return float(sum(self._solve(self.initial_pose(), targets[t], 0.0, self.max_nfev).cost for t in frames))

    def choose_placement(
        self, demo: HumanDemo, yaws_deg=tuple(range(-60, 61, 15)), shifts=()
    ) -> tuple[HumanDemo, list[tuple[float, float, float, float]]]:
        """Where the Adroit's arm follows the demo best: the scene turned about the vertical by each of ``yaws_deg``
        with the object starting at the world origin (where adroit_relocate.xml puts its object), then moved by each
        of ``shifts`` (m) along x and y around the best so far; the lowest ``placement_cost`` wins. Returns the
        placed demo and the (cost, yaw, x, y) of every candidate tried.

        Both hands come in from -y, so the yaws stay within 60 degrees of the clip's own; shifts seldom matter (the
        arm's slides absorb them until one reaches its range), so by default there are none."""
        tried = []
        for yaw in np.deg2rad(yaws_deg):
            tried.append((self.placement_cost(demo.placed(yaw, 0.0, 0.0)), float(yaw), 0.0, 0.0))
        best = min(tried)
        for step in shifts:
            _, yaw, x0, y0 = best
            for dx, dy in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step)):
                x, y = x0 + dx, y0 + dy
                tried.append((self.placement_cost(demo.placed(yaw, x, y)), yaw, x, y))
            best = min(tried)
        # near-ties are common (the arm's own joints absorb a small turn): among the candidates within 0.1 % of the
        # best, the one closest to the clip's own placement
        low = min(tried)[0]
        _, yaw, x, y = min((c for c in tried if c[0] <= low * 1.001), key=lambda c: (abs(c[1]), abs(c[2]) + abs(c[3])))
        return demo.placed(yaw, x, y), tried

    def _planes_at(self, demo: HumanDemo, q: np.ndarray, t: int):
        """Tangent planes at the nearest surface points of the fingertip spheres that cut the mesh, or None."""
        pose = demo.object_pose[t : t + 1]
        centres = to_object_frame(self.keypoints(q)[None, list(TIP_INDEX)], pose)[0]
        sd, closest, normal = object_mesh(demo.object).signed_distance(centres)
        cut = np.nonzero(sd < self.tip_radius - self.press - 1e-4)[0]
        if len(cut) == 0:
            return None
        rot = Rotation.from_quat(pose[0, [4, 5, 6, 3]]).as_matrix()
        return cut, closest[cut] @ rot.T + pose[0, :3], normal[cut] @ rot.T

    def retarget(self, demo: HumanDemo, q0: np.ndarray | None = None) -> Retargeted:
        targets = self._targets(demo)
        T = len(demo.frames)
        q_prev = self.initial_pose() if q0 is None else np.clip(np.asarray(q0, np.float64), self.lower, self.upper)
        qs = np.zeros((T, 30))
        cost, nfev, at_bounds = np.zeros(T), np.zeros(T, np.int64), np.zeros(T, np.int64)
        for t in range(T):
            # the first frame starts from the zero pose: no smoothness toward it, more iterations
            smooth, nfev_max = (self.smooth, self.max_nfev) if t > 0 else (0.0, 5 * self.max_nfev)
            sol = self._solve(q_prev, targets[t], smooth, nfev_max)
            used = sol.nfev
            for _ in range(self.refine):
                # the tangent planes hold only near the human's contact points: where a fingertip sphere still
                # cuts the mesh, add the plane at its own nearest surface point and solve again from here
                more = self._planes_at(demo, sol.x, t)
                if more is None:
                    break
                hand, tip, (which, surface, normal) = targets[t]
                targets[t] = (hand, tip, tuple(np.concatenate([a, b]) for a, b in zip((which, surface, normal), more)))
                sol = self._solve(q_prev, targets[t], smooth, nfev_max)
                used += sol.nfev
            # the stiff tendon term leaves an excess of ~1e-4 rad at most: the projection puts the frame on the bands
            x = project_to_tendons(sol.x[None])[0] if self.weights["tendon"] > 0 else sol.x
            qs[t], cost[t], nfev[t] = x, sol.cost, used
            arm = slice(0, len(ARM))  # fingers rest on their limits when straight; the arm's limits are the news
            at_bounds[t] = int(np.sum((x[arm] <= self.lower[arm] + 1e-6) | (x[arm] >= self.upper[arm] - 1e-6)))
            q_prev = x
        return self._report(demo, qs, targets, cost, at_bounds, nfev)

    def _report(self, demo, qs, targets, cost, at_bounds, nfev) -> Retargeted:
        T = len(qs)
        robot = np.stack([self.keypoints(q) for q in qs])
        human = demo.keypoints_world()
        n_w = len(WRIST_VECTORS)
        pairs = self.pairs
        hand_target = np.stack([t[0] for t in targets])
        tip_target = np.stack([t[1] for t in targets])
        v_err = np.linalg.norm(robot[:, pairs[:, 1]] - robot[:, pairs[:, 0]] - hand_target, axis=-1)
        tips = np.array(TIP_INDEX)
        robot_local = to_object_frame(robot, demo.object_pose)
        obj = object_mesh(demo.object)
        sd, _, _ = obj.signed_distance(robot_local[:, tips].reshape(-1, 3))
        tip_distance = sd.reshape(T, 5) - self.tip_radius
        o_err = np.linalg.norm(robot[:, tips] - tip_target, axis=-1)
        vector_error = np.stack([v_err[:, :n_w].mean(1), v_err[:, n_w:].mean(1), o_err.mean(1)], axis=1)
        scaled = human[:, :1] + self.scale * (human - human[:, :1])
        kp_err = np.array([kabsch_error(robot[t], scaled[t]) for t in range(T)])
        return Retargeted(
            q=qs,
            keypoints=robot_local,
            vector_error=vector_error,
            keypoint_error=kp_err,
            tip_distance=tip_distance,
            cost=cost,
            at_bounds=at_bounds,
            evaluations=nfev,
            lower=self.lower.copy(),
            upper=self.upper.copy(),
            settings={"weights": dict(self.weights), "smooth": self.smooth, "scale": self.scale, "press": self.press},
        )

"""The reorientation env on Warp's CPU device (4 worlds, 2 objects): the real Newton / mujoco_warp code path."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import torch
import warp as wp
from scipy.spatial.transform import Rotation

from dexrep_warp import localgeo as lg
from dexrep_warp import quat
from dexrep_warp.assets import manifest as mf
from dexrep_warp.tasks.hand_env import StepTimer
from dexrep_warp.tasks.reorient import FEATURE_SETS, ReorientEnv, ReorientEnvCfg, authors_scene
from dexrep_warp.tasks.scene import HandMountCfg, SceneCfg

OBJECTS = ("009_gelatin_box", "013_apple")  # 1 and 9 convex parts: the worlds differ in mesh-geom count
E = 4


@pytest.fixture(scope="module")
def encoder_path(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("enc") / "encoder.pt"
    lg.save_encoder(path, lg.PointNetEncoder())
    return str(path)


def make_env(encoder_path, seed=0, **kw):
    cfg = ReorientEnvCfg(num_envs=E, device="cpu", seed=seed, objects=OBJECTS, localgeo_encoder=encoder_path, **kw)
    return ReorientEnv(cfg, verbose=False)


@pytest.fixture(scope="module")
def env(encoder_path):
    return make_env(encoder_path)


def random_actions(rng):
    return torch.tensor(rng.uniform(-1, 1, size=(E, 20)), dtype=torch.float32)


def test_observation_groups_shapes_and_layout(env, rng):
    obs, reward, done, extras = env.step(random_actions(rng))
    assert {k: tuple(v.shape) for k, v in obs.items()} == {"prop": (E, 211), "dexrep": (E, 1080), "localgeo": (E, 1280)}
    for k, v in obs.items():
        assert torch.isfinite(v).all(), k
        assert v.abs().max() <= env.cfg.obs_clip
    prop, sc = obs["prop"], env.scene
    obj = sc.body_q[:, sc.object_body]
    np.testing.assert_allclose(prop[:, 72:79].numpy(), obj.clamp(-5, 5).numpy(), atol=1e-6)  # object pose
    np.testing.assert_allclose(prop[:, -20:].numpy(), env.actions.numpy(), atol=1e-6)  # last actions
    # occupancy is binary, surface distances in [0, 1], the object lies in the grid (it sits on the palm)
    occ = obs["dexrep"][:, 80:]
    assert set(occ.unique().tolist()) <= {0.0, 1.0} and (occ.sum(1) > 0).all()
    dist = obs["dexrep"][:, 60:80]
    assert (dist >= 0).all() and (dist <= 1).all()
    # the named feature sets (what eval.py --shuffle cuts) tile the groups exactly
    slices = env.observation_slices()
    assert list(slices) == ["prop", "surface", "occupancy", "localgeo"]
    # eval.py checks --shuffle names against FEATURE_SETS before building an env; the partial ones need a student
    assert tuple(slices) == tuple(s for s in FEATURE_SETS if "partial" not in s)
    widths = {k: obs[g][:, cols].shape[1] for k, (g, cols) in slices.items()}
    assert widths == {"prop": 211, "surface": 80, "occupancy": 1000, "localgeo": 1280}
    assert tuple(reward.shape) == (E,) and done.dtype == torch.bool
    assert set(extras) >= {"time_outs", "log"}
    logged = ("final_pose_rate", "goal_reached_rate", "goals_per_episode", "consecutive_successes", "mean_theta")
    for key in (*logged, "unstable_resets"):
        assert key in extras["log"]


def test_reward_matches_numpy_recomputation(env, rng):
    env.step(random_actions(rng))
    goal_before = env.goal_quat.clone()
    actions = random_actions(rng)
    _, reward, done, _ = env.step(actions)
    sc, r = env.scene, env.cfg.reward
    keep = (~done & (env.goal_quat == goal_before).all(1)).numpy()  # neither reset nor a new goal
    assert keep.any()
    obj = sc.body_q[:, sc.object_body].numpy().astype(np.float64)
    d = np.linalg.norm(obj[:, :3] - env._goal_pos.numpy(), axis=1)
    theta = (Rotation.from_quat(obj[:, 3:7]) * Rotation.from_quat(goal_before.numpy()).inv()).magnitude()
    expected = r.dist_scale * d + 1.0 / (theta + r.rot_eps) + r.action_penalty * (actions.numpy() ** 2).sum(1)
    expected += r.success_bonus * (theta <= r.success_tolerance)
    np.testing.assert_allclose(reward.numpy()[keep], expected[keep], rtol=1e-4, atol=1e-4)


def test_success_draws_a_new_goal_without_reset(env, rng):
    env.step(random_actions(rng))
    sc = env.scene
    env.goal_quat.copy_(sc.body_q[:, sc.object_body, 3:7])  # the object already matches its goal
    length_before = env.episode_length_buf.clone()
    goal_before = env.goal_quat.clone()
    successes_before = env.successes.clone()
    tolerance = env.cfg.reward.success_tolerance
    env.cfg.reward.success_tolerance = 0.5  # the object may roll a little during the step
    try:
        _, reward, done, _ = env.step(env.actions.clone())  # hold the current targets
    finally:
        env.cfg.reward.success_tolerance = tolerance
    hit = ~done
    assert hit.any()
    assert (env.successes[hit] == successes_before[hit] + 1).all()
    assert (reward[hit] > env.cfg.reward.success_bonus - 20).all()
    assert ((env.goal_quat[hit] - goal_before[hit]).abs().amax(1) > 1e-3).all()  # a new goal
    assert (env.episode_length_buf[hit] == length_before[hit] + 1).all()  # same episode


def test_fall_and_timeout_resets(env, rng):
    env.step(random_actions(rng))
    sc = env.scene
    q = sc.joint_q.clone()
    q[0, sc.object_q_start + 2] -= 0.5  # env 0: the object is far below the palm
    sc.joint_q.copy_(q)
    env.episode_length_buf[1] = env.max_episode_length - 1  # env 1: last step of its episode
    env.successes[:2] = torch.tensor([0.0, 2.0])  # env 0 reached no goal, env 1 two
    before = env._episode_stats["goal_reached_rate"].clone()
    seen_before = float(env._episodes_seen)
    _, _, done, extras = env.step(torch.zeros(E, 20))
    assert done[0] and not extras["time_outs"][0]
    assert done[1] and extras["time_outs"][1]
    fell = env.last_episode["fall_rate"]
    assert fell[0] == 1 and fell[1] == 0  # what eval.py counts as a fall
    # the authors' success rate: a running mean over finished episodes of "reached at least one goal"
    goals = env.last_episode["goals_per_episode"]
    reached = env.last_episode["goal_reached_rate"][done]
    assert torch.equal(reached, (goals[done] > 0).float())
    assert goals[0] == 0 and goals[1] >= 2
    n = float(done.sum())
    expected = before + n / (n + min(seen_before, E)) * (reached.mean() - before)
    assert float(extras["log"]["goal_reached_rate"]) == pytest.approx(float(expected))
    assert env.episode_length_buf[0] == 0 and env.episode_length_buf[1] == 0
    spawn = torch.tensor(sc.spawn_pos, dtype=torch.float32)
    for e in (0, 1):  # re-spawned above the palm
        assert (sc.body_q[e, sc.object_body, :3] - spawn).abs().max() <= env.cfg.reset_position_noise + 1e-5


def test_first_finished_episodes_are_logged_as_they_are(env):
    # as at the start of a run or a resume: no episode counted yet
    env._episodes_seen.zero_()
    for v in env._episode_stats.values():
        v.zero_()
    env.episode_length_buf[1] = env.max_episode_length - 1
    env.successes[1] = 2.0
    _, _, done, extras = env.step(torch.zeros(E, 20))
    assert done[1]
    reached = env.last_episode["goal_reached_rate"][done].mean()
    assert reached > 0
    # the mean of the episodes that finished, not a running mean pulled towards its zero start
    assert float(extras["log"]["goal_reached_rate"]) == pytest.approx(float(reached))
    assert float(env._episodes_seen) == float(done.sum())


def test_object_dropped_beside_the_palm_ends_the_episode(env):
    """A drop passes the fall distance before it lands: the hand model's floor, 0.14 m below the palm, used to catch
    the object 0.23 m from the goal (under the 0.24 m fall distance) and the episode ran on with it on the floor."""
    sc = env.scene
    palm_z = float(sc.spawn_pos[2] - sc.cfg.spawn_offset[2])
    assert sc.floor_z == pytest.approx(palm_z - sc.cfg.floor_below_palm)
    env.step(torch.zeros(E, 20))
    q = sc.joint_q.clone()
    q[0, sc.object_q_start] += 0.12  # env 0: beside the palm, in the air
    sc.joint_q.copy_(q)
    for _ in range(30):
        z = float(sc.body_q[0, sc.object_body, 2])
        _, _, done, extras = env.step(torch.zeros(E, 20))
        if done[0]:
            break
    assert done[0] and not extras["time_outs"][0], "the dropped object's episode did not end"
    assert z > sc.floor_z + 0.1  # it ended in the air, not on the floor


def test_unstable_env_is_reset_counted_and_not_passed_on(env, rng):
    env.step(random_actions(rng))
    sc = env.scene
    before = int(env._unstable_total)
    qd = sc.joint_qd.clone()
    qd[2, 0] = float("nan")
    sc.joint_qd.copy_(qd)
    obs, reward, done, extras = env.step(torch.zeros(E, 20))
    assert done[2] and not extras["time_outs"][2]
    log = extras["log"]
    n_unstable = int(log["unstable_resets"])
    assert n_unstable >= 1 and int(env._unstable_total) >= before + 1
    assert torch.isfinite(reward).all() and reward[2] == 0
    # the logged terms leave the unstable world out (it is scored at its goal, which would read as a success)
    expected_bonus = env.cfg.reward.success_bonus * float((reward > 200).sum()) / (E - n_unstable)
    assert float(log["reward/success_bonus"]) == pytest.approx(expected_bonus)
    assert env.last_episode["final_pose_rate"][2] == 0
    for v in obs.values():
        assert torch.isfinite(v).all()
    assert torch.isfinite(sc.joint_qd).all()


def test_capacity_overflow_resets_the_world_and_systematic_overflow_raises(env, rng, monkeypatch):
    """A world whose physics overflowed njmax/nconmax in either substep is reset and counted; when overflow is
    systematic (> max_overflow_fraction of world-steps), the periodic check names the option to raise."""
    sc = env.scene
    real_step = sc.solver.step
    substep = [0]

    def step_overflowing_world_1(*args, **kw):  # MuJoCo Warp's NEFC bit in world 1, first substep only
        real_step(*args, **kw)
        substep[0] += 1
        if substep[0] % sc.cfg.substeps == 1:
            wp.to_torch(kw["observables"].overflow)[1] = 1

    env.step(random_actions(rng))
    monkeypatch.setattr(env.cfg, "capacity_check_interval", 10**6)
    monkeypatch.setattr(sc.solver, "step", step_overflowing_world_1)
    before = env.episode_length_buf.clone()
    _, reward, done, extras = env.step(random_actions(rng))
    assert done[1] and not extras["time_outs"][1] and env.episode_length_buf[1] == 0
    assert int(extras["log"]["capacity_overflow_resets"]) == 1
    others = torch.tensor([0, 2, 3])  # untouched: they advanced (or ended for their own reasons)
    assert torch.equal(env.episode_length_buf[others], torch.where(done[others], 0, before[others] + 1))
    assert torch.isfinite(reward).all()
    monkeypatch.setattr(env.cfg, "capacity_check_interval", 3)  # 1 of 4 worlds every step: far above 1e-3
    with pytest.raises(RuntimeError, match=r"capacity exceeded in \d+ of \d+ world-steps .*scene\.solver\.njmax"):
        for _ in range(3):
            env.step(random_actions(rng))
    monkeypatch.undo()
    env.reset()


def test_same_seed_same_observations(encoder_path, rng):
    actions = [random_actions(rng) for _ in range(3)]
    runs = []
    for _ in range(2):
        env = make_env(encoder_path, seed=7)
        for a in actions:
            obs, _, _, _ = env.step(a)
        runs.append({k: v.clone() for k, v in obs.items()})
    for k in runs[0]:
        torch.testing.assert_close(runs[0][k], runs[1][k], rtol=0, atol=0)


def test_time_parts_account_for_the_step(env, rng):
    """HandEnvCfg.time_parts: every part of the step is timed, the parts and the gaps between steps add up to the
    wall-clock time of the steps, and a read empties the timer."""
    env.cfg.time_parts = True
    try:
        assert env.step_times() == {}
        actions = [random_actions(rng) for _ in range(3)]
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        wall_ms = 1e3 * (time.perf_counter() - t0)
        parts = env.step_times()
        assert env.step_times() == {}
    finally:
        env.cfg.time_parts = False
    names = ["actions", "physics", "reward and logs", "resets", "dexrep", "observations", "between steps"]
    assert list(parts) == names and all(ms >= 0 for ms in parts.values())
    assert parts["physics"] > 0 and parts["dexrep"] > 0
    total = 3 * sum(parts[n] for n in names[:-1]) + 2 * parts["between steps"]
    assert 0.9 * wall_ms <= total <= wall_ms, (total, wall_ms)


def test_step_timer_counts_a_part_over_every_step(rng, monkeypatch):
    """A part that ran in some steps only (a CUDA graph's eager first step) is averaged over all the steps, so that
    steps x the parts' sum is the steps' time; "between steps" over the gaps (a fake clock: exact sums)."""
    clock = [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    timer = StepTimer(torch.device("cpu"))
    steps = int(rng.integers(2, 6))
    spent: dict[str, float] = {}
    for k in range(steps):
        if k:
            gap = float(rng.uniform(0.001, 0.01))
            clock[0] += gap
            spent["between steps"] = spent.get("between steps", 0.0) + gap
        timer.mark("start")
        for part in ("warm-up", "physics") if k == 0 else ("graph",):
            dt = float(rng.uniform(0.001, 0.1))
            clock[0] += dt
            spent[part] = spent.get(part, 0.0) + dt
            timer.mark(part)
    parts = timer.read()
    assert set(parts) == set(spent) and timer.read() == {}
    for part, total_s in spent.items():
        per = steps - 1 if part == "between steps" else steps
        assert parts[part] == pytest.approx(1e3 * total_s / per, rel=1e-9), part
    step_ms = sum(ms for part, ms in parts.items() if part != "between steps")
    assert steps * step_ms == pytest.approx(1e3 * (clock[0] - spent["between steps"]), rel=1e-9)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a GPU (train/device_bench.sh env runs it)")
def test_step_graph_replays_the_eager_step(encoder_path, rng):
    """ReorientEnvCfg.step_graph: the captured control step (resets and object re-draws included: 3-step
    episodes) gives the eager step's observations, rewards and dones, and a returned observation is a copy that
    the next replay does not overwrite."""
    actions = [random_actions(rng).cuda() for _ in range(8)]
    runs = []
    for graph in (False, True):
        cfg = ReorientEnvCfg(num_envs=E, device="cuda:0", seed=7, objects=OBJECTS, localgeo_encoder=encoder_path,
                             episode_length=3, step_graph=graph, time_parts=True)  # fmt: skip
        env = ReorientEnv(cfg, verbose=False)
        returned, copies = [], []
        for a in actions:
            obs, reward, done, _ = env.step(a)
            returned.append(obs)
            copies.append((obs.clone(), reward.clone(), done.clone()))
        assert (env._step_graph is not None) == graph
        parts = env.step_times()  # CUDA events: the graph's replays are timed as one part
        assert ("step graph" in parts) == graph and parts["physics"] > 0 and parts["between steps"] >= 0
        for obs, (kept, _, _) in zip(returned, copies):
            for k in kept.keys():
                torch.testing.assert_close(obs[k], kept[k], rtol=0, atol=0)
        runs.append(copies)
    for (obs0, rew0, done0), (obs1, rew1, done1) in zip(*runs):
        assert torch.equal(done0, done1)
        torch.testing.assert_close(rew1, rew0, rtol=1e-4, atol=1e-4)
        for k in obs0.keys():
            torch.testing.assert_close(obs1[k], obs0[k], rtol=1e-4, atol=1e-4)


def test_bad_configuration_is_a_clear_error(encoder_path):
    with pytest.raises(ValueError, match="unknown obs preset 'pixels'"):
        make_env(encoder_path, obs="pixels")
    with pytest.raises(ValueError, match="not in"):
        ReorientEnv(dataclasses.replace(ReorientEnvCfg(num_envs=2, device="cpu"), objects=("no_such_object",)))
    with pytest.raises(ValueError, match="cannot hold all 2 objects"):
        ReorientEnv(ReorientEnvCfg(num_envs=1, device="cpu", objects=OBJECTS))
    with pytest.raises(ValueError, match="rotation_sampling='haar'; use one of \\['authors', 'uniform'\\]"):
        make_env(encoder_path, rotation_sampling="haar")
    with pytest.raises(ValueError, match="floor_below_palm=0.0; give the floor's depth under the palm"):
        make_env(encoder_path, scene=SceneCfg(floor_below_palm=0.0))


def test_authors_rotation_sampling_draws_spawns_and_goals_about_x_then_y(env, monkeypatch):
    """rotation_sampling="authors": rot_x(a) rot_y(b), whose quaternion (sx cy, cx sy, sx sy, cx cy) has x y = z w
    (a uniform draw almost never does)."""
    sc = env.scene
    monkeypatch.setattr(env.cfg, "rotation_sampling", "authors")
    env._reset_envs(torch.ones(E, dtype=torch.bool))
    for q in (env.goal_quat, sc.joint_q[:, sc.object_q_start + 3 : sc.object_q_start + 7]):
        x, y, z, w = q.double().unbind(-1)
        torch.testing.assert_close(x * y, z * w, atol=1e-6, rtol=0)
    monkeypatch.setattr(env.cfg, "rotation_sampling", "uniform")
    env._reset_envs(torch.ones(E, dtype=torch.bool))
    x, y, z, w = env.goal_quat.double().unbind(-1)
    assert ((x * y - z * w).abs() > 1e-3).any()


def test_wrong_action_shape_is_a_clear_error(env):
    with pytest.raises(ValueError, match="actions must be \\(4, 20\\)"):
        env.step(torch.zeros(E, 19))


def test_scripted_hand_holds_and_rolls_the_object(env):
    """The drive gains (Isaac Lab's Newton Shadow values) hold an object still and can roll it."""
    sc = env.scene
    fingers = [i for i, j in enumerate(sc.actuator_joints) if j[-4:] in ("FFJ2", "FFJ1", "MFJ2", "MFJ1", "RFJ2",
               "RFJ1", "LFJ2", "LFJ1")]  # fmt: skip
    thumb = [i for i, j in enumerate(sc.actuator_joints) if j.endswith(("THJ1", "THJ0"))]
    assert len(fingers) == 8 and len(thumb) == 2

    def roll(t, still):
        a = still.clone()
        a[:, fingers] += 0.6 * math.sin(2 * math.pi * t / 60)  # curl and open the fingers at 1 Hz
        a[:, thumb] -= 0.6 * math.sin(2 * math.pi * t / 60)
        return a.clamp(-1.0, 1.0)

    rotation = {}
    for name, policy in (("hold", lambda t, still: still), ("roll", roll)):
        env.reset()
        # a repeatable start: the hand in its default pose, the object upright above the palm (a random spawn may
        # slide off the palm before any finger moves, which says nothing about the gains)
        q = sc.joint_q.clone()
        q[:, : env.scene.hand_dofs] = sc.default_joint_q[: env.scene.hand_dofs]
        q[:, sc.object_q_start + 3 : sc.object_q_start + 7] = torch.tensor([0.0, 0.0, 0.0, 1.0])  # (x, y, z, w)
        sc.joint_q.copy_(q)
        sc.joint_target_q.copy_(q)
        sc.reset_worlds(torch.ones(E, dtype=torch.bool))
        still = env._actions_of(q[:, : env.scene.hand_dofs])  # the targets of that pose: the hand stays still
        fell = torch.zeros(E, dtype=torch.bool)
        for _ in range(60):  # 1 s to settle on the palm
            fell |= env.step(still)[2]
        start = sc.body_q[:, sc.object_body, 3:7].clone()
        for t in range(90):
            fell |= env.step(policy(t, still))[2]
        assert not fell.any(), f"{name}: the object fell in envs {fell.nonzero().flatten().tolist()}"
        rotation[name] = quat.rotation_distance(sc.body_q[:, sc.object_body, 3:7], start)
    assert rotation["hold"].mean() < 0.1, rotation  # a round object may still roll a little in a still hand
    assert rotation["roll"].mean() > max(0.1, 3 * rotation["hold"].mean()), rotation


def test_redrawn_objects_simulate_like_worlds_built_with_them(encoder_path):
    """redraw_objects: envs 0 and 1 exchange objects (gelatin box <-> apple). Every per-world MuJoCo model row
    (geoms, masses, derived constants), Newton's masses and the DexRep object ids follow, and from the same state
    they move exactly like the worlds built with that object."""
    env = make_env(encoder_path, seed=3, scene=authors_scene())
    sc = env.scene
    assert sc.object_of_env.tolist() == [0, 1, 0, 1]  # as built (round-robin)
    sc.redraw_objects(torch.tensor([0, 1, 0, 1]))  # the construction's reset drew objects at random: undo that
    m = sc.solver.mjw_model
    per_world = {n: a for n in dir(m) if isinstance(a := getattr(m, n, None), wp.array) and a.ndim and a.shape[0] == E}
    as_built = {n: a.numpy().copy() for n, a in per_world.items()}
    assert not np.array_equal(as_built["body_invweight0"][0], as_built["body_invweight0"][1])  # derived constants
    mass = wp.to_torch(sc.model.body_mass).view(E, -1)[:, sc.object_body]
    mass_before = mass.clone()
    sc.redraw_objects(torch.tensor([1, 0, -1, -1]))
    assert sc.object_id.tolist() == [1, 0, 0, 1]
    for e, twin in ((0, 3), (1, 2), (2, 2), (3, 3)):  # twin: a world built with env e's current object
        assert mass[e] == mass_before[twin]
        for name, a in per_world.items():  # every per-world MuJoCo row, derived constants included
            np.testing.assert_array_equal(a.numpy()[e], as_built[name][twin], err_msg=f"mjw_model.{name}[{e}]")
    # same hand and object state in env e and its twin, then 40 physics steps with the same targets
    q = sc.joint_q.clone()
    q[0], q[1] = q[3], q[2]
    sc.joint_q.copy_(q)
    sc.joint_qd.zero_()
    sc.joint_target_q.copy_(q)
    sc.reset_worlds(torch.ones(E, dtype=torch.bool))
    for _ in range(40):
        sc.simulate()
    pose = sc.body_q[:, sc.object_body]
    assert (pose[3, 2] - q[3, sc.object_q_start + 2]).abs() > 1e-3  # it moved (fell onto the palm)
    torch.testing.assert_close(pose[0], pose[3], atol=1e-5, rtol=0)
    torch.testing.assert_close(pose[1], pose[2], atol=1e-5, rtol=0)


def test_force_observations_need_the_rne_on_the_last_substep_only(encoder_path, rng):
    """MuJoCo's post-constraint RNE (for the fingertip forces of the observation) runs on a control step's last
    substep alone: states, forces and observations are bitwise those of the RNE on every substep."""
    a, b = make_env(encoder_path, seed=5), make_env(encoder_path, seed=5)
    sb = b.scene

    def rne_on_every_substep():
        sb._overflow_bits.zero_()
        for _ in range(sb.cfg.substeps):
            sb.solver.mjw_model.opt.run_rne_postconstraint = True
            sb.solver.step(sb.state, sb.state, sb.control, None, sb.sim_dt, observables=sb.observables)
            sb.state.clear_forces()

    sb._simulate = rne_on_every_substep
    for _ in range(6):
        actions = random_actions(rng)
        obs_a, _, _, _ = a.step(actions)
        obs_b, _, _, _ = b.step(actions)
        for name in ("joint_q", "joint_qd", "body_q", "body_parent_f", "qfrc_actuator"):
            torch.testing.assert_close(getattr(a.scene, name), getattr(sb, name), atol=0, rtol=0, msg=name)
        torch.testing.assert_close(obs_a["prop"], obs_b["prop"], atol=0, rtol=0)
    assert sb.body_parent_f[:, a._fingertips].abs().sum() > 0  # the fingertip forces are not all zero


def test_per_step_local_geo_mode_feeds_the_observation(env, rng):
    """The authors' per-step encoder (world-frame clouds) through the same gather: finite, and different
    from the cached rows unless the object happens to be unrotated."""
    cached = env.localgeo
    try:
        env.localgeo = lg.LocalGeoFeatures(cached.encoder, env.clouds, mode="per_step", chunk=2)
        obs_step, _, _, _ = env.step(random_actions(rng))
        per_step = obs_step["localgeo"].clone()
        env.localgeo = cached
        env._compute_features()  # the same state, cached rows
        assert torch.isfinite(per_step).all() and per_step.abs().sum() > 0
        assert (per_step - torch.clamp(wp.to_torch(env.dexrep["shadow"].local_geo), -5, 5)).abs().max() > 1e-3
    finally:
        env.localgeo = cached


def test_authors_object_scale_and_hand_gravity_compensation(env, encoder_path):
    """The default scene (the authors'): each object scaled about its frame to a 0.0486 m bounding radius, and mass,
    inertia, collision geometry and cloud scale with it (the ratios to a real-size env); the object's friction is 0.8;
    the hand bodies (not the object) feel no gravity, so a hand holding its default targets keeps its wrist nearer its
    target."""
    from dexrep_warp.assets.objects import read_bounding_radius, read_surface_points

    real_env = make_env(encoder_path, scene=SceneCfg(hands=(HandMountCfg(gravity_compensation=False),)))
    real, sc = real_env.scene, env.scene
    assert real.object_scales == [1.0, 1.0]
    for e in (sc, real):  # every object in some world (resets re-draw them at random: all four could hold one)
        e.redraw_objects(torch.arange(E) % len(OBJECTS))
    manifest = mf.load_manifest()
    for k, name in enumerate(OBJECTS):
        s = sc.object_scales[k]
        usd = mf.ASSETS_DIR / manifest["objects"][name]["usd"]
        assert s == pytest.approx(0.0486 / read_bounding_radius(usd))
        c = env.clouds
        points = c.points.numpy()[c.starts_host[k] : c.starts_host[k] + c.counts_host[k]]
        np.testing.assert_allclose(points, s * read_surface_points(usd)[0], rtol=1e-6, atol=1e-7)
        assert 0.9 * 0.0486 < np.linalg.norm(points, axis=1).max() <= 0.0486 * (1 + 1e-6)
        # a world holding object k in each env (objects are re-drawn at resets); the object is the last body
        w = [int((e.object_id == k).nonzero()[0]) for e in (sc, real)]
        mass = [e.model.body_mass.numpy().reshape(E, -1)[w_, -1] for e, w_ in zip((sc, real), w)]
        assert mass[0] == pytest.approx(s**3 * mass[1], rel=1e-5)
        inertia = [e.solver.mjw_model.body_inertia.numpy()[w_, -1] for e, w_ in zip((sc, real), w)]
        np.testing.assert_allclose(inertia[0], s**5 * inertia[1], rtol=1e-4)
        object_geoms = real.solver.mjw_model.geom_bodyid.numpy() == real.solver.mjw_model.geom_bodyid.numpy().max()
        geoms = [object_geoms & (e.solver.mjw_model.geom_dataid.numpy()[w_] >= 0) for e, w_ in zip((sc, real), w)]
        bound = [e.solver.mjw_model.geom_rbound.numpy()[w_][g] for e, w_, g in zip((sc, real), w, geoms)]
        np.testing.assert_allclose(bound[0], s * bound[1], rtol=1e-4)
        np.testing.assert_allclose(sc.solver.mjw_model.geom_friction.numpy()[w[0]][geoms[0]][:, 0], 0.8)
    gravcomp = sc.solver.mjw_model.body_gravcomp.numpy()[0]
    assert (gravcomp[1:-1] == 1.0).all() and gravcomp[-1] == 0.0  # world body, hand bodies, object
    assert (real.solver.mjw_model.body_gravcomp.numpy() == 0).all()
    # hold the default pose for half a second: the wrist stays at its target (without compensation it sags ~0.1 rad)
    for e in (env, real_env):
        q = e.scene.joint_q.clone()
        q[:, : e.scene.hand_dofs] = e.scene.default_joint_q[: e.scene.hand_dofs]
        e.scene.joint_q.copy_(q)
        e.scene.joint_target_q.copy_(q)
        e.scene.reset_worlds(torch.ones(E, dtype=torch.bool))
        still = e._actions_of(q[:, : e.scene.hand_dofs])
        for _ in range(30):
            e.step(still)
    wrist = [i for i, j in enumerate(sc.actuator_joints) if "WRJ" in j]
    sag = lambda e: (e.scene.joint_q[:, wrist] - e.scene.joint_target_q[:, wrist]).abs().max()  # noqa: E731
    # what sag is left is the object's weight on the palm (~0.035 rad for the 0.17 kg scaled apple at kp 5)
    assert sag(env) < 0.06 < 0.09 < sag(real_env), (float(sag(env)), float(sag(real_env)))
    env.reset()

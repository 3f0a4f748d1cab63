"""Human demos (dexrep_warp/demos, train/make_demos.py) on one short MyoDM clip, apple_lift: 22 frames from the hand
within 10 cm of the apple to the lift. The loader's frames, retargeting errors under bounds set from what it
measures (docs/demos.md), smoothness, joint limits, the test-object refusal and the output file."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dexrep_warp.assets.manifest import split_objects
from dexrep_warp.demos import AdroitRetargeter, check_train_object, load_demo, load_human_demo, myodm, save_demo
from dexrep_warp.demos.pipeline import make_object_demo
from dexrep_warp.demos.replay import demo_actions
from dexrep_warp.demos.retarget import (
    FINGER_VECTORS,
    JOINTS,
    WRIST_VECTORS,
    adroit_xml,
    project_to_tendons,
    tendon_limits,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import make_demos  # noqa: E402

for _package in ("envpool_assets_mujoco_large", "gymnasium_robotics"):
    # find_spec only locates the asset packages (gymnasium-robotics is installed without gymnasium)
    if importlib.util.find_spec(_package) is None:
        pytest.skip(f"{_package} is not installed (assets-requirements.txt)", allow_module_level=True)

CLIP = "apple_lift"


@pytest.fixture(scope="module")
def demo():
    return load_human_demo(CLIP)


@pytest.fixture(scope="module")
def retargeter():
    return AdroitRetargeter()


@pytest.fixture(scope="module")
def result(demo, retargeter):
    return retargeter.retarget(demo)


def test_clip_layout_and_world_frame():
    clip = myodm.read_clip(CLIP)
    assert clip.robot.shape == (58, 29) and clip.object_pose.shape == (58, 7)
    np.testing.assert_allclose(np.linalg.norm(clip.object_pose[:, 3:], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(myodm.object_body_pos(), [0.0, 0.0, 0.035])
    # the pose read is the object body's in myosuite's own hand-and-object model, driven as MyoDM drives it: the
    # 29 hand qpos, the slides at object[:3], the hinges x, y, z at the quaternion's intrinsic xyz angles
    path = myodm.myosuite_dir() / "envs/myo/assets/hand/myohand_object_apple.xml"
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    with np.load(myodm.clip_path(CLIP)) as raw:
        obj = raw["object"]
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "apple")
    for t in (0, 20, 40):
        d.qpos[:29] = clip.robot[t]
        d.qpos[29:32] = obj[t, :3]
        d.qpos[32:35] = Rotation.from_quat(obj[t, [4, 5, 6, 3]]).as_euler("XYZ")
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xpos[body], clip.object_pose[t, :3], atol=1e-9)
        assert abs(np.dot(d.xquat[body], clip.object_pose[t, 3:])) == pytest.approx(1.0, abs=1e-9)
        # and the hand model alone (myohand_tabletop.xml) puts the fingertip sites where this model does
        kin = myodm.MyoHandKinematics().keypoints(clip.robot[t : t + 1])[0]
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "IFtip")
        np.testing.assert_allclose(kin[myodm.keypoint_index("ff_tip")], d.site_xpos[site], atol=1e-9)


def test_loader_shapes_and_frames(demo):
    T = len(demo.frames)
    assert T == 22 and demo.approach == 1 and demo.lift == 22
    np.testing.assert_array_equal(demo.frames, np.arange(demo.approach, demo.lift + 1))
    assert demo.keypoints.shape == (T, 21, 3) and demo.object_pose.shape == (T, 7)
    assert demo.tip_distance.shape == (T, 5) and demo.tip_points.shape == demo.tip_normals.shape == (T, 5, 3)
    np.testing.assert_allclose(np.diff(demo.time), 1.0 / myodm.FPS)
    # the crop: the lift frame is the first at which the apple is 5 cm above its rest height ...
    height = myodm.read_clip(CLIP).object_pose[:, 2] + demo.table_shift - demo.rest_height
    assert height[demo.lift] >= 0.05 > height[: demo.lift].max()
    # ... and the first frame the first at which a hand keypoint is within 10 cm of its surface
    early = load_human_demo(CLIP, approach_distance=1.0)  # the same clip from its first frame
    assert early.frames[0] == 0
    sd, _, _ = myodm.object_mesh("apple").signed_distance(early.keypoints[: demo.approach + 1].reshape(-1, 3))
    sd = sd.reshape(demo.approach + 1, 21).min(axis=1)
    assert sd[-1] <= 0.10 < sd[:-1].min()
    # the object frame: keypoints there and back
    back = myodm.to_object_frame(demo.keypoints_world(), demo.object_pose)
    np.testing.assert_allclose(back, demo.keypoints, atol=1e-12)


def test_object_on_the_table_and_in_the_hand_while_lifted(demo):
    # the apple rests on the table top at the first frame (the clip needed a 0.6 mm shift) ...
    assert abs(demo.table_shift) < 0.005
    mesh = myodm.object_mesh("apple").mesh
    rot = Rotation.from_quat(demo.object_pose[:, [4, 5, 6, 3]]).as_matrix()
    bottom = (mesh.vertices @ rot[0].T)[:, 2].min() + demo.object_pose[0, 2]
    assert abs(bottom) < 1e-4  # the apple moved 0.01 mm from the clip's first frame to the crop's
    # ... and while it is off the table the thumb and at least three fingers are in contact range (1.5 cm)
    assert demo.held.sum() == 5 and demo.held[-1]
    assert (demo.contact_tips(0.015)[demo.held] >= 4).all()
    assert (demo.tip_distance[demo.held, 4] <= 0.015).all()


def test_jacobian_is_the_residuals_derivative(retargeter, demo, rng):
    target = retargeter._targets(demo)[15]
    q0 = retargeter.lower + rng.uniform(0.2, 0.8, 30) * (retargeter.upper - retargeter.lower)
    r0, jac = retargeter._residual(q0, target, q0, 0.03, want_jac=True)
    eps = 1e-6
    numeric = np.stack(
        [(retargeter._residual(q0 + eps * e, target, q0, 0.03, want_jac=False) - r0) / eps for e in np.eye(30)],
        axis=1,
    )
    active = np.abs(r0) > 1e-4  # away from the kink of the one-sided penetration term
    np.testing.assert_allclose(jac[active], numeric[active], atol=2e-4)
    assert len(WRIST_VECTORS) == 20 and len(FINGER_VECTORS) == 7


def test_retargeting_error_within_bounds(retargeter, result):
    # measured on this clip: medians keypoints 6.4 mm, vectors wrist 8.0, finger 9.4, object 1.2 mm, penetration at
    # most 0.3 mm. Over all frames of the 39 train objects' demos (docs/demos.md) the 90th percentiles are 10.9,
    # 15.5, 14.3 and 5.5 mm: a clip whose median is above them retargets worse than 9 in 10 frames do. Bounds: 10,
    # 13, 13 mm (tighter), the object's 3 mm (the all-frame median 2.7 mm plus 10 %: contacts are what a replay
    # needs), and no fingertip sphere more than 2 mm inside the apple (90th percentile over all frames 0.6 mm)
    assert retargeter.scale == pytest.approx(1.11, abs=0.005)
    mm = 1e3
    assert np.median(result.keypoint_error) * mm < 10.0
    assert np.median(result.vector_error[:, 0]) * mm < 13.0
    assert np.median(result.vector_error[:, 1]) * mm < 13.0
    assert np.median(result.vector_error[:, 2]) * mm < 3.0
    assert result.penetration.max() * mm < 2.0


def test_smooth_and_within_joint_limits(demo, retargeter, result):
    q = result.q
    assert q.shape == (len(demo.frames), 30) and np.isfinite(q).all()
    m = mujoco.MjModel.from_xml_path(str(adroit_xml()))
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINTS]
    # the bounds stay the model's limit margin inside the ranges, where the simulated limits do not push back
    ranges = m.jnt_range[jid] + np.stack([m.jnt_margin[jid], -m.jnt_margin[jid]], axis=1)
    assert (m.jnt_margin[jid] > 0).all()
    np.testing.assert_allclose(ranges, np.stack([result.lower, result.upper], axis=1), atol=1e-12)
    assert (q >= ranges[:, 0]).all() and (q <= ranges[:, 1]).all()
    # the largest joint step between frames (0.054 rad here) stays under the MyoHand's own largest step in the crop
    human = np.abs(np.diff(myodm.read_clip(CLIP).robot[demo.frames], axis=0)).max()
    assert np.abs(np.diff(q, axis=0)).max() < human
    actions = demo_actions(q)
    assert actions.shape == q.shape and (np.abs(actions) <= 1.0).all()


def test_test_objects_are_refused(capsys):
    test = split_objects("grasp", "test")
    assert "bowl" in test and myodm.clip_names("bowl")  # MyoDM ships bowl clips: only the split keeps them out
    for name in test:
        with pytest.raises(ValueError, match="grasp test object") as e:
            check_train_object(name)
        assert "\n" not in str(e.value)
    for call in (lambda: load_human_demo("bowl_pass1"), lambda: make_object_demo("bowl")):
        with pytest.raises(ValueError, match="'bowl' is a grasp test object"):
            call()
    with pytest.raises(SystemExit) as e:
        make_demos.main(["--objects", "mug,teapot"])  # refused before any work, even after a train object
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == "make_demos.py: 'teapot' is a grasp test object: demonstrations are made for train objects only"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--objects", "kettle"], "unknown grasp object 'kettle'"),
        (["--objects", "coffeemug"], "MyoDM ships no clip of coffeemug"),
        (["--objects", "mug", "--clip", "mug_dance"], "clip 'mug_dance' not found"),
        (["--objects", "mug", "--clip", "apple_lift"], "clip 'apple_lift' is not a clip of 'mug'"),
        (["--objects", "mug", "--clip", "mug"], "clip 'mug': give <object>_<task>"),
        (["--objects", "mug,apple", "--clip", "mug_lift"], "--clip takes a single --objects name"),
        (["--lift_height", "-1"], "--lift_height -1.0: give a positive number"),
        (["--max_frames", "1"], "--max_frames 1"),
        (["--objects", "cylindersmall", "--clip", "cylindersmall_lift"], "never rises 0.05 m"),
        (["--frobnicate"], "unrecognized arguments"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        make_demos.main([*argv, "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("make_demos.py: ") and message in err, err


def test_output_file_round_trip(demo, result, tmp_path):
    path = save_demo(tmp_path / "apple.npz", demo, result, {"candidates": {CLIP: 0.1}})
    assert path.stat().st_size < 200_000
    d = load_demo(path)
    T = len(demo.frames)
    assert d["q"].shape == (T, 30) and d["object_pose"].shape == (T, 7)
    assert d["human_keypoints"].shape == d["robot_keypoints"].shape == (T, 21, 3)
    assert d["penetration_mm"].shape == (T, 5) and d["vector_error_mm"].shape == (T, 3)
    np.testing.assert_array_equal(d["q"], result.q)
    np.testing.assert_array_equal(d["clip_frames"], demo.frames)
    assert list(d["joint_names"]) == list(JOINTS) and list(d["keypoint_names"]) == list(myodm.KEYPOINT_NAMES)
    assert d["object"] == "apple" and d["clip"] == "MyoHand_apple_lift.npz" and d["fps"] == 50.0
    assert "Apache-2.0" in d["licence"] and "GRAB" in d["licence"]
    assert all(s in d["attribution"] for s in ("GRAB", "MyoDex", "Adroit"))
    assert "object frame" in d["frame"]
    assert d["settings"]["lift_height"] == 0.05 and d["settings"]["candidates"] == {CLIP: 0.1}
    # a file that is not a demo is one line
    bad = tmp_path / "bad.npz"
    np.savez(bad, q=np.zeros((3, 30)))
    with pytest.raises(ValueError, match="not a demo file"):
        load_demo(bad)


def test_make_demos_writes_one_object(tmp_path, capsys):
    report = make_demos.main(["--objects", "apple", "--clip", CLIP, "--max_frames", "8", "--out", str(tmp_path),
                              "--pictures"])  # fmt: skip
    out = capsys.readouterr().out
    assert "apple" in out and "1 demo(s), 8 frames" in out
    d = load_demo(tmp_path / "apple.npz")
    assert d["q"].shape == (8, 30) and d["clip_frames"][-1] == 22
    assert (tmp_path / "summary.json").is_file() and report["objects"][0]["clip"] == CLIP
    assert set(d["settings"]["placement"]) == {"yaw_deg", "x", "y"}
    # the picture: the human grasp beside the retargeted one, the (orange) object drawn in each half
    import imageio.v3 as iio

    image = iio.imread(tmp_path / "pictures" / "apple.png").astype(int)
    assert report["pictures"] == [str(tmp_path / "pictures" / "apple.png")] and image.shape == (360, 720, 3)
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    orange = (r > 140) & (r - b > 80) & (g > 0.3 * r) & (g < 0.8 * r)
    for half in (orange[:, :360], orange[:, 360:]):
        assert half.sum() > 500, half.sum()
    assert np.abs(image[:, :360] - image[:, 360:]).mean() > 10  # two different hands and worlds


def test_retargeted_frames_keep_the_tendon_couplings(demo, retargeter, result):
    # the simulated Adroit ties each distal joint to the one before it with a limited fixed tendon; the retargeting's
    # frames lie within those bands (the replay's projection then leaves them where they are) ...
    A, lo, hi, lower, upper = tendon_limits()
    assert A.shape == (4, 30)  # ff, mf, rf, lf: J0 and J1 each
    v = result.q @ A.T
    assert ((v >= lo - 1e-9) & (v <= hi + 1e-9)).all()
    np.testing.assert_allclose(project_to_tendons(result.q), result.q, atol=1e-9)
    # ... where without the tendon term the same clip breaks them (by over 0.05 rad along the band's normal)
    free = AdroitRetargeter(weights={"tendon": 0.0}).retarget(demo)
    excess = free.q @ A.T - np.clip(free.q @ A.T, lo, hi)
    assert (np.abs(excess) / np.linalg.norm(A, axis=1)).max() > 0.05


def test_press_moves_the_fingertip_targets_inside(demo, retargeter, rng):
    pressed = AdroitRetargeter(press=0.004)
    t = int(rng.integers(len(demo.frames)))
    (_, tip0, (_, s0, n0)), (_, tip1, (_, s1, n1)) = retargeter._targets(demo)[t], pressed._targets(demo)[t]
    np.testing.assert_allclose(tip0 - tip1, 0.004 * n0, atol=1e-12)  # 4 mm further in along the surface normal
    np.testing.assert_array_equal(s0, s1)
    np.testing.assert_array_equal(n0, n1)
    for bad in (-0.001, 0.01, np.nan):
        with pytest.raises(ValueError, match="press"):
            AdroitRetargeter(press=bad)

"""Mesh -> USD object conversion: geometry checks, Newton loading, a drop test, splits and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import warp as wp
from scipy.spatial.transform import Rotation

from dexrep_warp.assets import manifest as mf
from dexrep_warp.assets.objects import convert_object, geom_mesh, read_surface_points


@pytest.fixture(scope="module")
def mug(tmp_path_factory):
    """A non-convex object (a U of three boxes 1 mm apart, so the STL stays watertight), converted once."""
    d = tmp_path_factory.mktemp("bracket")
    boxes = []
    for extents, centre in [
        ((0.08, 0.02, 0.02), (0, 0, 0)),
        ((0.02, 0.02, 0.06), (-0.03, 0, 0.041)),
        ((0.02, 0.02, 0.06), (0.03, 0, 0.041)),
    ]:
        b = trimesh.creation.box(extents=extents)
        b.apply_translation(centre)
        boxes.append(b)
    cup = trimesh.util.concatenate(boxes)
    src = d / "cup.stl"
    cup.export(src)
    usd = d / "cup.usdc"
    # a light CoACD search: the default one takes minutes on this shape on 2 cores
    fast = {"mcts_iterations": 50, "mcts_max_depth": 2}
    report = convert_object(src, usd, mass=0.3, cache_dir=d / "coacd", coacd_options=fast)
    return cup, report, usd


def test_report_and_cloud_on_surface(mug):
    cup, report, usd = mug
    assert report.watertight
    assert report.num_collision_parts > 1, "a U needs several convex parts"
    # convex parts may overlap and bulge a little; they must cover the U, not its hull (about 2x larger)
    assert 0.95 <= report.collision_volume_ratio <= 1.3, report.collision_volume_ratio
    assert report.cloud_max_distance < 1e-4
    points, normals = read_surface_points(usd)
    assert points.shape == (2048, 3) and normals.shape == (2048, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    # the object frame is the bounding-box centre: the cloud is centred
    np.testing.assert_allclose(0.5 * (points.min(0) + points.max(0)), 0.0, atol=2e-3)
    centred = cup.copy()
    centred.apply_translation(-0.5 * (cup.bounds[0] + cup.bounds[1]))
    _, dist, _ = trimesh.proximity.closest_point(centred, points.astype(np.float64))
    assert dist.max() < 1e-4


def test_loads_in_newton_and_comes_to_rest(mug):
    import newton

    _, report, usd = mug
    builder = newton.ModelBuilder()
    builder.add_ground_plane()
    builder.add_usd(str(usd), xform=wp.transform((0.0, 0.0, 0.2), wp.quat_rpy(0.3, 0.2, 0.1)))
    model = builder.finalize(device="cpu")
    assert model.body_count == 1
    assert model.body_mass.numpy()[0] == pytest.approx(0.3, rel=1e-6)
    colliders = (model.shape_flags.numpy() & int(newton.ShapeFlags.COLLIDE_SHAPES)) != 0
    assert colliders.sum() == report.num_collision_parts + 1  # + the ground plane
    # MuJoCo's C backend: a real Newton SolverMuJoCo run without compiling mujoco_warp's kernels on 2 cores
    solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True)
    s0, s1, control = model.state(), model.state(), model.control()
    for _ in range(480):  # 2 s at 240 Hz
        s0.clear_forces()
        solver.step(s0, s1, control, None, 1.0 / 240.0)
        s0, s1 = s1, s0
    q, qd = s0.body_q.numpy()[0], s0.body_qd.numpy()[0]
    assert np.isfinite(q).all() and np.abs(qd).max() < 1e-2, qd
    assert 0.0 < q[2] < 0.1, "the bracket should rest on the plane"


def test_bad_meshes(tmp_path):
    with pytest.raises(ValueError, match="mesh file not found"):
        convert_object(tmp_path / "missing.stl", tmp_path / "x.usdc")
    big = trimesh.creation.box(extents=(40.0, 60.0, 30.0))  # millimetres exported as metres
    big.export(tmp_path / "big.stl")
    # the fix is named as the API argument and as the CLI flag, exactly as each is spelled
    with pytest.raises(ValueError, match=r"pass scale=0\.001 \(CLI: --scale 0\.001\) for millimetres"):
        convert_object(tmp_path / "big.stl", tmp_path / "big.usdc")
    (tmp_path / "junk.stl").write_text("solid junk\nendsolid junk\n")
    with pytest.raises(ValueError, match="junk.stl"):
        convert_object(tmp_path / "junk.stl", tmp_path / "junk.usdc")
    # random bytes: trimesh's STL reader falls back to text and imports a module that may be absent; the
    # message must be about the file, not about a missing Python module
    (tmp_path / "binary.stl").write_bytes(np.random.default_rng(0).bytes(2000))
    with pytest.raises(ValueError, match=r"cannot read mesh .*binary\.stl") as err:
        convert_object(tmp_path / "binary.stl", tmp_path / "binary.usdc")
    assert "module" not in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "binary.usdc").exists()


def test_splits_follow_the_rule():
    rng = np.random.default_rng(0)
    objects = {}
    for k in range(78):  # YCB-like: 60 families, some with several variants
        name = f"{k % 60:03d}-{'abcdef'[k // 60]}_thing"
        objects[name] = {"set": "ycb", "extents": [float(rng.uniform(0.02, 0.22))] * 3}
    grab = [f"g{k}" for k in range(48)] + ["mug", "coffeemug"]
    objects |= {n: {"set": "grab", "extents": [0.1] * 3} for n in grab}
    splits = mf.choose_splits(objects)
    r = splits["reorient"]
    assert len(r["train"]) == 25 and len(r["test"]) == 12 and not set(r["train"]) & set(r["test"])
    assert all(0.04 <= max(objects[n]["extents"]) <= 0.18 for n in r["train"] + r["test"])
    family = lambda n: n.split("-")[0]  # noqa: E731
    assert not {family(n) for n in r["train"]} & {family(n) for n in r["test"]}, "test shares a family with train"
    h = splits["handover"]
    assert len(h["train"]) == 9 and len(h["test"]) == 8 and not set(h["train"]) & set(h["test"])
    g = splits["grasp"]
    assert len(g["train"]) == 40 and len(g["test"]) == 10 and {"mug", "coffeemug"} <= set(g["train"])
    assert splits == mf.choose_splits(dict(reversed(list(objects.items())))), "splits must not depend on order"


def _box(tmp_path):
    """A 5 x 4 x 3 cm box STL and the box itself (passed as its own collision part: no CoACD run)."""
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    box.export(tmp_path / "box.stl")
    return tmp_path / "box.stl", box


@pytest.mark.parametrize("out", ["box.txt", "box", "box.obj", "box.usdz"])
def test_output_path_needs_a_usd_extension(tmp_path, out):
    src, box = _box(tmp_path)
    with pytest.raises(ValueError, match=r"out_path: .*must end in \.usda, \.usdc or \.usd") as err:
        convert_object(src, tmp_path / out, parts=[box])
    assert str(tmp_path / out) in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / out).exists()


def test_output_path_that_cannot_be_made(tmp_path):
    src, box = _box(tmp_path)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match="out_path: cannot create"):
        convert_object(src, tmp_path / "afile" / "box.usda", parts=[box])
    (tmp_path / "dir.usda").mkdir()
    with pytest.raises(ValueError, match="out_path: .*is a directory"):
        convert_object(src, tmp_path / "dir.usda", parts=[box])


NAN, INF = float("nan"), float("inf")
BAD_NUMBERS = [  # (argument, value, its CLI flag): mass > 0, density > 0, friction >= 0, scale > 0, all finite
    *[("mass", v, "--mass") for v in (-0.5, 0.0, NAN, INF)],
    *[("density", v, "--density") for v in (-500.0, 0.0, NAN, INF)],
    *[("friction", v, "--friction") for v in (-0.1, NAN, INF, -INF)],
    *[("scale", v, "--scale") for v in (0.0, -0.001, NAN, INF)],
    *[("num_points", v, "--points") for v in (0, -5, 2.5)],  # the cloud needs at least one point
]


@pytest.mark.parametrize("arg, value, flag", BAD_NUMBERS)
def test_bad_physical_numbers_are_rejected(tmp_path, arg, value, flag):
    src, box = _box(tmp_path)
    out = tmp_path / "box.usda"
    with pytest.raises(ValueError, match=rf"^{arg} \(CLI {flag}\) must be") as err:
        convert_object(src, out, parts=[box], **{arg: value})
    assert "\n" not in str(err.value) and repr(value) in str(err.value)
    assert not out.exists(), "nothing is written for bad input"


def test_good_edge_numbers_are_kept(tmp_path):
    from pxr import Usd, UsdPhysics

    src, box = _box(tmp_path)
    report = convert_object(src, tmp_path / "box.usda", parts=[box], friction=0.0, num_points=1, mass=0.2)
    assert report.mass == pytest.approx(0.2)
    stage = Usd.Stage.Open(str(tmp_path / "box.usda"))
    material = UsdPhysics.MaterialAPI(stage.GetPrimAtPath("/box/physics_material"))
    assert material.GetStaticFrictionAttr().Get() == 0.0
    assert len(read_surface_points(tmp_path / "box.usda")[0]) == 1


def test_flat_mesh_is_a_one_line_error(tmp_path):
    """A mesh with no volume (one triangle, a sheet) cannot be a rigid body: say so before CoACD runs."""
    flat = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2]])
    flat.export(tmp_path / "sheet.stl")  # trimesh makes a flat hull of it: it used to convert with mass 0
    trimesh.Trimesh(flat.vertices[:3], flat.faces[:1]).export(tmp_path / "triangle.stl")  # qhull raised
    for name in ("sheet", "triangle"):
        with pytest.raises(ValueError, match=rf"mesh .*{name}\.stl encloses no volume") as err:
            convert_object(tmp_path / f"{name}.stl", tmp_path / f"{name}.usda", cache_dir=tmp_path / "coacd")
        assert "\n" not in str(err.value) and not (tmp_path / f"{name}.usda").exists()
    _, box = _box(tmp_path)
    with pytest.raises(ValueError, match=r"parts\[1\] encloses no volume"):
        convert_object(tmp_path / "box.stl", tmp_path / "box.usda", parts=[box, flat])


def test_an_ellipsoid_geom_is_meshed_on_its_surface(tmp_path, rng):
    """geom_mesh on a fresh random ellipsoid posed in its body: every vertex on the ellipsoid (the numpy equation in
    the geom's frame), the axis points among them, a closed convex mesh of about its volume; bad input is one line."""
    size, pos = rng.uniform(0.01, 0.06, 3), rng.uniform(-0.05, 0.05, 3)
    rot = Rotation.random(random_state=int(rng.integers(1 << 30)))
    quat = np.roll(rot.as_quat(), 1)  # MJCF's (w, x, y, z)
    mjcf = tmp_path / "egg.xml"
    text = lambda v: " ".join(f"{x:.17g}" for x in v)  # noqa: E731
    mjcf.write_text(
        f'<mujoco><worldbody><body name="b"><geom name="egg" type="ellipsoid" size="{text(size)}" pos="{text(pos)}" '
        f'quat="{text(quat)}"/><geom name="box" type="box" size="0.01 0.01 0.01"/></body></worldbody></mujoco>'
    )
    mesh, params = geom_mesh(mjcf, "egg")
    local = rot.inv().apply(mesh.vertices - pos)
    np.testing.assert_allclose(((local / size) ** 2).sum(axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(local).max(axis=0), size, rtol=1e-9)
    assert mesh.is_watertight and mesh.is_convex and len(mesh.vertices) == 642
    assert abs(mesh.volume / (4.0 / 3.0 * np.pi * size.prod()) - 1.0) < 0.01
    assert params["type"] == "ellipsoid" and np.allclose(params["size"], size) and np.allclose(params["pos"], pos)
    for args, match in (((mjcf, "box"), "geom 'box' of .*egg.xml is a box; only ellipsoid geoms are meshed"),
                        ((mjcf, "yolk"), "egg.xml has no geom named 'yolk'"),
                        ((tmp_path / "none.xml", "egg"), "MJCF file not found")):  # fmt: skip
        with pytest.raises(ValueError, match=match) as err:
            geom_mesh(*args)
        assert "\n" not in str(err.value)

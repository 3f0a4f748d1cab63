"""dexrep-usd on bad input: exit code 2, one line on stderr that starts with "dexrep-usd:" and names the problem,
no traceback, nothing written. Every input is tiny and rejected before CoACD or MuJoCo would do real work."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dexrep_warp.assets import cli

GOOD_MJCF = "<mujoco><worldbody><body><freejoint/><geom type='box' size='.01 .01 .01'/></body></worldbody></mujoco>"
BROKEN_MJCF = "<mujoco><worldbody><body><geom type='box'/></body></worldbody></mujoco>"  # box of size 0


@pytest.fixture
def inputs(tmp_path):
    """Input files in tmp_path/in; outputs go to tmp_path/out, which no rejected command may create."""
    d = tmp_path / "in"
    d.mkdir()
    trimesh.creation.box(extents=(0.05, 0.04, 0.03)).export(d / "box.stl")
    trimesh.creation.box(extents=(40.0, 60.0, 30.0)).export(d / "big.stl")  # millimetres read as metres
    (d / "junk.stl").write_bytes(np.random.default_rng(0).bytes(2000))  # no binary STL, no text either
    trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2]]).export(
        d / "sheet.stl"
    )
    (d / "hand.xml").write_text(GOOD_MJCF)
    (d / "broken.xml").write_text(BROKEN_MJCF)
    (d / "afile").write_text("not a folder")
    return tmp_path


# (id, arguments with {i} = input folder and {o} = output folder, text the message must contain)
BAD = [
    ("robot-txt-out", ["robot", "{i}/hand.xml", "{o}/hand.txt"], ".usda, .usdc or .usd"),
    ("robot-no-extension", ["robot", "{i}/hand.xml", "{o}/hand"], "{o}/hand must end in"),
    ("robot-missing-mjcf", ["robot", "{i}/nope.xml", "{o}/hand.usda"], "{i}/nope.xml"),
    ("robot-broken-mjcf", ["robot", "{i}/broken.xml", "{o}/hand.usda"], "broken.xml"),
    ("robot-parent-is-a-file", ["robot", "{i}/hand.xml", "{i}/afile/hand.usda"], "is a file"),
    ("object-txt-out", ["object", "{i}/box.stl", "{o}/box.txt"], "{o}/box.txt must end in .usda, .usdc or .usd"),
    ("object-usdz-out", ["object", "{i}/box.stl", "{o}/box.usdz"], "must end in"),
    ("object-missing-mesh", ["object", "{i}/nope.stl", "{o}/x.usda"], "{i}/nope.stl"),
    ("mass-negative", ["object", "{i}/box.stl", "{o}/box.usda", "--mass", "-0.5"], "--mass"),
    ("mass-zero", ["object", "{i}/box.stl", "{o}/box.usda", "--mass", "0"], "--mass"),
    ("mass-nan", ["object", "{i}/box.stl", "{o}/box.usda", "--mass", "nan"], "--mass"),
    ("mass-inf", ["object", "{i}/box.stl", "{o}/box.usda", "--mass", "inf"], "--mass"),
    ("density-negative", ["object", "{i}/box.stl", "{o}/box.usda", "--density", "-500"], "--density"),
    ("density-nan", ["object", "{i}/box.stl", "{o}/box.usda", "--density", "nan"], "--density"),
    ("friction-negative", ["object", "{i}/box.stl", "{o}/box.usda", "--friction", "-0.1"], "--friction"),
    ("friction-nan", ["object", "{i}/box.stl", "{o}/box.usda", "--friction", "nan"], "--friction"),
    ("friction-inf", ["object", "{i}/box.stl", "{o}/box.usda", "--friction", "inf"], "--friction"),
    ("points-zero", ["object", "{i}/box.stl", "{o}/box.usda", "--points", "0"], "--points"),
    ("points-negative", ["object", "{i}/box.stl", "{o}/box.usda", "--points", "-3"], "--points"),
    ("scale-zero", ["object", "{i}/box.stl", "{o}/box.usda", "--scale", "0"], "--scale"),
    ("junk-binary-stl", ["object", "{i}/junk.stl", "{o}/junk.usda"], "cannot read mesh {i}/junk.stl"),
    ("millimetre-mesh", ["object", "{i}/big.stl", "{o}/big.usda"], "--scale 0.001"),
    ("flat-mesh", ["object", "{i}/sheet.stl", "{o}/sheet.usda"], "encloses no volume"),
    ("object-parent-is-a-file", ["object", "{i}/box.stl", "{i}/afile/box.usda"], "is a file"),
    ("build-all-out-is-a-file", ["build-all", "--out", "{i}/afile"], "--out {i}/afile is a file"),
]
USAGE = [  # argparse's own errors: usage lines, then "dexrep-usd: error: ..." ("dexrep-usd object: error: ...")
    ("unknown-subcommand", ["convert", "{i}/box.stl", "{o}/box.usda"], "invalid choice: 'convert'"),
    ("no-subcommand", [], "required"),
    ("points-not-an-integer", ["object", "{i}/box.stl", "{o}/box.usda", "--points", "1.5"], "invalid int value"),
    ("mass-not-a-number", ["object", "{i}/box.stl", "{o}/box.usda", "--mass", "heavy"], "invalid float value"),
]


def _fill(items, root: Path) -> list[str]:
    return [a.format(i=root / "in", o=root / "out") for a in items]


def _files(root: Path) -> set[Path]:
    return set(root.rglob("*"))


def _run(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    return exit_.value.code, capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_is_one_line_and_exit_2(inputs, capsys, argv, needle):
    before = _files(inputs)
    code, err = _run(_fill(argv, inputs), capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("dexrep-usd: "), err
    assert needle.format(i=inputs / "in", o=inputs / "out") in lines[0], lines[0]
    assert "Traceback" not in err and "module" not in err
    assert _files(inputs) == before, "a rejected command wrote something"


@pytest.mark.parametrize("argv, needle", [u[1:] for u in USAGE], ids=[u[0] for u in USAGE])
def test_usage_errors_are_argparse_s_and_exit_2(inputs, capsys, argv, needle):
    before = _files(inputs)
    code, err = _run(_fill(argv, inputs), capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert lines[0].startswith("usage: dexrep-usd") and re.match(r"dexrep-usd( \w+)?: error: ", lines[-1]), err
    assert needle in lines[-1] and "Traceback" not in err
    assert _files(inputs) == before


ARGS = {name: argv for name, argv, _ in BAD + USAGE}


@pytest.mark.parametrize("name", ["robot-txt-out", "junk-binary-stl", "mass-nan", "unknown-subcommand"])
def test_the_installed_command_too(inputs, name):
    """The same through a fresh interpreter (`python -m`, what the dexrep-usd script runs): nothing else on
    stderr (warnings, import chatter) and the exit code of the process itself."""
    before = _files(inputs)
    proc = subprocess.run(
        [sys.executable, "-m", "dexrep_warp.assets.cli", *_fill(ARGS[name], inputs)], capture_output=True, text=True
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert lines[-1].startswith("dexrep-usd: ") and "Traceback" not in proc.stderr, proc.stderr
    if name != "unknown-subcommand":
        assert len(lines) == 1, proc.stderr
    assert _files(inputs) == before


def test_good_input_still_converts(inputs, capsys):
    """The robot command on a valid MJCF: exit 0, the JSON report on stdout, the USD written."""
    cli.main(_fill(["robot", "{i}/hand.xml", "{o}/hand.usda"], inputs))
    assert '"bodies": 1' in capsys.readouterr().out
    assert (inputs / "out" / "hand.usda").is_file()

"""Helpers several test files share (pytest puts this folder on sys.path: ``from helpers import ...``)."""

from __future__ import annotations

import pytest


def one_line_error(capsys, fn, argv, match: str):
    """fn(argv) exits with code 2 and one line on stderr that contains ``match``."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        fn(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2, (argv, err)
    assert len(err) == 1 and match in err[0], (argv, err)


def hold(env):
    """The actions that keep every hand of a HandEnv at its current targets."""
    sc = env.scene
    return env._actions_of(sc.joint_target_q[:, : sc.hand_coords])


def place_object(env, pos):
    """Move the object (at rest, its rotation kept) to ``pos``; the next step's physics starts from the joint state."""
    sc = env.scene
    q = sc.joint_q.clone()
    q[:, sc.object_q_start : sc.object_q_start + 3] = pos
    sc.joint_q.copy_(q)
    sc.joint_qd.zero_()

"""Demonstrations are made for the grasp task's train objects only: its test split stays unseen."""

from __future__ import annotations

from dexrep_warp.assets.manifest import split_objects

NO_CLIP = {"coffeemug": "MyoDM ships no clip of coffeemug; its mesh equals mug's, so mug's demo serves both"}


def check_train_object(name: str) -> str:
    """``name`` if it is a grasp train object, else a one-line ValueError (test objects are always refused)."""
    test, train = split_objects("grasp", "test"), split_objects("grasp", "train")
    if name in test:
        raise ValueError(f"{name!r} is a grasp test object: demonstrations are made for train objects only")
    if name not in train:
        raise ValueError(f"unknown grasp object {name!r}; the train objects are {', '.join(train)}")
    return name

"""assets_usd/manifest.json: every converted asset with its source, licence and task splits.

Splits are chosen by a fixed rule from the converted objects' measured sizes and a seeded shuffle, so
`dexrep-usd build-all` always reproduces them; the rule is stored beside the splits.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

# the checkout's assets_usd/ (editable install); DEXREP_ASSETS points elsewhere (e.g. a non-editable install)
ASSETS_DIR = Path(os.environ.get("DEXREP_ASSETS", Path(__file__).resolve().parents[2] / "assets_usd"))
MANIFEST_NAME = "manifest.json"
SPLIT_SEED = 0

FAMILY_CAP = 3  # at most this many variants of one YCB family (e.g. the ten 065 cups) enter a task's pool

SPLIT_RULES = {
    "reorient": (
        "YCB objects a Shadow hand can hold: max extent 0.04-0.18 m; at most 3 variants per YCB family (numeric "
        "prefix, first by name); families shuffled (seed 0) and dealt whole to test until it holds 12, then "
        "the other families to train until it holds 25, so no test object shares a family with a train object"
    ),
    "handover": "as reorient with max extent 0.05-0.20 m, seed 1 -> 9 train, 8 test",
    "handover_egg": (
        "the OpenAI egg alone, train = test: the object of Bi-DexHands' published ShadowHandOver curve, the "
        "handover's known-good check"
    ),
    "grasp": (
        "GRAB objects (50): mug and coffeemug (identical meshes) in train; the other 48 shuffled (seed 2) "
        "-> 10 test, the rest train (40 in all); every YCB object of max extent <= 0.25 m is a second unseen set"
    ),
}


def _family(name: str) -> str:
    return name.split("_")[0].split("-")[0]


def _family_split(names: list[str], n_train: int, n_test: int, seed: int, task: str) -> dict[str, list[str]]:
    families: dict[str, list[str]] = {}
    for n in sorted(names):
        members = families.setdefault(_family(n), [])
        if len(members) < FAMILY_CAP:
            members.append(n)
    keys = sorted(families)
    order = [keys[i] for i in np.random.default_rng(seed).permutation(len(keys))]
    test, train = [], []
    for key in order:  # whole families to test until it is full
        if len(test) + len(families[key]) <= n_test:
            test += families[key]
    for key in order:  # then train from the other families, the last one possibly in part
        if not set(families[key]) & set(test):
            train += families[key][: n_train - len(train)]
    if len(test) != n_test or len(train) != n_train:
        raise ValueError(
            f"{task}: could only deal {len(train)} train / {len(test)} test objects, need {n_train} / {n_test}"
        )
    return {"train": sorted(train), "test": sorted(test)}


def _shuffled(names: list[str], seed: int) -> list[str]:
    names = sorted(names)
    return [names[i] for i in np.random.default_rng(seed).permutation(len(names))]


def choose_splits(objects: dict[str, dict]) -> dict[str, dict[str, list[str]]]:
    """objects: name -> manifest entry (needs "set" and "extents"). Returns task -> split -> names."""

    def extent(n):
        return max(objects[n]["extents"])

    ycb = [n for n, o in objects.items() if o["set"] == "ycb"]
    grab = [n for n, o in objects.items() if o["set"] == "grab"]
    splits = {
        "reorient": _family_split([n for n in ycb if 0.04 <= extent(n) <= 0.18], 25, 12, SPLIT_SEED, "reorient"),
        "handover": _family_split([n for n in ycb if 0.05 <= extent(n) <= 0.20], 9, 8, SPLIT_SEED + 1, "handover"),
    }
    if "egg" in objects:
        splits["handover_egg"] = {"train": ["egg"], "test": ["egg"]}
    if len(grab) != 50:
        raise ValueError(f"expected the 50 GRAB objects, found {len(grab)}")
    # mug and coffeemug are the same mesh: both stay in train so that test is truly unseen
    order = _shuffled([n for n in grab if n not in ("mug", "coffeemug")], SPLIT_SEED + 2)
    test = order[:10]
    splits["grasp"] = {
        "train": sorted(n for n in grab if n not in test),
        "test": sorted(test),
        "test_ycb": sorted(n for n in ycb if extent(n) <= 0.25),
    }
    return splits


def write_manifest(out_dir: Path, robots: dict, objects: dict) -> Path:
    manifest = {
        "format": 1,
        "robots": robots,
        "objects": objects,
        "splits": choose_splits(objects) if objects else {},
        "split_rules": SPLIT_RULES,
    }
    path = Path(out_dir) / MANIFEST_NAME
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return path


def load_manifest(assets_dir: Path | None = None) -> dict:
    path = Path(assets_dir or ASSETS_DIR) / MANIFEST_NAME
    if not path.is_file():
        raise ValueError(f"asset manifest not found: {path}; run `dexrep-usd build-all` to regenerate assets_usd/")
    return json.loads(path.read_text())


def split_objects(task: str, split: str, assets_dir: Path | None = None) -> list[str]:
    """Object names of one task split, e.g. split_objects("reorient", "train")."""
    splits = load_manifest(assets_dir)["splits"]
    if task not in splits:
        raise ValueError(f"unknown task {task!r} in the asset manifest; use one of {sorted(splits)}")
    if split not in splits[task]:
        raise ValueError(f"task {task!r} has no split {split!r}; use one of {sorted(splits[task])}")
    return splits[task][split]

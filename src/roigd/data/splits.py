"""Cross-validation splits: image-wise and object-wise k-fold, deterministic.

Split names used by the single-object readers (Cornell, Jacquard):

- ``'all'``: every image.
- ``'iw-<k>-train'`` / ``'iw-<k>-test'``: image-wise 5-fold; fold ``k`` in
  0..4 is the test part, the other four folds the training part.
- ``'ow-<k>-train'`` / ``'ow-<k>-test'``: object-wise 5-fold; the folds are
  made of whole objects, so an object's images are all on one side.

Folds come from one permutation drawn with ``numpy.random.default_rng(SPLIT_SEED)``
over the sorted ids (or sorted object ids), cut into 5 nearly equal parts
(``numpy.array_split``). Ids keep the reader's order inside each part.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from roigd.errors import DataError

N_FOLDS = 5
SPLIT_SEED = 2019
"""Seed of the fold permutation (the year of the ROI-GD paper); fixed so folds never change."""

_FOLD_NAME = re.compile(r"^(iw|ow)-(\d+)-(train|test)$")


@dataclass(frozen=True)
class FoldSplit:
    """A parsed fold split name: scheme 'iw' (image-wise) or 'ow' (object-wise), fold, part."""

    scheme: str
    fold: int
    part: str


def parse_fold_split(name: str) -> FoldSplit | None:
    """The fold split named by ``name`` ('iw-2-test'), or None if it is not such a name.

    A fold outside 0..N_FOLDS-1 is also None (the caller reports an unknown split).
    """
    match = _FOLD_NAME.match(name)
    if match is None or int(match.group(2)) >= N_FOLDS:
        return None
    return FoldSplit(scheme=match.group(1), fold=int(match.group(2)), part=match.group(3))


def fold_of_keys(keys: Sequence[str], n_folds: int = N_FOLDS, seed: int = SPLIT_SEED) -> dict[str, int]:
    """Fold number (0..n_folds-1) of every distinct key, from a seeded permutation of the sorted keys."""
    distinct = sorted(set(keys))
    order = np.random.default_rng(seed).permutation(len(distinct))
    folds: dict[str, int] = {}
    for fold, part in enumerate(np.array_split(order, n_folds)):
        for position in part:
            folds[distinct[int(position)]] = fold
    return folds


def select_fold(ids: Sequence[str], groups: Mapping[str, str] | None, split: FoldSplit,
                n_folds: int = N_FOLDS, seed: int = SPLIT_SEED) -> list[str]:
    """Ids of one part of a fold split.

    ``groups`` maps each id to its object (needed for object-wise splits;
    ignored for image-wise ones, where every image is its own group).
    """
    keys = {i: (i if split.scheme == "iw" else groups[i]) for i in ids}
    folds = fold_of_keys(list(keys.values()), n_folds, seed)
    in_test = [folds[keys[i]] == split.fold for i in ids]
    return [i for i, test in zip(ids, in_test) if test == (split.part == "test")]


def fold_split_ids(name: str, every_image: Sequence[str], present: Collection[str],
                   object_of: Callable[[str], str], format_name: str, root: object) -> list[str]:
    """Ids of ``'all'`` or a fold split, over ``every_image`` of the root, kept if in ``present``.

    Folds are drawn over every image of the root, so a subset's folds are the
    full set's folds restricted to the subset. ``object_of`` gives an image's
    object (called for object-wise splits only). An unknown name is a
    DataError naming ``root``.
    """
    if name == "all":
        return [i for i in every_image if i in present]
    fold = parse_fold_split(name)
    if fold is None:
        raise DataError(root, f"unknown split {name!r} for {format_name} (known: all, iw-<k>-train, iw-<k>-test, "
                              f"ow-<k>-train, ow-<k>-test with k in 0..{N_FOLDS - 1})")
    ordered = sorted(every_image)
    groups = {i: object_of(i) for i in ordered} if fold.scheme == "ow" else None
    return [i for i in select_fold(ordered, groups, fold) if i in present]

"""Opening a data set by format name: ``open_dataset(root, 'vmrd', split='test')``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from roigd.data.base import GraspDataset
from roigd.data.concat import ConcatGraspDataset
from roigd.data.cornell import CornellDataset
from roigd.data.jacquard import JacquardDataset
from roigd.data.vmrd import VMRDDataset
from roigd.errors import DataError, UsageError

FORMATS: dict[str, type[GraspDataset]] = {
    "cornell": CornellDataset,
    "jacquard": JacquardDataset,
    "vmrd": VMRDDataset,
}
"""Reader class of each format name."""


def open_dataset(root: str | Path, fmt: str, split: str | None = None, **kwargs) -> GraspDataset:
    """Open the data set at ``root`` in format ``fmt`` ('cornell', 'jacquard', 'vmrd').

    split: a split name of that reader ('test', 'iw-0-train', 'all', ...), or
        None for every image. VMRD reads its split from ``ImageSets/Main``; the
        others take the named part of their folds.
    kwargs: passed to the reader (e.g. ``depth='stereo'`` for Jacquard,
        ``object_map=...`` for Cornell).

    Raises DataError for a missing folder, an unknown format or split, or a
    folder without images.
    """
    root = Path(root)
    if fmt not in FORMATS:
        raise DataError(root, f"unknown data-set format {fmt!r} (known: {', '.join(sorted(FORMATS))})")
    if not root.is_dir():
        raise DataError(root, "no such folder")
    reader = FORMATS[fmt]
    if reader is VMRDDataset:
        dataset = VMRDDataset(root, split=split, **kwargs)
    else:
        dataset = reader(root, **kwargs)
        if split is not None:
            dataset = dataset.split(split)
    if len(dataset) == 0:
        where = "" if split is None else f" in split {split!r}"
        raise DataError(root, f"no images{where} in this {fmt} data set")
    return dataset


def open_datasets(roots: Sequence[str | Path], fmt: str, split: str | None = None, **kwargs) -> GraspDataset:
    """One data set from one folder or several (see :func:`open_dataset`).

    Several folders are joined by :class:`roigd.data.concat.ConcatGraspDataset`
    (ids ``<folder name>/<id>``); each must hold ``split``.
    """
    parts = [open_dataset(root, fmt, split=split, **kwargs) for root in roots]
    if not parts:
        raise UsageError("no data set folder given")
    return parts[0] if len(parts) == 1 else ConcatGraspDataset(parts)

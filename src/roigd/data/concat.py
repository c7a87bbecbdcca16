"""Several data sets of one format read as one: ``roigd train --data A --data B``.

Image ids become ``<folder name>/<id>`` so that two folders may both hold an
image ``000000``; each image is read by its own folder's reader, so its errors
still name its own files.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.errors import DataError, UsageError
from roigd.records import Annotation, Sample


class ConcatGraspDataset(GraspDataset):
    """The images of ``parts`` one after the other, ids qualified by folder name.

    parts: data sets of one format, from folders with distinct names.
    Raises UsageError for fewer than two parts, mixed formats or a folder
    name used twice.
    """

    def __init__(self, parts: Sequence[GraspDataset]) -> None:
        if len(parts) < 2:
            raise UsageError("ConcatGraspDataset needs at least two data sets")
        formats = {part.format_name for part in parts}
        if len(formats) != 1:
            raise UsageError(f"data sets of different formats cannot be joined: {', '.join(sorted(formats))}")
        names = [part.root.name for part in parts]
        twice = sorted({name for name in names if names.count(name) > 1})
        if twice:
            raise UsageError(f"two data folders are both called {twice[0]!r}; their image ids would clash")
        self.format_name = parts[0].format_name
        self.single_object = all(part.single_object for part in parts)
        self._parts = {part.root.name: part for part in parts}
        ids = [f"{part.root.name}/{image_id}" for part in parts for image_id in part.ids]
        super().__init__(Path(parts[0].root).parent, ids)

    def _resolve(self, image_id: str) -> tuple[GraspDataset, str]:
        name, sep, local = image_id.partition("/")
        if not sep or name not in self._parts:
            raise DataError(self.root, f"no image {image_id!r} in the joined data sets "
                                       f"({', '.join(self._parts)})")
        return self._parts[name], local

    def load_annotation(self, image_id: str) -> Annotation:
        part, local = self._resolve(image_id)
        return dataclasses.replace(part.load_annotation(local), image_id=image_id)

    def check_files(self, image_id: str) -> None:
        part, local = self._resolve(image_id)
        part.check_files(local)

    def load_sample(self, image_id: str) -> Sample:
        part, local = self._resolve(image_id)
        sample = part.load_sample(local)
        return dataclasses.replace(sample, annotation=dataclasses.replace(sample.annotation, image_id=image_id))

    def has_masks(self) -> bool:
        """True when every joined set has masks."""
        return all(part.has_masks() for part in self._parts.values())

    def load_mask(self, image_id: str) -> np.ndarray | None:
        part, local = self._resolve(image_id)
        return part.load_mask(local)

    def split_ids(self, name: str) -> list[str]:
        """The named split of every part (each must have it), qualified."""
        return [f"{key}/{image_id}" for key, part in self._parts.items() for image_id in part.split_ids(name)]

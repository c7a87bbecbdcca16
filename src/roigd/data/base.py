"""What every data-set reader offers: ids, annotations without pixels, samples."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from roigd.errors import DataError
from roigd.records import Annotation, Sample


class GraspDataset(ABC):
    """A data set of images with objects and their grasps.

    Subclasses list their images in ``ids`` and read one image's annotation
    (cheap: no pixels) or the whole sample. Errors in files raise
    :class:`roigd.errors.DataError` naming the file and line.
    """

    format_name: str = ""
    single_object: bool = False
    """True for data sets of one object per image (Cornell, Jacquard): scored by grasps only."""

    def __init__(self, root: str | Path, ids: Sequence[str]) -> None:
        self.root = Path(root)
        self.ids: list[str] = list(ids)
        self._position = {image_id: i for i, image_id in enumerate(self.ids)}

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> Sample:
        return self.load_sample(self.ids[i])

    def __iter__(self) -> Iterator[Sample]:
        for image_id in self.ids:
            yield self.load_sample(image_id)

    def position(self, image_id: str) -> int:
        """Position of ``image_id`` in ``ids``; DataError if it is not here."""
        try:
            return self._position[image_id]
        except KeyError:
            raise DataError(self.root, f"no image {image_id!r} in this {self.format_name} data set") from None

    def annotation(self, i: int) -> Annotation:
        """Annotation of the i-th image (no pixels read beyond the header)."""
        return self.load_annotation(self.ids[i])

    def check_annotations(self) -> None:
        """Read every image's annotation once and look for its image file (no pixels; a few seconds for thousands).

        DataError naming the first bad file (and line), so that a long pass
        over the images (``roigd eval``, ``roigd calibrate``) fails before it
        starts instead of at that image.
        """
        for image_id in self.ids:
            self.check_files(image_id)

    def check_files(self, image_id: str) -> None:
        """Read the annotation of ``image_id`` and make sure its image file is there (no pixels read).

        DataError naming the bad file (and line). By default the annotation
        alone: readers whose annotation needs the image's header or listing
        (Cornell, Jacquard) find a missing image file while reading it.
        """
        self.load_annotation(image_id)

    @abstractmethod
    def load_annotation(self, image_id: str) -> Annotation:
        """Objects and grasps of one image."""

    @abstractmethod
    def load_sample(self, image_id: str) -> Sample:
        """Image, optional depth and mask, and annotation of one image."""

    def has_masks(self) -> bool:
        """Whether :meth:`load_mask` gives an instance mask for every image (False by default)."""
        return False

    def load_mask(self, image_id: str) -> np.ndarray | None:
        """The (H, W) int32 instance mask of one image (values: object ``index``, 0 = background),
        or None when the data set has no masks (the default; VMRD-layout sets with ``Masks/`` have them)."""
        self.position(image_id)
        return None

    def subset(self, ids: Sequence[str]) -> "GraspDataset":
        """A view of this data set restricted to ``ids`` (each must be present)."""
        for image_id in ids:
            self.position(image_id)
        view = object.__new__(type(self))
        view.__dict__.update(self.__dict__)
        GraspDataset.__init__(view, self.root, ids)
        return view

    def split(self, name: str) -> "GraspDataset":
        """The named split (reader-specific names); DataError for an unknown one."""
        return self.subset(self.split_ids(name))

    def split_ids(self, name: str) -> list[str]:
        """Ids of the named split. Readers override this with their own splits."""
        if name == "all":
            return list(self.ids)
        raise DataError(self.root, f"unknown split {name!r} for {self.format_name} (known: all)")

"""A torch ``Dataset`` over a :class:`~roigd.data.base.GraspDataset`.

Each item is ``(image, target)`` in the model's convention:

- ``image``: (C, H, W) float32; channels 0-2 RGB in [0, 1]; with input mode
  ``rgd`` or ``rgbd`` a 4th channel holds depth in metres (0 where missing).
  The network decides what to do with it (``rgd``: it takes the place of B,
  see :class:`roigd.model.config.ModelConfig`).
- ``target``: ``boxes`` (N, 4) float32 ``x1, y1, x2, y2`` pixels, ``labels``
  (N,) int64 in 1..C (see :class:`LabelMap`), ``grasps`` (G, 5) float32
  ``x, y, w, h, theta`` (pixels, degrees), ``grasp_owner`` (G,) int64
  positions in ``boxes``.

Items are addressed by an :class:`ItemKey` (image position and augmentation
seed), so that the augmentation of an image depends only on the key and never
on which worker or process reads it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from roigd.data.base import GraspDataset
from roigd.data.transforms import AugmentConfig, SceneArrays, augment, rgb_tensor
from roigd.errors import DataError
from roigd.geometry import as_grasps
from roigd.records import Sample

INPUT_MODES = ("rgb", "rgd", "rgbd")
"""Input modes: RGB; R, G, depth (made by the network); RGB + depth."""

AGNOSTIC_NAME = "object"
"""The one class name of a class-agnostic label map."""

MIN_BOX_SIZE = 1.0
"""Objects whose box is narrower or lower than this (pixels) are left out of targets."""


@dataclass(frozen=True)
class LabelMap:
    """Class names and their labels: ``names[i]`` has label ``i + 1`` (0 is background).

    agnostic: every class name maps to label 1 (``names == ("object",)``), for
        single-object data sets and class-agnostic grasp detectors.
    """

    names: tuple[str, ...]
    agnostic: bool = False

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"duplicate class names in {self.names}")
        if self.agnostic and self.names != (AGNOSTIC_NAME,):
            raise ValueError(f"an agnostic label map has the one name {AGNOSTIC_NAME!r}")

    @property
    def num_classes(self) -> int:
        """Number of object classes C (background not counted)."""
        return len(self.names)

    def label(self, name: str) -> int:
        """Label (1..C) of a class name; ValueError for an unknown one."""
        if self.agnostic:
            return 1
        return self.names.index(name) + 1

    def name(self, label: int) -> str:
        """Class name of a label in 1..C."""
        if not 1 <= label <= len(self.names):
            raise KeyError(f"label {label} outside 1..{len(self.names)}")
        return self.names[label - 1]

    def to_dict(self) -> dict:
        return {"names": list(self.names), "agnostic": self.agnostic}

    @classmethod
    def from_dict(cls, data: dict) -> "LabelMap":
        return cls(names=tuple(str(n) for n in data["names"]), agnostic=bool(data.get("agnostic", False)))

    @classmethod
    def from_dataset(cls, dataset: GraspDataset, agnostic: bool = False) -> "LabelMap":
        """The sorted class names found in ``dataset``'s annotations (pixels not read)."""
        if agnostic:
            return cls(names=(AGNOSTIC_NAME,), agnostic=True)
        names: set[str] = set()
        for i in range(len(dataset)):
            names.update(dataset.annotation(i).class_names)
        if not names:
            raise DataError(dataset.root, "no objects in the data set: cannot build a label map")
        return cls(names=tuple(sorted(names)))


@dataclass(frozen=True)
class ItemKey:
    """Which image to read and how to augment it.

    index: position in the data set.
    seed: the augmentation seed (any non-negative integers); None for no
        augmentation.
    """

    index: int
    seed: tuple[int, ...] | None = None


def _depth_user(mode: str) -> str:
    """Who needs an image's depth, for errors: the input mode, or for RGB input ``keep_depth``'s users."""
    return f"input mode {mode!r}" if mode != "rgb" else "the reach check (or a grasp head that sees depth)"


def compose_input(image: np.ndarray, depth: np.ndarray | None, mode: str, keep_depth: bool = False) -> torch.Tensor:
    """The model input from uint8 RGB (H, W, 3) and depth (H, W) metres.

    ``rgb``: (3, H, W) in [0, 1], or with ``keep_depth`` (the reach check of
    an RGB network, :mod:`roigd.model.reach`) (4, H, W); ``rgd`` and ``rgbd``:
    (4, H, W), depth in channel 3, NaN or negative depth as 0 (missing).
    """
    if mode not in INPUT_MODES:
        raise ValueError(f"unknown input mode {mode!r} (known: {', '.join(INPUT_MODES)})")
    rgb = rgb_tensor(image)
    if mode == "rgb" and not keep_depth:
        return rgb
    if depth is None:
        raise ValueError(f"{_depth_user(mode)} needs depth, and this image has none")
    d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    d_t = torch.from_numpy(np.clip(d, 0.0, None))[None]
    return torch.cat([rgb, d_t], dim=0)


def _labels(sample: Sample, label_map: LabelMap) -> np.ndarray:
    out = np.zeros(len(sample.objects), dtype=np.int64)
    for i, obj in enumerate(sample.objects):
        try:
            out[i] = label_map.label(obj.name)
        except ValueError:
            raise DataError(sample.path or sample.image_id,
                            f"class {obj.name!r} is not in the label map ({len(label_map.names)} classes)") from None
    return out


def _drop_tiny(boxes: np.ndarray, labels: np.ndarray, grasps: np.ndarray,
               owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Leave out objects with a box under MIN_BOX_SIZE, with their grasps; renumber owners."""
    keep = ((boxes[:, 2] - boxes[:, 0]) >= MIN_BOX_SIZE) & ((boxes[:, 3] - boxes[:, 1]) >= MIN_BOX_SIZE)
    if keep.all():
        return boxes, labels, grasps, owner
    new_position = np.cumsum(keep) - 1
    grasp_keep = keep[owner] if owner.size else np.zeros(0, dtype=bool)
    return boxes[keep], labels[keep], grasps[grasp_keep], new_position[owner[grasp_keep]]


def make_target(boxes: np.ndarray, labels: np.ndarray, grasps: np.ndarray,
                owner: np.ndarray) -> dict[str, torch.Tensor]:
    """The model's target dict from arrays (see the module docstring)."""
    boxes, labels, grasps, owner = _drop_tiny(np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
                                              np.asarray(labels, dtype=np.int64).reshape(-1),
                                              as_grasps(grasps), np.asarray(owner, dtype=np.int64).reshape(-1))
    return {
        "boxes": torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "labels": torch.as_tensor(labels, dtype=torch.int64).reshape(-1),
        "grasps": torch.as_tensor(grasps, dtype=torch.float32).reshape(-1, 5),
        "grasp_owner": torch.as_tensor(owner, dtype=torch.int64).reshape(-1),
    }


class GraspTorchDataset(Dataset):
    """``(image, target)`` pairs of a GraspDataset, optionally augmented.

    Index it with an int (no augmentation) or an :class:`ItemKey`.
    ``augment_config`` None turns augmentation off even for keys with a seed.
    ``with_targets`` False gives empty target dicts (prediction only: class
    names outside the label map are then fine). ``keep_depth``: RGB input
    with the depth channel kept (see :func:`compose_input`).
    """

    def __init__(self, dataset: GraspDataset, label_map: LabelMap, input_mode: str = "rgb",
                 augment_config: AugmentConfig | None = None, with_targets: bool = True,
                 keep_depth: bool = False) -> None:
        if input_mode not in INPUT_MODES:
            raise ValueError(f"unknown input mode {input_mode!r} (known: {', '.join(INPUT_MODES)})")
        self.dataset = dataset
        self.label_map = label_map
        self.input_mode = input_mode
        self.augment_config = augment_config
        self.with_targets = with_targets
        self.keep_depth = keep_depth

    def __len__(self) -> int:
        return len(self.dataset)

    def image_id(self, index: int) -> str:
        return self.dataset.ids[index]

    def __getitem__(self, key: int | ItemKey) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        item = key if isinstance(key, ItemKey) else ItemKey(int(key))
        sample = self.dataset[item.index]
        scene = SceneArrays(image=sample.image, depth=sample.depth, mask=sample.mask,
                            boxes=sample.annotation.boxes, grasps=sample.grasps)
        if self.augment_config is not None and item.seed is not None:
            scene = augment(scene, np.random.default_rng(list(item.seed)), self.augment_config)
        if (self.input_mode != "rgb" or self.keep_depth) and scene.depth is None:
            raise DataError(sample.path or sample.image_id, f"{_depth_user(self.input_mode)} needs depth; none found")
        image = compose_input(scene.image, scene.depth, self.input_mode, self.keep_depth)
        if not self.with_targets:
            return image, {}
        target = make_target(scene.boxes, _labels(sample, self.label_map), scene.grasps, sample.grasp_owner)
        return image, target


def collate(batch: Sequence[tuple[torch.Tensor, dict]]) -> tuple[list[torch.Tensor], list[dict]]:
    """Lists of images and targets (images may differ in size)."""
    return [item[0] for item in batch], [item[1] for item in batch]

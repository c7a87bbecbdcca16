"""Tiny data sets and tiny networks for the training tests (CPU, seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from roigd.data.vmrd import VMRDDataset, write_image_sets, write_sample
from roigd.model.config import ModelConfig
from roigd.records import Annotation, GraspObject, Sample

HEIGHT, WIDTH = 72, 96
COLOURS = {"red": (220, 40, 40), "blue": (40, 60, 220)}


def tiny_model_config(**changes) -> ModelConfig:
    """ResNet-18 at 64-96 px, few proposals and ROIs: a training step in well under a second."""
    base = dict(backbone="resnet18", weights=None, norm_layer="gn", min_size=64, max_size=96,
                object_head="light", light_channels=32, light_representation=64,
                roi_batch_size_per_image=16, rpn_batch_size_per_image=32,
                rpn_pre_nms_top_n_train=100, rpn_post_nms_top_n_train=30,
                rpn_pre_nms_top_n_test=60, rpn_post_nms_top_n_test=10,
                rpn_anchor_sizes=(16, 32, 64), detections_per_img=10, fcgn_top_k=10)
    base.update(changes)
    return ModelConfig(**base)


def _scene(seed: int, image_id: str, single: bool = False) -> Sample:
    """Up to two coloured rectangles on grey (one if ``single``), each with two grasps across it."""
    rng = np.random.default_rng(seed)
    image = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    image += rng.integers(0, 8, image.shape, dtype=np.uint8)
    mask = np.zeros((HEIGHT, WIDTH), dtype=np.int32)
    objects, grasps, owner = [], [], []
    count = 1 if single else (0 if seed % 5 == 4 else 1 + seed % 2)
    for k in range(count):
        name = ("red", "blue")[(seed + k) % 2]
        w, h = rng.integers(18, 34), rng.integers(14, 26)
        x0 = int(rng.integers(2, WIDTH // 2 - 4)) + k * (WIDTH // 2)
        x0 = min(x0, WIDTH - w - 2)
        y0 = int(rng.integers(2, HEIGHT - h - 2))
        image[y0:y0 + h, x0:x0 + w] = COLOURS[name]
        mask[y0:y0 + h, x0:x0 + w] = k + 1
        objects.append(GraspObject(index=k + 1, name=name, box=np.array([x0, y0, x0 + w - 1, y0 + h - 1], float)))
        cx, cy = x0 + (w - 1) / 2, y0 + (h - 1) / 2
        grasps += [[cx, cy, h + 6.0, 8.0, 90.0 - 180.0], [cx - w / 4, cy, h + 6.0, 6.0, -90.0]]
        owner += [k, k]
    depth = np.full((HEIGHT, WIDTH), 0.8, dtype=np.float32)
    depth[mask > 0] = 0.75
    ann = Annotation(image_id=image_id, size=(HEIGHT, WIDTH), objects=tuple(objects),
                     grasps=np.array(grasps, float).reshape(-1, 5), grasp_owner=np.array(owner, np.int64))
    return Sample(annotation=ann, image=image, depth=depth, mask=mask)


def write_tiny_vmrd(root: Path, n_train: int = 6, n_test: int = 3, single: bool = False) -> Path:
    """A VMRD-layout data set of drawn scenes with ``trainval`` and ``test`` splits."""
    ids = [f"{i:04d}" for i in range(n_train + n_test)]
    for i, image_id in enumerate(ids):
        write_sample(root, _scene(i, image_id, single))
    write_image_sets(root, {"trainval": ids[:n_train], "test": ids[n_train:]})
    return root


@pytest.fixture(scope="session")
def tiny_vmrd(tmp_path_factory) -> Path:
    return write_tiny_vmrd(tmp_path_factory.mktemp("tiny_vmrd"))


@pytest.fixture()
def tiny_train(tiny_vmrd) -> VMRDDataset:
    return VMRDDataset(tiny_vmrd, split="trainval")


@pytest.fixture()
def tiny_test(tiny_vmrd) -> VMRDDataset:
    return VMRDDataset(tiny_vmrd, split="test")


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

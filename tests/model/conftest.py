"""Tiny configs and synthetic scenes for the network tests (CPU-fast)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roigd.model.config import GRASP_BRANCHES, ModelConfig
from roigd.model.factory import build_model

SIZE = 128


def tiny_config(**changes) -> ModelConfig:
    """ResNet-18, 128 px, small proposal and ROI counts, light object head."""
    base = dict(backbone="resnet18", min_size=SIZE, max_size=SIZE, object_head="light",
                rpn_anchor_sizes=(32, 64), rpn_pre_nms_top_n_train=300, rpn_post_nms_top_n_train=60,
                rpn_pre_nms_top_n_test=200, rpn_post_nms_top_n_test=30, rpn_batch_size_per_image=64,
                roi_batch_size_per_image=32, light_channels=32, light_representation=64)
    base.update(changes)
    return ModelConfig(**base)


def rectangle_grasps(box: np.ndarray, count: int = 5) -> np.ndarray:
    """Grasps across the short side of an axis-aligned box, spread along its long side."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    offsets = np.linspace(-0.3, 0.3, count)
    if w >= h:
        return np.array([[cx + o * w, cy, 1.3 * h, 14.0, -90.0] for o in offsets])
    return np.array([[cx, cy + o * h, 1.3 * w, 14.0, 0.0] for o in offsets])


STRIPE = 4
"""Pixels from one dark stripe to the next."""
COLOURS = {1: (0.9, 0.1, 0.1), 2: (0.1, 0.2, 0.9)}


def synthetic_scene(boxes: list[tuple[float, float, float, float]], labels: list[int],
                    grasps_per_object: int = 5) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A grey 128x128 image with coloured rectangles, and its target dict.

    Each rectangle is ridged like a handle: darker stripes run along the
    grasps' closing direction (across the short side), so the grasp angle is
    visible in the object's own pixels, not only in its box's aspect ratio
    (which RoIAlign's fixed grid hides).
    """
    image = np.full((3, SIZE, SIZE), 0.5, dtype=np.float32)
    grasps, owner = [], []
    for i, (box, label) in enumerate(zip(boxes, labels)):
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        colour = np.array(COLOURS[label], dtype=np.float32)[:, None, None]
        image[:, y1:y2 + 1, x1:x2 + 1] = colour
        if x2 - x1 >= y2 - y1:
            image[:, y1:y2 + 1, x1:x2 + 1:STRIPE] = 0.5 * colour
        else:
            image[:, y1:y2 + 1:STRIPE, x1:x2 + 1] = 0.5 * colour
        if grasps_per_object:
            g = rectangle_grasps(np.array(box, dtype=np.float64), grasps_per_object)
            grasps.append(g)
            owner += [i] * len(g)
    target = {
        "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "labels": torch.tensor(labels, dtype=torch.int64),
        "grasps": torch.tensor(np.concatenate(grasps) if grasps else np.zeros((0, 5)), dtype=torch.float32),
        "grasp_owner": torch.tensor(owner, dtype=torch.int64),
    }
    return torch.from_numpy(image), target


BRANCH_KEYS = {branch.field: f".{branch.module}." for branch in GRASP_BRANCHES}
"""The state dict marker of each optional grasp-head branch, by its ModelConfig flag."""


def branch_pair(flag: str, **changes) -> tuple[torch.nn.Module, torch.nn.Module]:
    """Two ROI-GD networks in eval mode: one without the grasp-head branch ``flag`` (``grasp_depth`` or
    ``grasp_fine``), and the same one with it (the same weights elsewhere; the branch as built, at zero)."""
    torch.manual_seed(0)
    plain = build_model("roigd", 2, tiny_config(box_score_thresh=0.0, **changes)).eval()
    seeing = build_model("roigd", 2, tiny_config(box_score_thresh=0.0, **{flag: True}, **changes)).eval()
    own = seeing.state_dict()
    seeing.load_state_dict({**plain.state_dict(), **{k: v for k, v in own.items() if BRANCH_KEYS[flag] in k}})
    return plain, seeing


def outputs_of(model: torch.nn.Module, images: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
    """``model(images)`` without gradients."""
    with torch.no_grad():
        return model(images)


@pytest.fixture
def scenes() -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
    """Two scenes: two objects side by side, and one object."""
    a = synthetic_scene([(10, 20, 70, 50), (80, 60, 110, 120)], [1, 2])
    b = synthetic_scene([(30, 30, 100, 70)], [2])
    return [a[0], b[0]], [a[1], b[1]]


@pytest.fixture
def make_config():
    """``tiny_config`` as a fixture."""
    return tiny_config


@pytest.fixture
def make_scene():
    """``synthetic_scene`` as a fixture."""
    return synthetic_scene


@pytest.fixture(autouse=True)
def _deterministic():
    threads = torch.get_num_threads()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

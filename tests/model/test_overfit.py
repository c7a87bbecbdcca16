"""A tiny ROI-GD overfits four synthetic scenes: the loss falls and predictions match the truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roigd.geometry import box_iou, rectangle_metric
from roigd.model.factory import build_model

STEPS = 150
"""Training steps: at 100 the boxes of seed 0 still missed one object (IoU 0.39) on one thread of an
AVX-512 machine while passing elsewhere; 150 pass on seeds 0-3 with one thread and with two
(about 1.5 minutes on one thread)."""


def _scenes(make_scene):
    layouts = [
        ([(10, 15, 60, 45), (70, 60, 100, 115)], [1, 2]),
        ([(20, 70, 110, 100), (30, 5, 55, 60)], [1, 2]),
        ([(15, 10, 45, 80), (60, 20, 115, 55)], [2, 1]),
    ]
    pairs = [make_scene(boxes, labels) for boxes, labels in layouts]
    return [p[0] for p in pairs], [p[1] for p in pairs]


@pytest.mark.slow
def test_tiny_roigd_overfits_synthetic_scenes(make_config, make_scene) -> None:
    torch.manual_seed(0)
    images, targets = _scenes(make_scene)
    # 128 px scenes seen at 96 px: outputs must come back to 128 px pixels
    config = make_config(min_size=96, max_size=96, rpn_post_nms_top_n_test=50, roi_batch_size_per_image=16,
                         light_channels=64, light_representation=128)
    model = build_model("roigd", 2, config).train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda step: 1.0 - 0.9 * step / STEPS)
    history = []
    for _ in range(STEPS):
        losses = model(images, targets)
        total = sum(losses.values())
        optimiser.zero_grad()
        total.backward()
        optimiser.step()
        schedule.step()
        history.append(total.item())
    assert np.mean(history[-10:]) < 0.3 * np.mean(history[:10])
    model.eval()
    with torch.no_grad():
        out = model(images)
    for det, target in zip(out, targets):
        boxes = target["boxes"].numpy()
        for j, (box, label) in enumerate(zip(boxes, target["labels"].tolist())):
            ious = box_iou(box[None], det["boxes"].numpy())[0]
            candidates = np.nonzero(ious > 0.5)[0]
            assert candidates.size, f"object {j} ({label}) not detected"
            best = candidates[np.argmax(det["scores"].numpy()[candidates])]
            assert det["labels"][best].item() == label
            own = target["grasps"][target["grasp_owner"] == j].numpy()
            top = det["grasps"][best, :1].numpy()
            assert rectangle_metric(top, own)[0], f"object {j}: grasp {top} does not match {own}"

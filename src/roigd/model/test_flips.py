"""Test-time flips: a head's outputs averaged over the input and its mirror images.

Beyond the paper; off by default (``ModelConfig.grasp_test_flips`` for the
grasp head, ``box_test_flips`` for the object head). The network is trained
with flips (:mod:`roigd.data.transforms`), so the mirror image of a scene is a
scene it knows; averaging what a head says of the same anchor (or proposal)
in each view smooths its guesses. With grasp flips alone the objects (boxes,
labels, scores) come from the unflipped input, so ROI-GD's detections are as
without flips; the object head's outputs are brought back by
:func:`unflip_box_output` (class logits as they are, box deltas mirrored).

A flip is ``"h"`` (left-right), ``"v"`` (up-down) or ``"hv"`` (both, the
180-degree turn). The grasp anchors of :mod:`roigd.model.grasp_coder` map
onto each other under these flips exactly: a cell (row, column) onto the
mirrored cell of the mirrored ROI, and an anchor angle ``theta_i`` onto
``-theta_i = theta_(k-1-i)`` under one mirror (unchanged under both). So the
head's outputs in a flipped view are brought back to the unflipped anchors
(:func:`unflip_head_output`: anchors reordered; the x offset, the y offset
and the angle offset negated as the flip mirrors them) and averaged, class
logits and deltas alike, then decoded against the unflipped anchors as usual.

Coordinates are continuous (a box edge at x maps to ``W - x`` in an input W
px wide), as torchvision's boxes and RoIAlign use them.

Shape shorthand: R ROIs, gh x gw cells, k angles, A = gh * gw * k anchors.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from roigd.model.config import TEST_FLIPS

FLIPS = TEST_FLIPS
"""The test-time flips: ``"h"`` left-right, ``"v"`` up-down, ``"hv"`` both."""

_DIMS = {"h": [-1], "v": [-2], "hv": [-2, -1]}


def flip_images(batch: Tensor, flip: str) -> Tensor:
    """The batch (B, C, H, W) mirrored by ``flip`` (one of :data:`FLIPS`)."""
    return torch.flip(batch, _DIMS[flip])


def flip_boxes(boxes: Tensor, flip: str, height: float, width: float) -> Tensor:
    """Boxes (N, 4) x1y1x2y2 of an input ``height`` x ``width`` px, in its ``flip`` mirror image."""
    x1, y1, x2, y2 = boxes.unbind(-1)
    if "h" in flip:
        x1, x2 = width - x2, width - x1
    if "v" in flip:
        y1, y2 = height - y2, height - y1
    return torch.stack([x1, y1, x2, y2], dim=-1)


def _mirror_signs(like: Tensor, fields: int, flip: str) -> Tensor:
    """(fields,) ones, -1 at field 0 (x offset) under a left-right and at field 1 (y offset) under an up-down mirror."""
    sign = like.new_ones(fields)
    if "h" in flip:
        sign[0] = -1.0
    if "v" in flip:
        sign[1] = -1.0
    return sign


def unflip_head_output(class_logits: Tensor, deltas: Tensor, grid: tuple[int, int],
                       flip: str) -> tuple[Tensor, Tensor]:
    """Grasp-head outputs (R, A, 2), (R, A, 5) of mirrored ROIs, in the unflipped ROIs' anchor order.

    Anchor ``(row, col, i)`` of the unflipped ROI is anchor ``(row, gw - 1 - col,
    k - 1 - i)`` of its left-right mirror (``(gh - 1 - row, col, k - 1 - i)``
    up-down, ``(gh - 1 - row, gw - 1 - col, i)`` both); the deltas
    ``(tx, ty, tw, th, t_theta)`` change sign where the flip mirrors them.
    """
    rois, anchors, _ = deltas.shape
    gh, gw = grid
    k = anchors // (gh * gw)
    dims = {"h": [2, 3], "v": [1, 3], "hv": [1, 2]}[flip]
    sign = _mirror_signs(deltas, 5, flip)
    if flip != "hv":
        sign[4] = -1.0

    def back(values: Tensor) -> Tensor:
        fields = values.shape[-1]
        return torch.flip(values.reshape(rois, gh, gw, k, fields), dims).reshape(rois, anchors, fields)

    return back(class_logits), back(deltas) * sign


def unflip_box_output(class_logits: Tensor, box_regression: Tensor, flip: str) -> tuple[Tensor, Tensor]:
    """Box-head outputs (R, C), (R, 4C) of mirrored proposals, brought back to the unflipped proposals.

    Class logits stay; torchvision's box deltas ``(dx, dy, dw, dh)`` per class
    change sign in x (left-right) and y (up-down).
    """
    rois = box_regression.shape[0]
    per_class = box_regression.reshape(rois, -1, 4) * _mirror_signs(box_regression, 4, flip)
    return class_logits, per_class.reshape(rois, -1)


def flip_averaged(outputs: Callable[[str | None], tuple[Tensor, Tensor]],
                  unflip: Callable[[Tensor, Tensor, str], tuple[Tensor, Tensor]],
                  flips: Sequence[str]) -> tuple[Tensor, Tensor]:
    """The mean of ``outputs(None)`` and, for each of ``flips``, ``unflip(*outputs(flip), flip=flip)``.

    ``outputs(flip)`` returns a head's two outputs (class logits and deltas) on
    the ``flip`` mirror of the input (None: the input itself) for the mirrored
    ROIs in the same order; ``unflip`` brings them back
    (:func:`unflip_head_output` for the grasp head, :func:`unflip_box_output`
    for the box head).
    """
    logits, deltas = outputs(None)
    if not flips:
        return logits, deltas
    total_logits, total_deltas = logits.clone(), deltas.clone()
    for flip in flips:
        flipped_logits, flipped_deltas = unflip(*outputs(flip), flip=flip)
        total_logits += flipped_logits
        total_deltas += flipped_deltas
    n = 1 + len(flips)
    return total_logits / n, total_deltas / n


class MirrorViews:
    """The C4 features of a padded batch's mirror images, computed once each when first asked for.

    backbone: the network's body to C4; batch: the transformed, padded input (B, C, H, W).
    """

    def __init__(self, backbone: Callable[[Tensor], Tensor], batch: Tensor) -> None:
        self.backbone = backbone
        self.batch = batch
        self._features: dict[str, Tensor] = {}

    def features(self, flip: str) -> Tensor:
        """C4 of the batch's ``flip`` mirror image (B, C4, h, w)."""
        if flip not in self._features:
            self._features[flip] = self.backbone(flip_images(self.batch, flip))
        return self._features[flip]

    def mirrored(self, boxes: list[Tensor], flip: str) -> list[Tensor]:
        """Per-image boxes (n_i, 4) of the batch, in its ``flip`` mirror image."""
        height, width = self.batch.shape[-2:]
        return [flip_boxes(b, flip, height, width) for b in boxes]

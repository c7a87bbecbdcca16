"""Test-time flips: a head's outputs averaged over the input and its mirror images.

Beyond the paper; off by default (``ModelConfig.grasp_test_flips`` for the
grasp head, ``box_test_flips`` for the object head). The network is trained
with flips and quarter turns (:mod:`roigd.data.transforms`), so each of the
eight symmetries of the square turns a scene into one it knows; averaging
what a head says of the same anchor (or proposal) in each view smooths its
guesses. With grasp flips alone the objects (boxes, labels, scores) come
from the unflipped input, so ROI-GD's detections are as without flips; the
object head's outputs are brought back by :func:`unflip_box_output` (class
logits as they are, box deltas mirrored).

A view is named by the mirrors it applies, in this order: ``"h"``
(left-right), ``"v"`` (up-down), then ``"t"`` (the transpose: x and y
swapped, the mirror across the main diagonal). The three mirror images
``"h"``, ``"v"``, ``"hv"`` (the 180-degree turn) are :data:`MIRRORS`; with
the transposes ``"t"``, ``"ht"``, ``"vt"``, ``"hvt"`` (the two quarter turns
and the anti-transpose among them) they are :data:`FLIPS`, the seven views
besides the input. The grasp anchors of :mod:`roigd.model.grasp_coder` map
onto each other under these views exactly: a cell (row, column) onto the
mirrored cell of the mirrored ROI; an anchor angle ``theta_i`` onto
``-theta_i = theta_(k-1-i)`` under one mirror (unchanged under both), and
onto ``90 - theta_i = theta_((k/2-1-i) mod k)`` under the transpose (so
transposes need an even k). So the head's outputs in a view are brought
back to the unflipped anchors (:func:`unflip_head_output`: anchors
reordered; the x offset, the y offset and the angle offset negated as the
view mirrors them, the x and y offsets swapped under the transpose) and
averaged, class logits and deltas alike, then decoded against the unflipped
anchors as usual.

Coordinates are continuous (a box edge at x maps to ``W - x`` in an input W
px wide), as torchvision's boxes and RoIAlign use them.

Shape shorthand: R ROIs, gh x gw cells, k angles, A = gh * gw * k anchors.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from roigd.model.config import TEST_FLIPS, TEST_MIRRORS, transposes

FLIPS = TEST_FLIPS
"""The test-time views: mirrors ``"h"``, ``"v"``, ``"hv"``, transposes ``"t"``, ``"ht"``, ``"vt"``, ``"hvt"``."""

MIRRORS = TEST_MIRRORS
"""The views that keep x and y: ``"h"`` left-right, ``"v"`` up-down, ``"hv"`` both."""


def _mirror(flip: str) -> str:
    """The mirror part of a view (``"hvt"`` -> ``"hv"``; ``"t"`` -> ``""``)."""
    return flip.replace("t", "")


def flip_images(batch: Tensor, flip: str) -> Tensor:
    """The batch (B, C, H, W) in the view ``flip`` (one of :data:`FLIPS`); (B, C, W, H) for a transpose."""
    dims = [d for axis, d in (("v", -2), ("h", -1)) if axis in flip]
    out = torch.flip(batch, dims) if dims else batch
    return out.transpose(-2, -1) if transposes(flip) else out


def flip_boxes(boxes: Tensor, flip: str, height: float, width: float) -> Tensor:
    """Boxes (N, 4) x1y1x2y2 of an input ``height`` x ``width`` px, in its view ``flip``."""
    x1, y1, x2, y2 = boxes.unbind(-1)
    if "h" in flip:
        x1, x2 = width - x2, width - x1
    if "v" in flip:
        y1, y2 = height - y2, height - y1
    if transposes(flip):
        x1, y1, x2, y2 = y1, x1, y2, x2
    return torch.stack([x1, y1, x2, y2], dim=-1)


def flip_size(size: tuple[int, int], flip: str) -> tuple[int, int]:
    """An input's (height, width) in the view ``flip``: swapped under a transpose."""
    return (size[1], size[0]) if transposes(flip) else size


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
    """Grasp-head outputs (R, A, 2), (R, A, 5) of ROIs in the view ``flip``, in the unflipped ROIs' anchor order.

    grid: the unflipped ROIs' (gh, gw); a transposed view's outputs are on
    its (gw, gh) grid. Anchor ``(row, col, i)`` of the unflipped ROI is
    anchor ``(row, gw - 1 - col, k - 1 - i)`` of its left-right mirror
    (``(gh - 1 - row, col, k - 1 - i)`` up-down, ``(gh - 1 - row, gw - 1 -
    col, i)`` both), and anchor ``(col, row, (k/2 - 1 - i) mod k)`` of its
    transpose; the deltas ``(tx, ty, tw, th, t_theta)`` change sign where the
    view mirrors them, tx and ty (tw and th stay: they follow the grasp's
    own sides) change places under the transpose.
    """
    mirror = _mirror(flip)
    if transposes(flip):
        class_logits, deltas = _untranspose_head_output(class_logits, deltas, grid)
    if not mirror:
        return class_logits, deltas
    rois, anchors, _ = deltas.shape
    gh, gw = grid
    k = anchors // (gh * gw)
    dims = {"h": [2, 3], "v": [1, 3], "hv": [1, 2]}[mirror]
    sign = _mirror_signs(deltas, 5, mirror)
    if mirror != "hv":
        sign[4] = -1.0

    def back(values: Tensor) -> Tensor:
        fields = values.shape[-1]
        return torch.flip(values.reshape(rois, gh, gw, k, fields), dims).reshape(rois, anchors, fields)

    return back(class_logits), back(deltas) * sign


def _untranspose_head_output(class_logits: Tensor, deltas: Tensor, grid: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Outputs on the transposed (gw, gh) grid, in the anchor order of the (gh, gw) grid (see above)."""
    rois, anchors, _ = deltas.shape
    gh, gw = grid
    k = anchors // (gh * gw)
    if k % 2:
        raise ValueError(f"transposed test-time views need an even number of grasp angles, got {k}")
    order = torch.tensor([(k // 2 - 1 - i) % k for i in range(k)], device=deltas.device)

    def back(values: Tensor) -> Tensor:
        fields = values.shape[-1]
        out = values.reshape(rois, gw, gh, k, fields).transpose(1, 2)
        return out.index_select(3, order).reshape(rois, anchors, fields)

    back_deltas = back(deltas)[..., [1, 0, 2, 3, 4]]
    return back(class_logits), back_deltas * back_deltas.new_tensor([1.0, 1.0, 1.0, 1.0, -1.0])


def unflip_box_output(class_logits: Tensor, box_regression: Tensor, flip: str) -> tuple[Tensor, Tensor]:
    """Box-head outputs (R, C), (R, 4C) of proposals in the view ``flip``, brought back to the unflipped proposals.

    Class logits stay; torchvision's box deltas ``(dx, dy, dw, dh)`` per class
    change places in x and y under the transpose, then sign in x (left-right)
    and y (up-down).
    """
    rois = box_regression.shape[0]
    per_class = box_regression.reshape(rois, -1, 4)
    if transposes(flip):
        per_class = per_class[..., [1, 0, 3, 2]]
    per_class = per_class * _mirror_signs(box_regression, 4, _mirror(flip))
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
    """The C4 features of a padded batch's views (:data:`FLIPS`), computed once each when first asked for.

    backbone: the network's body to C4 (or a function giving a dict of named
    maps, C4 among them: ROI-GD with ``grasp_fine``); batch: the transformed,
    padded input (B, C, H, W).
    """

    def __init__(self, backbone: Callable[[Tensor], Tensor | dict[str, Tensor]], batch: Tensor) -> None:
        self.backbone = backbone
        self.batch = batch
        self._features: dict[str, Tensor | dict[str, Tensor]] = {}

    def features(self, flip: str) -> Tensor | dict[str, Tensor]:
        """C4 of the batch's view ``flip`` (B, C4, h, w); (B, C4, w, h) for a transpose (or the backbone's dict)."""
        if flip not in self._features:
            self._features[flip] = self.backbone(flip_images(self.batch, flip))
        return self._features[flip]

    def mirrored(self, boxes: list[Tensor], flip: str) -> list[Tensor]:
        """Per-image boxes (n_i, 4) of the batch, in its view ``flip``."""
        height, width = self.batch.shape[-2:]
        return [flip_boxes(b, flip, height, width) for b in boxes]

    def pooled(self, pooler: Callable[[dict[str, Tensor], list[Tensor], list[tuple[int, int]]], Tensor],
               feature_name: str, boxes: list[Tensor], image_sizes: list[tuple[int, int]], flip: str) -> Tensor:
        """``pooler`` (a ``MultiScaleRoIAlign``) on the view ``flip``: its C4 (or the backbone's dict of maps,
        ``feature_name`` among them), the boxes and image sizes in it."""
        maps = self.features(flip)
        return pooler(maps if isinstance(maps, dict) else {feature_name: maps}, self.mirrored(boxes, flip),
                      [flip_size(size, flip) for size in image_sizes])

"""The object-detection parts shared by ROI-GD and Faster R-CNN, and target checks.

``build_detector_parts(num_classes, config)`` builds, from torchvision's own
modules: the transform (:class:`~roigd.model.transform.GraspRCNNTransform`),
the ResNet body to C4, the RPN (``AnchorGenerator``, ``RPNHead``,
``RegionProposalNetwork``) and the ``RoIHeads`` (``MultiScaleRoIAlign`` on C4,
the object head, ``FastRCNNPredictor``). ROI-GD and the Faster R-CNN baseline
get identical parts, so the detector inside both is the same.

Shape shorthand: B images, N objects of an image, G grasps of an image,
R proposals, C classes including background.

Box losses are torchvision's (RPN: BCE + smooth-L1 over sampled anchors;
Fast R-CNN: ``fastrcnn_loss``); their normalisation plays the role of the
paper's alpha = 10.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import AnchorGenerator, RegionProposalNetwork, RPNHead
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops import boxes as box_ops

from roigd.errors import UsageError
from roigd.model.backbone import BackboneParts, build_backbone
from roigd.model.config import ModelConfig
from roigd.model.object_head import build_object_head
from roigd.model.test_flips import MirrorViews, flip_averaged, unflip_box_output
from roigd.model.transform import GraspRCNNTransform

FEATURE_NAME = "0"
"""Key of the C4 map in the feature dict torchvision's RPN and RoIAlign read."""


@dataclass
class DetectorParts:
    """Transform, C4 body, RPN and RoIHeads of one detector (plus the backbone it came from)."""

    transform: GraspRCNNTransform
    backbone: nn.Module
    rpn: RegionProposalNetwork
    roi_heads: RoIHeads
    backbone_parts: BackboneParts


def build_rpn(config: ModelConfig, in_channels: int) -> RegionProposalNetwork:
    """torchvision's RPN on C4 with the configured anchors and sampling."""
    anchors = AnchorGenerator(sizes=(tuple(config.rpn_anchor_sizes),),
                              aspect_ratios=(tuple(config.rpn_aspect_ratios),))
    head = RPNHead(in_channels, anchors.num_anchors_per_location()[0])
    return RegionProposalNetwork(
        anchors, head,
        fg_iou_thresh=config.rpn_fg_iou_thresh, bg_iou_thresh=config.rpn_bg_iou_thresh,
        batch_size_per_image=config.rpn_batch_size_per_image,
        positive_fraction=config.rpn_positive_fraction,
        pre_nms_top_n={"training": config.rpn_pre_nms_top_n_train, "testing": config.rpn_pre_nms_top_n_test},
        post_nms_top_n={"training": config.rpn_post_nms_top_n_train, "testing": config.rpn_post_nms_top_n_test},
        nms_thresh=config.rpn_nms_thresh)


def build_detector_parts(num_classes: int, config: ModelConfig, load_weights: bool = True) -> DetectorParts:
    """All parts of a C4 Faster R-CNN for ``num_classes`` foreground classes."""
    parts = build_backbone(config, load_weights)
    head, head_width = build_object_head(config, parts)
    roi_heads = RoIHeads(
        box_roi_pool=MultiScaleRoIAlign([FEATURE_NAME], output_size=config.roi_size,
                                        sampling_ratio=config.roi_sampling_ratio),
        box_head=head,
        box_predictor=FastRCNNPredictor(head_width, num_classes + 1),
        fg_iou_thresh=config.roi_fg_iou_thresh, bg_iou_thresh=config.roi_bg_iou_thresh,
        batch_size_per_image=config.roi_batch_size_per_image,
        positive_fraction=config.roi_positive_fraction,
        bbox_reg_weights=None,
        score_thresh=config.box_score_thresh, nms_thresh=config.box_nms_thresh,
        detections_per_img=config.detections_per_img)
    return DetectorParts(transform=GraspRCNNTransform(config), backbone=parts.body,
                         rpn=build_rpn(config, parts.c4_channels), roi_heads=roi_heads,
                         backbone_parts=parts)


@dataclass
class Detections:
    """Kept detections of one image and the index of the proposal each came from.

    boxes (N, 4) px of the network input, labels (N,) int64, scores (N,),
    roi_index (N,) int64 position in the image's proposals.
    """

    boxes: Tensor
    labels: Tensor
    scores: Tensor
    roi_index: Tensor


def select_detections(roi_heads: RoIHeads, class_logits: Tensor, box_regression: Tensor,
                      proposals: list[Tensor], image_shapes: list[tuple[int, int]]) -> list[Detections]:
    """torchvision's ``RoIHeads.postprocess_detections``, keeping each detection's proposal index.

    class_logits (sum R, C), box_regression (sum R, 4C). Per image: softmax,
    decode with the heads' box coder, clip, drop background, score threshold,
    tiny boxes, per-class NMS, at most ``detections_per_img``.
    """
    num_classes = class_logits.shape[-1]
    counts = [p.shape[0] for p in proposals]
    pred_boxes = roi_heads.box_coder.decode(box_regression, proposals).split(counts, 0)
    pred_scores = F.softmax(class_logits, -1).split(counts, 0)
    out = []
    for boxes, scores, image_shape in zip(pred_boxes, pred_scores, image_shapes):
        boxes = box_ops.clip_boxes_to_image(boxes, image_shape)[:, 1:].reshape(-1, 4)
        classes = torch.arange(1, num_classes, device=scores.device)
        labels = classes.view(1, -1).expand(scores.shape[0], -1).reshape(-1)
        rois = torch.arange(scores.shape[0], device=scores.device).view(-1, 1)
        rois = rois.expand(-1, num_classes - 1).reshape(-1)
        scores = scores[:, 1:].reshape(-1)
        keep = torch.where(scores > roi_heads.score_thresh)[0]
        keep = keep[box_ops.remove_small_boxes(boxes[keep], min_size=1e-2)]
        keep = keep[box_ops.batched_nms(boxes[keep], scores[keep], labels[keep], roi_heads.nms_thresh)]
        keep = keep[: roi_heads.detections_per_img]
        out.append(Detections(boxes=boxes[keep], labels=labels[keep], scores=scores[keep], roi_index=rois[keep]))
    return out


def detect_objects(roi_heads: RoIHeads, features: dict[str, Tensor], proposals: list[Tensor],
                   image_sizes: list[tuple[int, int]], views: MirrorViews,
                   flips: Sequence[str] = ()) -> tuple[Tensor, list[Detections]]:
    """The object head on the proposals, then :func:`select_detections` (eval).

    Returns the pooled proposal features (sum R, C4, S, S) and the kept
    detections of each image. With ``flips`` (read from the batch's ``views``) the
    box head's class logits and box deltas are averaged over the input and
    those views of it (mirror images), the proposals mirrored with it
    (:mod:`roigd.model.test_flips`); without, this is torchvision's
    ``RoIHeads`` forward in eval.
    """
    pooled = roi_heads.box_roi_pool(features, proposals, image_sizes)

    def outputs(flip: str | None) -> tuple[Tensor, Tensor]:
        if flip is None:
            return roi_heads.box_predictor(roi_heads.box_head(pooled))
        mirrored = views.pooled(roi_heads.box_roi_pool, FEATURE_NAME, proposals, image_sizes, flip)
        return roi_heads.box_predictor(roi_heads.box_head(mirrored))

    class_logits, box_regression = flip_averaged(outputs, unflip_box_output, flips)
    return pooled, select_detections(roi_heads, class_logits, box_regression, proposals, image_sizes)


def check_targets(targets: list[dict[str, Tensor]] | None, num_classes: int | None,
                  need_grasps: bool) -> None:
    """Raise UsageError unless targets follow the model interface.

    Each target: ``boxes`` (N, 4) float x1y1x2y2 px, ``labels`` (N,) int64 in
    1..num_classes (unchecked when ``num_classes`` is None), and, when
    ``need_grasps``, ``grasps`` (G, 5) float and ``grasp_owner`` (G,) int64 in
    0..N-1.
    """
    if targets is None:
        raise UsageError("training needs targets (a list with one dict per image)")
    for i, t in enumerate(targets):
        boxes, labels = t.get("boxes"), t.get("labels")
        if boxes is None or labels is None:
            raise UsageError(f"target {i}: needs 'boxes' and 'labels'")
        if boxes.ndim != 2 or boxes.shape[1] != 4 or not boxes.is_floating_point():
            raise UsageError(f"target {i}: boxes must be float (N, 4), got {tuple(boxes.shape)} {boxes.dtype}")
        if labels.shape != (boxes.shape[0],) or labels.dtype != torch.int64:
            raise UsageError(f"target {i}: labels must be int64 (N,) matching boxes")
        if num_classes is not None and labels.numel() and (labels.min() < 1 or labels.max() > num_classes):
            raise UsageError(f"target {i}: labels must lie in 1..{num_classes}")
        if need_grasps:
            _check_grasps(i, t, boxes.shape[0])


def _check_grasps(i: int, target: dict[str, Tensor], num_boxes: int) -> None:
    grasps, owner = target.get("grasps"), target.get("grasp_owner")
    if grasps is None or owner is None:
        raise UsageError(f"target {i}: needs 'grasps' and 'grasp_owner'")
    if grasps.ndim != 2 or grasps.shape[1] != 5 or not grasps.is_floating_point():
        raise UsageError(f"target {i}: grasps must be float (G, 5), got {tuple(grasps.shape)}")
    if owner.shape != (grasps.shape[0],) or owner.dtype != torch.int64:
        raise UsageError(f"target {i}: grasp_owner must be int64 (G,) matching grasps")
    if owner.numel() and (owner.min() < 0 or owner.max() >= num_boxes):
        raise UsageError(f"target {i}: grasp_owner must lie in 0..{num_boxes - 1}")

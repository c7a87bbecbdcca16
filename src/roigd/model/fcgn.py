"""FCGN: ROI-GD's grasp head on the whole image, class-agnostic (the baseline's grasp detector).

The whole (padded) network input is the only ROI and its grid is the C4 map
itself (cells of 16 px): the grasp head runs convolutionally on C4, each cell
holding k oriented anchors of ``grasp_anchor_size`` px. Every grasp of the
image is a target, whoever owns it; the anchor rule, hard-negative mining and
losses are ROI-GD's (:mod:`roigd.model.grasp_targets`).

Shape shorthand: B images, C channels of C4, gh x gw = C4 grid, k angles,
A = gh * gw * k anchors, K = ``fcgn_top_k``.

- training: ``loss_grasp_cls``, ``loss_grasp_reg`` (times ``grasp_loss_weight``);
  targets need ``grasps`` (boxes / labels are ignored; ``grasp_owner`` is not
  needed).
- eval: one detection per image: ``boxes`` (1, 4) = the whole image
  ``(0, 0, W - 1, H - 1)``, ``labels`` (1,) = 0 (no class: FCGN is
  class-agnostic), ``scores`` (1,) = 1, ``grasps`` (1, K, 5) best first,
  ``grasp_scores`` (1, K); original image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch
from torch import Tensor, nn

from roigd.errors import UsageError
from roigd.model.backbone import build_backbone, norm_layer_factory
from roigd.model.config import ModelConfig
from roigd.model.grasp_coder import GraspCoder, scale_grasps
from roigd.model.grasp_head import GraspHead
from roigd.model.grasp_targets import assign_grasp_targets, grasp_losses
from roigd.model.reach import reach_checked
from roigd.model.test_flips import MirrorViews, flip_averaged, unflip_head_output
from roigd.model.transform import GraspRCNNTransform


@dataclass
class ImageGrasps:
    """All decoded grasps of one image, original pixels: grasps (M, 5), scores (M,), best first."""

    grasps: Tensor
    scores: Tensor


class FCGN(nn.Module):
    """Whole-image grasp detector; ``num_classes`` is recorded but unused."""

    kind = "fcgn"

    def __init__(self, num_classes: int, config: ModelConfig, load_weights: bool = True) -> None:
        super().__init__()
        parts = build_backbone(config, load_weights)
        self.num_classes = num_classes
        self.config = config
        self.transform = GraspRCNNTransform(config)
        self.backbone = parts.body
        c4 = parts.c4_channels
        self.grasp_head = GraspHead(c4, config.grasp_width(c4), parts.block, config.grasp_residual_blocks,
                                    config.grasp_angles, norm_layer_factory(config.head_norm_layer))
        self.coder = GraspCoder(config.grasp_anchor_size, config.grasp_angles, config.grasp_target_std)

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None):
        """Grasp losses (training) or one whole-image detection per image (eval)."""
        if not self.training:
            return [reach_checked(self._whole_image_detection(img, found), img, self.config)
                    for img, found in zip(images, self.all_grasps(images))]
        if targets is None or any("grasps" not in t for t in targets):
            raise UsageError("FCGN training needs targets with 'grasps' (G, 5)")
        image_list, targets = self.transform(images, [{"boxes": t.get("boxes", _no_boxes(t["grasps"])),
                                                        "grasps": t["grasps"]} for t in targets])
        class_logits, deltas, rois, grid = self._run_head(image_list.tensors)
        grasps = torch.cat([t["grasps"] for t in targets]).to(rois.dtype)
        pair_roi = torch.cat([torch.full((t["grasps"].shape[0],), i, dtype=torch.long, device=rois.device)
                              for i, t in enumerate(targets)])
        grasp_targets = assign_grasp_targets(self.coder, rois, grid, grasps, pair_roi, self.config.positive_angle,
                                              self.config.grasp_ignore_near, self.config.grasp_positive_iou)
        losses = grasp_losses(class_logits, deltas, grasp_targets, self.config.grasp_hard_negative_ratio,
                              self.config.grasp_reg_weight, self.config.grasp_rank_weight)
        return {name: self.config.grasp_loss_weight * value for name, value in losses.items()}

    def all_grasps(self, images: list[Tensor], score_thresh: float | None = None) -> list[ImageGrasps]:
        """Every anchor's decoded grasp per image (score above ``score_thresh`` if given), best first.

        Eval only; grasps in original image pixels. With no threshold only the
        ``fcgn_top_k`` best are kept.
        """
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        image_list, _ = self.transform(images)
        class_logits, deltas, rois, grid = self._run_head(image_list.tensors)
        scores = torch.softmax(class_logits, dim=-1)[..., 1]
        grasps = self.coder.decode(deltas, self.coder.anchors(rois, grid))
        out = []
        for i, ((h, w), (oh, ow)) in enumerate(zip(image_list.image_sizes, original_sizes)):
            order = scores[i].argsort(descending=True)
            if score_thresh is None:
                order = order[: self.config.fcgn_top_k]
            else:
                order = order[scores[i][order] > score_thresh]
            out.append(ImageGrasps(grasps=scale_grasps(grasps[i][order], ow / w, oh / h), scores=scores[i][order]))
        return out

    def _run_head(self, batch: Tensor) -> tuple[Tensor, Tensor, Tensor, tuple[int, int]]:
        """Head outputs (B, A, 2), (B, A, 5), whole-input ROIs (B, 4) and the C4 grid.

        In eval with ``grasp_test_flips`` the outputs are averaged over the
        batch and its views (mirror images, :mod:`roigd.model.test_flips`; the whole
        input is its own mirror ROI).
        """
        features = self.backbone(batch)
        grid = (int(features.shape[-2]), int(features.shape[-1]))
        height, width = batch.shape[-2:]
        roi = torch.tensor([0.0, 0.0, float(width), float(height)], dtype=batch.dtype, device=batch.device)
        flips = () if self.training else self.config.grasp_test_flips
        views = MirrorViews(self.backbone, batch)

        def outputs(flip: str | None) -> tuple[Tensor, Tensor]:
            return self.grasp_head(features if flip is None else views.features(flip))

        class_logits, deltas = flip_averaged(outputs, partial(unflip_head_output, grid=grid), flips)
        return class_logits, deltas, roi.expand(batch.shape[0], 4), grid

    @staticmethod
    def _whole_image_detection(image: Tensor, found: ImageGrasps) -> dict[str, Tensor]:
        height, width = image.shape[-2:]
        box = torch.tensor([[0.0, 0.0, width - 1.0, height - 1.0]], device=image.device)
        return {"boxes": box, "labels": torch.zeros(1, dtype=torch.int64, device=image.device),
                "scores": torch.ones(1, device=image.device),
                "grasps": found.grasps[None], "grasp_scores": found.scores[None]}


def _no_boxes(like: Tensor) -> Tensor:
    return like.new_zeros((0, 4))

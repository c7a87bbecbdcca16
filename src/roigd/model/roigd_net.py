"""ROI-GD: objects, and for each object its own grasps, from one backbone pass.

Flow: transform -> ResNet to C4 -> RPN -> RoIAlign (S x S) -> object head ->
per-class NMS -> grasp head on the kept ROIs only (inference) / on the
foreground ROIs matched to their objects (training), on the same S x S
pooling or, with ``grasp_grid``, on C4 RoIAligned again on its own grid. At inference the heads'
outputs may be averaged over mirror images of the input
(``grasp_test_flips``, ``box_test_flips``: :mod:`roigd.model.test_flips`), and
the grasp head's class scores over several ROIs of each object
(``grasp_test_rois``: :mod:`roigd.model.roi_votes`); the grasp head may see
each detection's refined box instead of its proposal (``grasp_test_roi``).
With ``grasp_heads`` > 1 (an ensemble, :mod:`roigd.train.ensemble`; for
inference only) every head runs on the kept ROIs and their outputs are
averaged: ``grasp_head`` and ``extra_grasp_heads``.

Shape shorthand: B images, N objects of an image, G grasps, R ROIs,
S = the grasp head's grid (``grasp_grid``, by default ``roi_size``), k angles,
A = S * S * k grasp anchors per ROI,
K = ``grasp_top_k`` grasps kept per object.

Interface (torchvision's): ``model(images, targets)``.

- images: list of B float tensors (C, H, W), RGB in [0, 1] (+ depth in
  metres as channel 3 for ``rgd`` / ``rgbd``, for the reach check,
  ``grasp_min_height``: :mod:`roigd.model.reach`, and for ``grasp_depth``,
  where the grasp head also sees each ROI's height above the table, pooled
  on its grid from the transform's last channel), any size. With
  ``grasp_fine`` / ``grasp_finer`` the grasp head also sees each ROI's
  stride-8 / stride-4 backbone features (:mod:`roigd.model.grasp_inputs`).
- targets (training): per image ``boxes`` (N, 4) x1y1x2y2 px, ``labels`` (N,)
  int64 in 1..num_classes, ``grasps`` (G, 5) in :mod:`roigd.geometry`'s
  convention, ``grasp_owner`` (G,) int64 positions in ``boxes``.
- training returns ``loss_objectness``, ``loss_rpn_box_reg``,
  ``loss_classifier``, ``loss_box_reg``, ``loss_grasp_cls``,
  ``loss_grasp_reg`` (grasp losses already times ``grasp_loss_weight``; the
  total loss is their sum).
- eval returns per image ``boxes`` (N, 4), ``labels`` (N,), ``scores`` (N,),
  ``grasps`` (N, K, 5) best first and ``grasp_scores`` (N, K) (calibrated when the config has
  ``grasp_score_calibration``), in the
  original image's pixels.

A grasp ROI is the *proposal* a kept detection came from (the ROI whose
features the head was trained on), so running the head only on kept ROIs
gives exactly the grasps a run on every ROI would keep. The state dict's
``backbone``, ``rpn`` and ``roi_heads`` keys are those of the
``faster-rcnn`` model.
"""

from __future__ import annotations

from functools import partial

import torch
from torch import Tensor, nn
from torchvision.models.detection.generalized_rcnn import GeneralizedRCNN
from torchvision.models.detection.roi_heads import fastrcnn_loss
from torchvision.ops import MultiScaleRoIAlign

from roigd.errors import RoigdError
from roigd.model.backbone import norm_layer_factory
from roigd.model.config import ModelConfig
from roigd.model.detector import FEATURE_NAME, Detections, build_detector_parts, check_targets, detect_objects
from roigd.model.distill import distillation_loss, frozen_teacher
from roigd.model.grasp_coder import GraspCoder
from roigd.model.grasp_head import GraspHead, calibrate_scores, decode_top_grasps
from roigd.model.grasp_inputs import FINE_NAME, FINER_NAME, GraspInputs, backbone_maps, split_height
from roigd.model.grasp_targets import assign_grasp_targets, grasp_losses
from roigd.model.reach import candidates_per_object, reach_checked
from roigd.model.roi_votes import vote_rois, voted_logits
from roigd.model.test_flips import MirrorViews, flip_averaged, unflip_head_output


class ROIGD(GeneralizedRCNN):
    """ROI-GD for ``num_classes`` foreground classes (label 0 is background)."""

    kind = "roigd"

    def __init__(self, num_classes: int, config: ModelConfig, load_weights: bool = True) -> None:
        parts = build_detector_parts(num_classes, config, load_weights)
        super().__init__(parts.backbone, parts.rpn, parts.roi_heads, parts.transform)
        self.num_classes = num_classes
        self.config = config
        c4 = parts.backbone_parts.c4_channels
        backbone = parts.backbone_parts
        fine = backbone.fine_channels if config.grasp_fine else 0
        finer = backbone.finer_channels if config.grasp_finer else 0
        def new_grasp_head() -> GraspHead:
            return GraspHead(c4, config.grasp_width(c4), parts.backbone_parts.block, config.grasp_residual_blocks,
                             config.grasp_angles, norm_layer_factory(config.head_norm_layer),
                             height_input=config.grasp_depth, fine_channels=fine, finer_channels=finer)

        self.grasp_head = new_grasp_head()
        self.extra_grasp_heads = nn.ModuleList(new_grasp_head() for _ in range(config.grasp_heads - 1))
        # the backbone stages whose outputs the grasp head also sees (grasp_fine, grasp_finer), by position
        self._taps = {**({backbone.fine_index: FINE_NAME} if config.grasp_fine else {}),
                      **({backbone.finer_index: FINER_NAME} if config.grasp_finer else {})}
        self.coder = GraspCoder(config.grasp_anchor_size, config.grasp_angles, config.grasp_target_std)
        self.grid = (config.grasp_grid_size, config.grasp_grid_size)
        # the grasp head's own RoIAlign of C4 where its grid is not the object head's (grasp_grid); no weights
        self.grasp_roi_pool: nn.Module | None = None
        if config.grasp_grid_size != config.roi_size:
            self.grasp_roi_pool = MultiScaleRoIAlign([FEATURE_NAME], output_size=self.grid,
                                                     sampling_ratio=config.roi_sampling_ratio)
        self._teacher: list[GraspHead] = []  # a list: not a registered submodule, not in the state dict

    def set_grasp_teacher(self, head: GraspHead) -> None:
        """The frozen grasp head that ``grasp_distill_weight`` > 0 distils from (training only)."""
        self._teacher[:] = [frozen_teacher(head)]

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None):
        """Losses (training) or per-image detections with grasps (eval); see the module docstring."""
        if self.training:
            if len(self.extra_grasp_heads):
                raise RoigdError(f"an ensemble of {self.config.grasp_heads} grasp heads (grasp_heads) is for "
                                 "inference; train its members one by one and join them with roigd ensemble")
            check_targets(targets, self.num_classes, need_grasps=True)
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        image_list, targets = self.transform(images, targets)
        image_list, heights = split_height(image_list, self.config.grasp_depth)
        maps = self._backbone_maps(image_list.tensors)
        features = {FEATURE_NAME: maps[FEATURE_NAME]}
        proposals, rpn_losses = self.rpn(image_list, features, targets)
        views = MirrorViews(self._backbone_maps, image_list.tensors)  # test-time flips; training: distillation's
        extra = GraspInputs(heights, maps.get(FINE_NAME), views, self.grid, self.config.roi_sampling_ratio,
                            maps.get(FINER_NAME))
        if self.training:
            return {**rpn_losses, **self._training_losses(features, proposals, image_list.image_sizes, targets,
                                                          views, extra)}
        results = self._detect(features, proposals, image_list.image_sizes, views, extra)
        results = self.transform.postprocess(results, image_list.image_sizes, original_sizes)
        return [reach_checked(r, image, self.config, self.config.grasp_top_k) for r, image in zip(results, images)]

    def _training_losses(self, features: dict[str, Tensor], proposals: list[Tensor],
                         image_sizes: list[tuple[int, int]], targets: list[dict[str, Tensor]],
                         views: MirrorViews, extra: GraspInputs) -> dict[str, Tensor]:
        heads = self.roi_heads
        proposals, matched, labels, box_targets = heads.select_training_samples(proposals, targets)
        pooled = heads.box_roi_pool(features, proposals, image_sizes)
        class_logits, box_regression = heads.box_predictor(heads.box_head(pooled))
        loss_classifier, loss_box_reg = fastrcnn_loss(class_logits, box_regression, labels, box_targets)
        losses = {"loss_classifier": loss_classifier, "loss_box_reg": loss_box_reg}
        weight = self.config.grasp_loss_weight
        grasp = self._grasp_training_losses(features, pooled, proposals, matched, labels, targets, image_sizes,
                                            views, extra)
        return {**losses, **{name: weight * value for name, value in grasp.items()}}

    def _grasp_training_losses(self, features: dict[str, Tensor], pooled: Tensor, proposals: list[Tensor],
                               matched: list[Tensor], labels: list[Tensor], targets: list[dict[str, Tensor]],
                               image_sizes: list[tuple[int, int]], views: MirrorViews,
                               extra: GraspInputs) -> dict[str, Tensor]:
        """Grasp losses of the foreground ROIs (IoU >= roi_fg_iou_thresh with their object).

        pooled: the object head's RoIAlign of all sampled ``proposals``, the
        grasp head's input unless it has a grid of its own (``grasp_grid``).
        """
        rois, pos, pair_roi, grasps = foreground_grasp_pairs(proposals, matched, labels, targets)
        if pos.numel() == 0:
            pos = torch.zeros(1, dtype=torch.long, device=pooled.device)
            rois = torch.cat(proposals)[:1]
        per_image = split_per_image(rois, pos, proposals)
        inputs = extra.pooled(per_image, image_sizes, None) if extra.any else {}
        grasp_pooled = self._grasp_pool(features, per_image, image_sizes, pooled, pos)
        class_logits, deltas = self.grasp_head(grasp_pooled, **inputs)
        grasp_targets = assign_grasp_targets(self.coder, rois, self.grid, grasps, pair_roi,
                                             self.config.positive_angle,
                                             self.config.grasp_ignore_near, self.config.grasp_positive_iou)
        losses = grasp_losses(class_logits, deltas, grasp_targets, self.config.grasp_hard_negative_ratio,
                              self.config.grasp_reg_weight, self.config.grasp_rank_weight)
        if self.config.grasp_distill_weight > 0:
            teacher = self._teacher_outputs(grasp_pooled, per_image, image_sizes, views)
            losses["loss_grasp_distill"] = self.config.grasp_distill_weight * distillation_loss(
                class_logits, deltas, *teacher, self.config.grasp_reg_weight)
        return losses

    def _teacher_outputs(self, pooled: Tensor, rois: list[Tensor], image_sizes: list[tuple[int, int]],
                         views: MirrorViews) -> tuple[Tensor, Tensor]:
        """The teacher's class logits (R, A, 2) and deltas (R, A, 5) on these ROIs, without gradients.

        pooled (R, C4, S, S): the ROIs' features; rois: the same R ROIs per
        image of the batch. Averaged over ``grasp_distill_flips`` views of the
        batch (``views``: their features come from the network's own backbone)
        as the test-time flips average them (:func:`flip_averaged`).
        """
        if not self._teacher:
            raise RoigdError("grasp_distill_weight > 0 needs a teacher grasp head (set_grasp_teacher)")
        with torch.no_grad():
            return self._head_over_views((self._teacher[0],), pooled, rois, image_sizes, views,
                                         self.config.grasp_distill_flips)

    def _head_over_views(self, heads: tuple[GraspHead, ...], pooled: Tensor, rois: list[Tensor],
                         image_sizes: list[tuple[int, int]], views: MirrorViews, flips: tuple[str, ...],
                         extra: GraspInputs | None = None) -> tuple[Tensor, Tensor]:
        """The mean of ``heads``' class logits (R, A, 2) and deltas (R, A, 5) on R ROIs, averaged over the input
        and ``flips``.

        heads: one grasp head, or an ensemble's (``grasp_heads``: :attr:`_grasp_heads`), all run on each view's
        inputs pooled once. pooled (R, C4, S, S): the ROIs' features in the input; rois: the same
        R ROIs per image of the batch, pooled again in each view of ``views``
        (:func:`flip_averaged`, :func:`unflip_head_output`); ``extra``: what
        else the head sees (``grasp_depth``, ``grasp_fine``), pooled alike in
        each view; None for a head that sees nothing else (a teacher).
        """
        def outputs(flip: str | None) -> tuple[Tensor, Tensor]:
            inputs = {} if extra is None else extra.pooled(rois, image_sizes, flip)
            features = pooled if flip is None else views.pooled(self._grasp_c4_pooler, FEATURE_NAME, rois,
                                                                  image_sizes, flip)
            return mean_outputs([head(features, **inputs) for head in heads])

        return flip_averaged(outputs, partial(unflip_head_output, grid=self.grid), flips)

    @property
    def _grasp_c4_pooler(self) -> nn.Module:
        """The RoIAlign of C4 on the grasp head's grid: the object head's, or its own (``grasp_grid``)."""
        return self.roi_heads.box_roi_pool if self.grasp_roi_pool is None else self.grasp_roi_pool

    def _grasp_pool(self, features: dict[str, Tensor], rois: list[Tensor], image_sizes: list[tuple[int, int]],
                    object_pooled: Tensor, index: Tensor) -> Tensor:
        """The grasp head's C4 input (R, C4, S, S) for R ROIs (per image): ``object_pooled[index]``, the object
        head's RoIAlign of the same ROIs (``index`` (R,) into its rows), when the grids agree, else C4 pooled again
        on the grasp head's grid (the object head's pooling is then not gathered)."""
        if self.grasp_roi_pool is None:
            return object_pooled[index]
        return self.grasp_roi_pool(features, rois, image_sizes)

    @property
    def _grasp_heads(self) -> tuple[GraspHead, ...]:
        """``grasp_head`` and, for an ensemble (``grasp_heads`` > 1), ``extra_grasp_heads``."""
        return (self.grasp_head, *self.extra_grasp_heads)

    def _backbone_maps(self, batch: Tensor) -> dict[str, Tensor]:
        """C4 and (``grasp_fine``, ``grasp_finer``) the stride-8 and 4 maps of ``batch``: :func:`backbone_maps`."""
        return backbone_maps(self.backbone, batch, self._taps)

    def _detect(self, features: dict[str, Tensor], proposals: list[Tensor], image_sizes: list[tuple[int, int]],
                views: MirrorViews, extra: GraspInputs) -> list[dict[str, Tensor]]:
        pooled, detections = detect_objects(self.roi_heads, features, proposals, image_sizes, views,
                                            self.config.box_test_flips)
        return self._attach_grasps(features, views, pooled, proposals, detections, image_sizes, extra)

    def _attach_grasps(self, features: dict[str, Tensor], views: MirrorViews, pooled: Tensor,
                       proposals: list[Tensor], detections: list[Detections],
                       image_sizes: list[tuple[int, int]], extra: GraspInputs | None = None
                       ) -> list[dict[str, Tensor]]:
        """Run the grasp head on the kept ROIs of all images at once and split per image.

        With ``grasp_test_flips`` its outputs are averaged over the batch and
        its views (mirror images, ``views``, :mod:`roigd.model.test_flips`);
        with ``grasp_test_rois`` > 1 its class logits over other ROIs of each
        detection (:meth:`_roi_votes`). pooled: the object head's RoIAlign
        of all ``proposals``.
        """
        counts = [d.boxes.shape[0] for d in detections]
        rois, pooled = self._grasp_rois(features, pooled, proposals, detections, image_sizes)
        class_logits, deltas = self._head_over_views(self._grasp_heads, pooled, list(rois.split(counts)), image_sizes,
                                                     views, self.config.grasp_test_flips, extra)
        anchors = self.coder.anchors(rois, self.grid)
        if self.config.grasp_test_rois > 1:
            class_logits = self._roi_votes(features, views, proposals, detections, image_sizes, anchors,
                                           class_logits, extra)
        top = decode_top_grasps(self.coder, class_logits, deltas, anchors, candidates_per_object(self.config))
        scores = calibrate_scores(top.scores, self.config.grasp_score_calibration)
        return [{"boxes": d.boxes, "labels": d.labels, "scores": d.scores, "grasps": g, "grasp_scores": s}
                for d, g, s in zip(detections, top.grasps.split(counts), scores.split(counts))]

    def _grasp_rois(self, features: dict[str, Tensor], pooled: Tensor, proposals: list[Tensor],
                    detections: list[Detections], image_sizes: list[tuple[int, int]]) -> tuple[Tensor, Tensor]:
        """The ROIs the grasp head sees (N, 4) px of the input, image by image, and their RoIAlign (N, C4, S, S).

        ``grasp_test_roi``: each detection's proposal (the paper; its pooling
        is taken from ``pooled``, the object head's, unless the grasp head
        has a grid of its own) or its refined box (pooled again).
        """
        if self.config.grasp_test_roi == "box":
            boxes = [d.boxes for d in detections]
            return torch.cat(boxes), self._grasp_c4_pooler(features, boxes, image_sizes)
        offsets = torch.tensor([0] + [p.shape[0] for p in proposals[:-1]], device=pooled.device).cumsum(0)
        index = torch.cat([d.roi_index + offset for d, offset in zip(detections, offsets)])
        kept = [p[d.roi_index] for d, p in zip(detections, proposals)]
        return torch.cat(kept), self._grasp_pool(features, kept, image_sizes, pooled, index)

    def _roi_votes(self, features: dict[str, Tensor], views: MirrorViews, proposals: list[Tensor],
                   detections: list[Detections], image_sizes: list[tuple[int, int]], anchors: Tensor,
                   class_logits: Tensor, extra: GraspInputs | None = None) -> Tensor:
        """The kept ROIs' class logits (N, A, 2) averaged with the votes of each detection's other ROIs.

        anchors (N, A, 5): the kept ROIs' grasp anchors. The other ROIs
        (:func:`roigd.model.roi_votes.vote_rois`, ``grasp_test_rois`` - 1 per
        detection) are pooled from the input's C4 (and its views, with
        ``grasp_test_flips``); the head runs on the real ones only (the
        padding abstains).
        """
        others = self.config.grasp_test_rois - 1
        box_is_own = self.config.grasp_test_roi == "box"
        chosen = [vote_rois(d.boxes, d.roi_index, p, others, self.config.grasp_vote_iou, box_is_own)
                  for d, p in zip(detections, proposals)]
        other_rois = torch.cat([c[0] for c in chosen])  # (N, M', 4)
        real = torch.cat([c[1] for c in chosen])
        per_image = [rois[is_real] for rois, is_real in chosen]  # (n_i, 4) each, detection by detection
        pooled = self._grasp_c4_pooler(features, per_image, image_sizes)
        real_logits, _ = self._head_over_views(self._grasp_heads, pooled, per_image, image_sizes, views,
                                               self.config.grasp_test_flips, extra)
        votes = class_logits.new_zeros((*other_rois.shape[:2], *class_logits.shape[1:]))  # (N, M', A, 2)
        votes[real] = real_logits
        return voted_logits(class_logits, anchors, votes, other_rois, real, self.grid)


def mean_outputs(outputs: list[tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
    """The mean of several grasp heads' (class logits, deltas) on the same anchors; one head's as they are."""
    if len(outputs) == 1:
        return outputs[0]
    return (torch.stack([logits for logits, _ in outputs]).mean(0),
            torch.stack([deltas for _, deltas in outputs]).mean(0))


def split_per_image(rois: Tensor, pos: Tensor, proposals: list[Tensor]) -> list[Tensor]:
    """``rois`` (R, 4) split per image: they are the ROIs at the sorted positions ``pos`` (R,) of the concatenated
    ``proposals``."""
    ends = torch.tensor([p.shape[0] for p in proposals], device=pos.device).cumsum(0)
    image = torch.bucketize(pos, ends, right=True)
    return list(rois.split(torch.bincount(image, minlength=len(proposals)).tolist()))


def foreground_grasp_pairs(proposals: list[Tensor], matched: list[Tensor], labels: list[Tensor],
                           targets: list[dict[str, Tensor]]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Foreground ROIs and their (ROI, own grasp) pairs over the batch.

    Returns rois (Rp, 4), pos (Rp,) positions in the concatenated sampled
    ROIs, pair_roi (P,) positions in ``rois``, grasps (P, 5): every grasp
    whose owner is the object the ROI was matched to, and no other.
    """
    labels_all = torch.cat(labels)
    pos = torch.where(labels_all > 0)[0]
    object_offset = torch.tensor([0] + [t["boxes"].shape[0] for t in targets[:-1]],
                                 device=labels_all.device).cumsum(0)
    image_of_roi = torch.cat([torch.full_like(m, i) for i, m in enumerate(matched)])
    roi_object = (torch.cat(matched) + object_offset[image_of_roi])[pos]
    grasps = torch.cat([t["grasps"] for t in targets]).to(proposals[0].dtype)
    grasp_object = torch.cat([t["grasp_owner"] + offset for t, offset in zip(targets, object_offset)])
    pair_roi, pair_grasp = torch.nonzero(roi_object[:, None] == grasp_object[None, :], as_tuple=True)
    return torch.cat(proposals)[pos], pos, pair_roi, grasps[pair_grasp]

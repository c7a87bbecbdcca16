"""The Faster R-CNN baseline: torchvision's ``GeneralizedRCNN`` on ROI-GD's detector parts.

Same transform, ResNet-to-C4 backbone, RPN and object head as
:class:`roigd.model.roigd_net.ROIGD` (built by
:func:`roigd.model.detector.build_detector_parts`), run by torchvision's own
forward. Training returns torchvision's four losses; eval returns its
``boxes``, ``labels``, ``scores`` plus empty ``grasps`` (N, 0, 5) and
``grasp_scores`` (N, 0), so every model shares one output schema.
Targets may omit grasps.
"""

from __future__ import annotations

from torch import Tensor
from torchvision.models.detection.generalized_rcnn import GeneralizedRCNN

from roigd.model.config import ModelConfig
from roigd.model.detector import FEATURE_NAME, build_detector_parts, check_targets, detect_objects
from roigd.model.test_flips import MirrorViews


class FasterRCNNDetector(GeneralizedRCNN):
    """Objects only, for ``num_classes`` foreground classes (label 0 is background)."""

    kind = "faster-rcnn"

    def __init__(self, num_classes: int, config: ModelConfig, load_weights: bool = True) -> None:
        parts = build_detector_parts(num_classes, config, load_weights)
        super().__init__(parts.backbone, parts.rpn, parts.roi_heads, parts.transform)
        self.num_classes = num_classes
        self.config = config

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None):
        """torchvision's losses (training) or detections with empty grasps (eval)."""
        if self.training:
            check_targets(targets, self.num_classes, need_grasps=False)
            return super().forward(images, targets)
        output = super().forward(images) if not self.config.box_test_flips else self._flip_averaged(images)
        return [{**d, "grasps": d["boxes"].new_zeros((d["boxes"].shape[0], 0, 5)),
                 "grasp_scores": d["scores"].new_zeros((d["scores"].shape[0], 0))} for d in output]

    def _flip_averaged(self, images: list[Tensor]) -> list[dict[str, Tensor]]:
        """Eval with ``box_test_flips``: the box head averaged over the input and its mirror images."""
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        image_list, _ = self.transform(images)
        features = {FEATURE_NAME: self.backbone(image_list.tensors)}
        proposals, _ = self.rpn(image_list, features)
        _, detections = detect_objects(self.roi_heads, features, proposals, image_list.image_sizes,
                                       MirrorViews(self.backbone, image_list.tensors), self.config.box_test_flips)
        results = [{"boxes": d.boxes, "labels": d.labels, "scores": d.scores} for d in detections]
        return self.transform.postprocess(results, image_list.image_sizes, original_sizes)

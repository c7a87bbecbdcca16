"""Build any of the four networks by name.

``build_model(kind, num_classes, config)`` with ``kind`` one of ``MODEL_KINDS``:

- ``"roigd"``: :class:`roigd.model.roigd_net.ROIGD`, objects and their own grasps.
- ``"fcgn"``: :class:`roigd.model.fcgn.FCGN`, class-agnostic grasps on the
  whole image (one detection per image: the whole image, label 0).
- ``"faster-rcnn"``: :class:`roigd.model.faster_rcnn.FasterRCNNDetector`,
  torchvision's ``GeneralizedRCNN`` built from the same transform, backbone,
  RPN and object head as ROI-GD (objects only; empty grasps ``(N, 0, 5)``).
- ``"cascade"``: :class:`roigd.model.cascade.Cascade`, a Faster R-CNN and an
  FCGN; each object takes the closest FCGN grasp with score > 0.25.

``num_classes`` counts foreground classes; label 0 is background. Every model
has ``.kind`` (the name above), ``.num_classes`` and ``.config`` attributes.

The networks come with their weights in channels-last memory layout: the same
numbers (outputs equal to about 1e-4 px), faster convolutions. On the 2-core
CPU of ``README.md``, ROI-GD at 480 x 640 (the shipped model): inference about
16% faster, a training step of 4 images about 30% faster. A network built
from its class directly keeps PyTorch's default layout and gives the same results.
"""

from __future__ import annotations

import torch
from torch import nn

from roigd.errors import UsageError
from roigd.model.cascade import Cascade
from roigd.model.config import GRASP_BRANCHES, MODEL_KINDS, ModelConfig
from roigd.model.faster_rcnn import FasterRCNNDetector
from roigd.model.fcgn import FCGN
from roigd.model.roigd_net import ROIGD

_BUILDERS = {"roigd": ROIGD, "fcgn": FCGN, "faster-rcnn": FasterRCNNDetector, "cascade": Cascade}


def build_model(kind: str, num_classes: int, config: ModelConfig | None = None,
                load_weights: bool = True) -> nn.Module:
    """A new network of ``kind`` for ``num_classes`` foreground classes.

    ``config`` defaults to ``ModelConfig()`` (the paper's settings).
    ``load_weights=False`` skips reading ``config.weights`` but keeps the
    architecture it implies (frozen batch norm, frozen stages): use it when a
    checkpoint's state dict will be loaded next.
    """
    config = ModelConfig() if config is None else config
    if kind not in MODEL_KINDS:
        raise UsageError(f"unknown model {kind!r}; choose one of {', '.join(MODEL_KINDS)}")
    if num_classes < 1 and kind != "fcgn":
        raise UsageError(f"model {kind!r} needs at least one foreground class, got {num_classes}")
    for branch in GRASP_BRANCHES:
        if getattr(config, branch.field) and kind != "roigd":
            raise UsageError(f"the grasp head's {branch.input} input ({branch.option}) is ROI-GD's; this is a "
                             f"{kind} network")
    if config.grasp_grid is not None and kind != "roigd":
        raise UsageError(f"a grid of its own for the grasp head (--grasp-grid {config.grasp_grid}) is ROI-GD's; this "
                         f"is a {kind} network")
    if config.grasp_heads > 1 and kind != "roigd":
        raise UsageError(f"an ensemble of grasp heads (grasp_heads {config.grasp_heads}) is ROI-GD's; this is a "
                         f"{kind} network")
    return _BUILDERS[kind](num_classes, config, load_weights).to(memory_format=torch.channels_last)

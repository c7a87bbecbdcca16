"""roigd.model: ROI-GD, FCGN, Faster R-CNN and the cascade (torch / torchvision).

Start with :func:`roigd.model.factory.build_model` and
:class:`roigd.model.config.ModelConfig`; the interface (torchvision's
``model(images, targets)``) is described in :mod:`roigd.model.roigd_net`.
"""

from typing import Any

from roigd.model.config import ModelConfig

__all__ = ["MODEL_KINDS", "ModelConfig", "build_model"]


def __getattr__(name: str) -> Any:
    """Import torch only when a network is asked for (keeps ``roigd score`` light)."""
    if name in ("MODEL_KINDS", "build_model"):
        from roigd.model import factory

        return getattr(factory, name)
    raise AttributeError(f"module 'roigd.model' has no attribute {name!r}")

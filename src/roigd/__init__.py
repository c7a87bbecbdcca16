"""roigd: ROI-based robotic grasp detection for object-overlapping scenes.

``from roigd import Detector``; ``Detector.load()`` gives the default model
(or pass a checkpoint path), and ``Detector(...)(image)`` every object with its
own grasps. torch is imported on first use of these names.
"""

from typing import Any

__version__ = "0.1.0"

__all__ = ["DetectedObject", "DetectionResult", "Detector", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("Detector", "DetectionResult", "DetectedObject"):
        from roigd import api

        return getattr(api, name)
    raise AttributeError(f"module 'roigd' has no attribute {name!r}")

"""roigd: ROI-based robotic grasp detection for object-overlapping scenes."""

__version__ = "0.1.0"

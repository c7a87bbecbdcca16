"""Shared fixtures: where the real samples live."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """``../shared/data`` beside the checkout (or ``$ROIGD_SHARED_DATA``)."""
    override = os.environ.get("ROIGD_SHARED_DATA")
    path = Path(override) if override else REPO_ROOT.parent / "shared" / "data"
    if not path.is_dir():
        raise RuntimeError(f"real samples not found at {path}; set ROIGD_SHARED_DATA")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return shared_data_dir()


def write_tiny_checkpoint(path: Path, names: tuple[str, ...] = ("ball", "mug"), input_mode: str = "rgb",
                          **changes) -> Path:
    """Save an untrained ROI-GD at 64-96 px that keeps every detection (score threshold 0); ``changes``: other
    ModelConfig fields."""
    import torch

    from roigd.data.torch_dataset import LabelMap
    from roigd.model.config import ModelConfig
    from roigd.model.factory import build_model
    from roigd.train.checkpoint import Checkpoint, save_checkpoint

    torch.manual_seed(0)
    config = ModelConfig(backbone="resnet18", weights=None, norm_layer="gn", min_size=64, max_size=96,
                         object_head="light", light_channels=16, light_representation=32, input_mode=input_mode,
                         rpn_anchor_sizes=(16, 32), rpn_pre_nms_top_n_test=40, rpn_post_nms_top_n_test=8,
                         detections_per_img=5, box_score_thresh=0.0, **changes)
    model = build_model("roigd", len(names), config)
    save_checkpoint(path, Checkpoint(model_kind="roigd", model_config=config.to_dict(),
                                     label_map=LabelMap(tuple(names)).to_dict(), step=0, model=model.state_dict()))
    return path


@pytest.fixture(scope="session")
def tiny_checkpoint():
    """The function that writes an untrained checkpoint: ``tiny_checkpoint(path, names, input_mode)``."""
    return write_tiny_checkpoint

"""The depth channel: standardised per image, or height above the table plane."""

from __future__ import annotations

import pytest
import torch

from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.transform import HEIGHT_UNIT, GraspRCNNTransform, height_above_plane, standardise_depth


def _tilted_table(height: int = 120, width: int = 160) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth (metres) of a tilted plane seen by a pinhole camera, and a 1.5 cm block on it (mask)."""
    fx = fy = 150.0
    rows, cols = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                                indexing="ij")
    # plane n . X = d with the camera 0.7 m away, tilted about the x axis; along each pixel's ray z = d / (n . ray)
    ray = torch.stack([(cols - width / 2) / fx, (rows - height / 2) / fy, torch.ones_like(rows)], dim=-1)
    normal = torch.tensor([0.0, -0.4, 1.0], dtype=torch.float64)
    table = 0.7 / (ray @ normal)
    block = (rows >= 40) & (rows < 60) & (cols >= 50) & (cols < 90)
    depth = table.clone()
    depth[block] -= 0.015  # 1.5 cm nearer along the optical axis
    return depth.float(), block


def test_height_above_a_tilted_table_is_flat_and_objects_stand_out() -> None:
    depth, block = _tilted_table()
    depth[0, :10] = float("nan")
    depth[5, 5] = 0.0
    height = height_above_plane(depth)
    assert height.shape == depth.shape and height.dtype == depth.dtype
    table = ~block
    table[0, :10] = False
    table[5, 5] = False
    assert float(height[table].abs().max()) < 0.01  # the table is at 0 (within 0.2 mm)
    torch.testing.assert_close(height[block], torch.full_like(height[block], 0.015 / HEIGHT_UNIT), atol=0.02, rtol=0)
    assert torch.all(height[0, :10] == 0) and height[5, 5] == 0  # missing pixels
    # standardised depth of the same image: the table's slope is larger than the block
    z = standardise_depth(torch.nan_to_num(depth, nan=0.0))
    assert float(z[table].max() - z[table].min()) > 3 * float((z[block].mean() - z[table].mean()).abs())


def test_height_of_degenerate_depth_is_zero_or_clipped() -> None:
    assert torch.all(height_above_plane(torch.zeros(8, 8)) == 0)
    assert torch.all(height_above_plane(torch.full((8, 8), float("nan"))) == 0)
    flat = torch.full((16, 16), 0.8)
    flat[4:8, 4:8] = 0.3  # half a metre above the table: clipped
    height = height_above_plane(flat)
    assert float(height[5, 5]) == 5.0 and float(height[0, 0].abs()) < 1e-4


def test_the_transform_uses_the_configured_encoding() -> None:
    depth, _ = _tilted_table()
    image = torch.cat([torch.rand(3, *depth.shape), depth[None]])
    for encoding, function in (("standardised", standardise_depth), ("height", height_above_plane)):
        transform = GraspRCNNTransform(ModelConfig(input_mode="rgbd", depth_encoding=encoding))
        torch.testing.assert_close(transform.normalize(image)[3], function(depth))
    with pytest.raises(UsageError, match="depth_encoding"):
        ModelConfig(depth_encoding="metres")

"""What ROI-GD's grasp head sees of each ROI besides its pooled C4: beyond the paper, all off by default.

- ``grasp_depth``: the height above the table (the transform's last channel,
  split off before the backbone by :func:`split_height`), RoIAligned on the
  ROI's S x S grid at the input's resolution: (R, 1, S, S).
- ``grasp_fine``: the backbone's stride-8 map (taken on the way to C4,
  :func:`backbone_maps`), RoIAligned on a 2S x 2S grid: (R, Cf, 2S, 2S).
- ``grasp_finer``: its stride-4 map, likewise on a 4S x 4S grid: (R, Cf4, 4S, 4S).

All are pooled in the input or in one of its test-time views
(:class:`roigd.model.test_flips.MirrorViews`) with the same sampling as the
object head's RoIAlign of C4, so a view's inputs are the view of the input's
(up to the pixel that the continuous box mirror and the pixel mirror differ by).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn
from torchvision.models.detection.image_list import ImageList
from torchvision.ops import roi_align

from roigd.model.detector import FEATURE_NAME
from roigd.model.test_flips import MirrorViews

HEIGHT_NAME = "height"
"""The name the height maps go by in a pooler's feature dict (``grasp_depth``)."""
FINE_NAME = "fine"
"""The name of the stride-8 map in :func:`backbone_maps`' dict (``grasp_fine``)."""
FINE_STRIDE = 8
FINER_NAME = "finer"
"""The name of the stride-4 map in :func:`backbone_maps`' dict (``grasp_finer``)."""
FINER_STRIDE = 4


def backbone_maps(body: nn.Sequential, batch: Tensor, taps: dict[int, str]) -> dict[str, Tensor]:
    """C4 of ``batch`` (B, C, H, W) under :data:`FEATURE_NAME`, and for each ``position: name`` of ``taps`` the
    output of ``body[position]`` under that name (:data:`FINE_NAME`: the stride-8 map, :data:`FINER_NAME`: the
    stride-4 map); one pass through ``body``."""
    if not taps:
        return {FEATURE_NAME: body(batch)}
    maps = {}
    x = batch
    for i, module in enumerate(body):
        x = module(x)
        if i in taps:
            maps[taps[i]] = x
    maps[FEATURE_NAME] = x
    return maps


def split_height(image_list: ImageList, grasp_depth: bool) -> tuple[ImageList, MirrorViews | None]:
    """The batch without its last channel, the height map (``grasp_depth``), and that channel's views; or
    ``image_list`` as it is and None.

    The height's views need no network: "the backbone" of its MirrorViews is the identity.
    """
    if not grasp_depth:
        return image_list, None
    tensors = image_list.tensors
    heights = MirrorViews(_identity, tensors[:, -1:])
    return ImageList(tensors[:, :-1], image_list.image_sizes), heights


def _identity(batch: Tensor) -> Tensor:
    return batch


@dataclass
class GraspInputs:
    """A batch's extra grasp-head inputs, pooled per ROI on demand.

    heights: the batch's height maps (B, 1, H, W) and their views, or None;
    fine: the input's stride-8 map (B, Cf, H/8, W/8), or None; views: the
    batch's backbone maps per view (dicts with :data:`FINE_NAME` and
    :data:`FINER_NAME`), for ``fine`` and ``finer`` in a view; grid: the ROI
    grid (S, S); sampling_ratio: RoIAlign's, the object head's; finer: the
    input's stride-4 map (B, Cf4, H/4, W/4), or None.
    """

    heights: MirrorViews | None
    fine: Tensor | None
    views: MirrorViews | None
    grid: tuple[int, int]
    sampling_ratio: int
    finer: Tensor | None = None

    @property
    def any(self) -> bool:
        """Whether the head takes any extra input."""
        return self.heights is not None or self.fine is not None or self.finer is not None

    def pooled(self, rois: list[Tensor], image_sizes: list[tuple[int, int]], flip: str | None) -> dict[str, Tensor]:
        """The head's keyword inputs for R ROIs (per image, px of the input) in the view ``flip`` (None: the
        input): ``height`` (R, 1, S, S), ``fine`` (R, Cf, 2S, 2S) and ``finer`` (R, Cf4, 4S, 4S), each where there
        is one."""
        out: dict[str, Tensor] = {}
        if self.heights is not None:
            out["height"] = (self.pool_height({HEIGHT_NAME: self.heights.batch}, rois, image_sizes) if flip is None
                             else self.heights.pooled(self.pool_height, HEIGHT_NAME, rois, image_sizes, flip))
        for name, what, own, pool in ((FINE_NAME, "stride-8", self.fine, self.pool_fine),
                                      (FINER_NAME, "stride-4", self.finer, self.pool_finer)):
            if own is None:
                continue
            if flip is None:
                out[name] = pool({name: own}, rois, image_sizes)
            else:
                if self.views is None:
                    raise ValueError(f"{what} features in a view need the views' backbone maps")
                out[name] = self.views.pooled(pool, name, rois, image_sizes, flip)
        return out

    def pool_height(self, maps: dict[str, Tensor], rois: list[Tensor], image_sizes: list[tuple[int, int]]) -> Tensor:
        """RoIAlign of the input-resolution height map (B, 1, H, W) on the S x S grid, at scale 1."""
        return roi_align(maps[HEIGHT_NAME], rois, output_size=self.grid, spatial_scale=1.0,
                         sampling_ratio=self.sampling_ratio, aligned=False)

    def pool_fine(self, maps: dict[str, Tensor], rois: list[Tensor], image_sizes: list[tuple[int, int]]) -> Tensor:
        """RoIAlign of the stride-8 map (B, Cf, H/8, W/8) on the 2S x 2S grid, at scale 1/8."""
        return self._pool_map(maps[FINE_NAME], rois, 2, FINE_STRIDE)

    def pool_finer(self, maps: dict[str, Tensor], rois: list[Tensor], image_sizes: list[tuple[int, int]]) -> Tensor:
        """RoIAlign of the stride-4 map (B, Cf4, H/4, W/4) on the 4S x 4S grid, at scale 1/4."""
        return self._pool_map(maps[FINER_NAME], rois, 4, FINER_STRIDE)

    def _pool_map(self, features: Tensor, rois: list[Tensor], factor: int, stride: int) -> Tensor:
        """RoIAlign of a map of ``stride`` px per feature pixel on the grid ``factor`` times the ROI grid."""
        grid = (factor * self.grid[0], factor * self.grid[1])
        return roi_align(features, rois, output_size=grid, spatial_scale=1.0 / stride,
                         sampling_ratio=self.sampling_ratio, aligned=False)

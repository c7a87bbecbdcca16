"""EfficientNet-Lite0 backbone: the packaged ImageNet weights load by name, padding, shapes, errors."""

from __future__ import annotations

import pytest
import torch
from torchvision.ops.misc import FrozenBatchNorm2d

from roigd.errors import UsageError
from roigd.model import efficientnet
from roigd.model.backbone import build_backbone
from roigd.model.config import ModelConfig
from roigd.model.factory import build_model


def _config(**changes) -> ModelConfig:
    return ModelConfig(backbone="efficientnet_lite0", min_size=128, max_size=128, object_head="light",
                       rpn_anchor_sizes=(32, 64), rpn_post_nms_top_n_test=20, **changes)


def test_packaged_imagenet_weights_load_every_tensor() -> None:
    state = torch.load(efficientnet.imagenet_path(), map_location="cpu", weights_only=True)
    parts = build_backbone(_config(weights="imagenet"))
    ours = {**{f"body.{k}": v for k, v in parts.body.state_dict().items()},
            **{f"res5.{k}": v for k, v in parts.res5.state_dict().items()}}
    # every tensor of the network except the ImageNet classifier came from the file
    stem = parts.body[0]
    torch.testing.assert_close(stem._conv_stem.weight, state["_conv_stem.weight"])
    last = parts.res5[-2][-1]  # stage 7's only block = _blocks.15
    torch.testing.assert_close(last._project_conv.weight, state["_blocks.15._project_conv.weight"])
    torch.testing.assert_close(parts.res5[-1]._bn1.running_var, state["_bn1.running_var"])
    loaded = [k for k in state if not k.startswith("_fc.") and not k.endswith("num_batches_tracked")]
    assert len(loaded) == sum(1 for k in ours if not k.endswith("num_batches_tracked"))
    assert isinstance(stem._bn0, FrozenBatchNorm2d) and stem._bn0.eps == efficientnet.BN_EPS
    assert not any(p.requires_grad for p in parts.body[1].parameters())  # stem + stage 1 frozen
    assert all(p.requires_grad for p in parts.body[2].parameters())
    with torch.no_grad():
        assert parts.body.eval()(torch.zeros(1, 3, 160, 224)).shape == (1, efficientnet.C4_CHANNELS, 10, 14)


@pytest.mark.parametrize("size", [(64, 64), (65, 97), (33, 40)])
def test_same_padding_gives_ceil_sizes(size: tuple[int, int]) -> None:
    conv = efficientnet.SameConv2d(3, 4, 5, stride=2)
    out = conv(torch.zeros(1, 3, *size))
    assert out.shape[-2:] == tuple(-(-s // 2) for s in size)
    padded = efficientnet.same_pad(torch.ones(1, 1, 4, 4), 3, 2)
    assert padded.shape[-2:] == (5, 5) and padded[0, 0, 0, 0] == 1 and padded[0, 0, -1, -1] == 0


def test_rgbd_widens_the_stem_and_models_run() -> None:
    config = _config(weights="imagenet", input_mode="rgbd")
    parts = build_backbone(config)
    stem = parts.body[0]._conv_stem
    assert isinstance(stem, efficientnet.SameConv2d) and stem.in_channels == 4
    torch.testing.assert_close(stem.weight[:, 3], stem.weight[:, :3].mean(dim=1))
    # the widened convolution learns its depth filter; the rest of the frozen stem and stage 1 do not
    assert stem.weight.requires_grad
    assert not any(p.requires_grad for n, p in parts.body[0].named_parameters() if not n.startswith("_conv_stem"))
    assert not any(p.requires_grad for p in parts.body[1].parameters())
    model = build_model("roigd", 2, config).eval()
    with torch.no_grad():
        out = model([torch.rand(4, 100, 120)])
    assert out[0]["grasps"].shape[-1] == 5


def test_random_init_uses_group_norm_with_dividing_groups() -> None:
    parts = build_backbone(_config())
    norms = [m for m in parts.body.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert norms and all(m.num_channels % m.num_groups == 0 for m in norms)
    assert {m.num_channels for m in norms} >= {144, 240}  # not multiples of 32


def test_bad_weights_files_are_named(tmp_path) -> None:
    with pytest.raises(UsageError, match="not found"):
        build_backbone(_config(weights=str(tmp_path / "none.pt")))
    wrong = tmp_path / "wrong.pt"
    torch.save({"_conv_stem.weight": torch.zeros(8, 3, 3, 3)}, wrong)
    with pytest.raises(UsageError, match=r"wrong\.pt.*_conv_stem\.weight.*shape"):
        build_backbone(_config(weights=str(wrong)))
    partial = tmp_path / "partial.pt"
    torch.save({"_conv_stem.weight": torch.zeros(32, 3, 3, 3)}, partial)
    with pytest.raises(UsageError, match=r"partial\.pt.*missing weight"):
        build_backbone(_config(weights=str(partial)))

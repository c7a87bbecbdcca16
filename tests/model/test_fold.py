"""Folding frozen batch norm into convolutions: the same outputs, no frozen norm left after a convolution."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torchvision.ops.misc import FrozenBatchNorm2d

from roigd.api import Detector
from roigd.cli.main import main
from roigd.model.config import ModelConfig
from roigd.model.factory import build_model
from roigd.model.fold import fold_frozen_batch_norm


def _with_random_statistics(model: torch.nn.Module) -> torch.nn.Module:
    """Give every frozen norm statistics far from the identity, so that a wrong fold shows."""
    generator = torch.Generator().manual_seed(1)
    for module in model.modules():
        if isinstance(module, FrozenBatchNorm2d):
            n = module.weight.shape[0]
            module.weight.copy_(0.5 + torch.rand(n, generator=generator))
            module.bias.copy_(0.1 * torch.randn(n, generator=generator))
            module.running_mean.copy_(0.1 * torch.randn(n, generator=generator))
            module.running_var.copy_(0.5 + torch.rand(n, generator=generator))
    return model


def _frozen_norms(model: torch.nn.Module) -> int:
    return sum(isinstance(m, FrozenBatchNorm2d) for m in model.modules())


@pytest.mark.parametrize("backbone", ["efficientnet_lite0", "resnet18"])
def test_folded_networks_give_the_same_detections_and_grasps(backbone) -> None:
    config = ModelConfig(backbone=backbone, weights=None, norm_layer="frozen_bn", min_size=128, max_size=160,
                         object_head="light", light_channels=32, light_representation=64,
                         rpn_pre_nms_top_n_test=100, rpn_post_nms_top_n_test=20, detections_per_img=5,
                         box_score_thresh=0.0)
    torch.manual_seed(0)
    image = torch.rand(3, 120, 160)
    for kind in ("roigd", "fcgn"):
        torch.manual_seed(0)
        model = _with_random_statistics(build_model(kind, 3, config, load_weights=False).eval())
        with torch.inference_mode():
            before = model([image])[0]
        norms = _frozen_norms(model)
        assert fold_frozen_batch_norm(model) == norms > 0  # every frozen norm here follows a convolution
        assert _frozen_norms(model) == 0
        with torch.inference_mode():
            after = model([image])[0]
        assert before.keys() == after.keys()
        for key, value in before.items():
            assert value.shape == after[key].shape, key
            if value.is_floating_point():
                torch.testing.assert_close(after[key], value, rtol=1e-4, atol=1e-3, msg=f"{kind} {key}")
            else:
                assert torch.equal(after[key], value), key


def test_folding_a_network_in_training_mode_is_refused() -> None:
    config = ModelConfig(backbone="resnet18", weights=None, norm_layer="frozen_bn", object_head="light")
    model = build_model("roigd", 2, config, load_weights=False)
    with pytest.raises(ValueError, match="model.eval"):
        fold_frozen_batch_norm(model)


def test_the_default_model_folded_finds_the_same_on_a_real_picture(shared_data) -> None:
    picture = shared_data / "vmrd-images" / "01121.jpg"
    plain, folded = Detector.load()(picture), Detector.load(fold_batch_norm=True)(picture)
    assert len(plain.objects) == len(folded.objects) > 0
    for a, b in zip(plain.objects, folded.objects):
        assert a.name == b.name
        np.testing.assert_allclose(b.box, a.box, atol=1e-2)
        np.testing.assert_allclose(b.score, a.score, atol=1e-4)
        np.testing.assert_allclose(b.grasps, a.grasps, atol=1e-2)


def test_bench_folds_all_four_networks_when_asked(capsys) -> None:
    assert main(["bench", "--size", "96x64", "--preset", "synth", "--norm", "frozen_bn", "--min-size", "64",
                 "--max-size", "96", "--runs", "1", "--objects", "2", "--threads", "1", "--fold-bn", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["fold_batch_norm"] is True and data["norm_layer"] == "frozen_bn"
    assert all(data[kind] > 0 for kind in ("roigd", "faster-rcnn", "fcgn", "cascade"))
    assert main(["bench", "--size", "96x64", "--preset", "synth", "--runs", "1", "--fold-bn"]) == 2
    assert "--norm frozen_bn" in capsys.readouterr().err


def test_bench_settings_refuse_to_fold_networks_without_frozen_batch_norm() -> None:
    from roigd.errors import UsageError
    from roigd.model.bench import BenchSettings
    with pytest.raises(UsageError, match="--norm frozen_bn"):
        BenchSettings(norm_layer="gn", fold_batch_norm=True)
    assert BenchSettings(norm_layer="frozen_bn", fold_batch_norm=True).fold_batch_norm

"""The four networks: losses and output schema, empty cases, kept-ROI grasp head, input modes."""

from __future__ import annotations

import math

import pytest
import torch
from torchvision.models.resnet import BasicBlock, Bottleneck
from torchvision.ops.misc import FrozenBatchNorm2d

from roigd.errors import UsageError
from roigd.model.backbone import norm_layer_factory
from roigd.model.config import ModelConfig
from roigd.model.factory import MODEL_KINDS, build_model
from roigd.model.grasp_head import GraspHead

EXPECTED_LOSSES = {
    "roigd": {"loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg",
              "loss_grasp_cls", "loss_grasp_reg"},
    "faster-rcnn": {"loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg"},
    "fcgn": {"loss_grasp_cls", "loss_grasp_reg"},
    "cascade": {"det_loss_objectness", "det_loss_rpn_box_reg", "det_loss_classifier", "det_loss_box_reg",
                "fcgn_loss_grasp_cls", "fcgn_loss_grasp_reg"},
}


def _eval(model, images):
    model.eval()
    with torch.no_grad():
        return model(images)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_train_losses_and_eval_schema(kind: str, scenes, make_config) -> None:
    images, targets = scenes
    config = make_config(box_score_thresh=0.0, grasp_top_k=3, fcgn_top_k=7, cascade_grasp_thresh=0.0)
    model = build_model(kind, 2, config)
    assert model.kind == kind and model.num_classes == 2 and model.config == config
    model.train()
    losses = model(images, targets)
    assert set(losses) == EXPECTED_LOSSES[kind]
    assert all(v.ndim == 0 and math.isfinite(v.item()) for v in losses.values())
    sum(losses.values()).backward()
    small = [images[0], images[1][:, :100, :90]]
    out = _eval(model, small)
    assert len(out) == 2
    for det, img in zip(out, small):
        n = det["boxes"].shape[0]
        assert set(det) == {"boxes", "labels", "scores", "grasps", "grasp_scores"}
        assert det["labels"].shape == det["scores"].shape == (n,) and det["labels"].dtype == torch.int64
        k = det["grasps"].shape[1]
        assert det["grasps"].shape == (n, k, 5) and det["grasp_scores"].shape == (n, k)
        assert torch.all(det["grasp_scores"][:, :-1] >= det["grasp_scores"][:, 1:]) or kind == "cascade"
        if kind == "roigd":
            assert n > 0 and k == 3
        if kind == "faster-rcnn":
            assert k == 0
        if kind == "fcgn":
            h, w = img.shape[-2:]
            assert n == 1 and k == 7 and det["labels"].tolist() == [0]
            assert det["boxes"].tolist() == [[0.0, 0.0, w - 1.0, h - 1.0]]
        if kind in ("roigd", "faster-rcnn", "cascade") and n:
            h, w = img.shape[-2:]
            assert det["boxes"][:, 2].max() <= w and det["boxes"][:, 3].max() <= h  # original pixels
            assert det["labels"].min() >= 1


def test_image_without_objects_and_object_without_grasps_give_zero_grasp_loss(make_config, make_scene) -> None:
    empty, empty_target = make_scene([], [])
    bare, bare_target = make_scene([(20, 20, 90, 60)], [1], grasps_per_object=0)
    for kind in ("roigd", "fcgn"):
        model = build_model(kind, 2, make_config()).train()
        for image, target in ((empty, empty_target), (bare, bare_target)):
            losses = model([image], [target])
            assert losses["loss_grasp_cls"].item() == 0.0 and losses["loss_grasp_reg"].item() == 0.0
            assert all(math.isfinite(v.item()) for v in losses.values())
            sum(losses.values()).backward()
            grads = [p.grad for p in model.grasp_head.parameters()]
            assert all(g is not None and torch.isfinite(g).all() for g in grads)
            model.zero_grad()


def test_grasp_head_runs_only_on_kept_rois(make_config, scenes) -> None:
    images, _ = scenes
    model = build_model("roigd", 2, make_config(box_score_thresh=0.0, detections_per_img=4)).eval()
    seen = []
    handle = model.grasp_head.register_forward_pre_hook(lambda _m, inputs: seen.append(inputs[0].shape[0]))
    out = _eval(model, images)
    handle.remove()
    kept = sum(d["boxes"].shape[0] for d in out)
    assert seen == [kept] and kept == 8  # 4 per image, far fewer than the 30 proposals per image


def test_kept_roi_grasps_equal_those_of_a_run_on_all_rois(make_config, scenes) -> None:
    images, _ = scenes
    model = build_model("roigd", 2, make_config(box_score_thresh=0.0, detections_per_img=5)).eval()
    captured = {}
    pool = model.roi_heads.box_roi_pool
    handle = pool.register_forward_hook(lambda _m, inputs, output: captured.update(pooled=output, rois=inputs[1]))
    out = _eval(model, images[:1])
    handle.remove()
    with torch.no_grad():
        logits, deltas = model.grasp_head(captured["pooled"])
    anchors = model.coder.anchors(captured["rois"][0], model.grid)
    scores = torch.softmax(logits, -1)[..., 1]
    best = scores.argmax(dim=1)
    all_grasps = model.coder.decode(deltas[torch.arange(len(best)), best], anchors[torch.arange(len(best)), best])
    # every kept grasp is the best grasp of some ROI in the all-ROI run (128 px input: no resize)
    for g in out[0]["grasps"][:, 0]:
        assert torch.isclose(all_grasps, g, atol=1e-4).all(dim=1).any()


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_channels_last_weights_give_the_default_layouts_results(kind: str, make_config, scenes) -> None:
    images, targets = scenes
    config = make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.0)
    fast = build_model(kind, 2, config)
    convs = [m.weight for m in fast.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(w.is_contiguous(memory_format=torch.channels_last) for w in convs)
    plain = build_model(kind, 2, config).to(memory_format=torch.contiguous_format)
    plain.load_state_dict(fast.state_dict())
    assert not all(w.is_contiguous(memory_format=torch.channels_last)
                   for w in (m.weight for m in plain.modules() if isinstance(m, torch.nn.Conv2d)))
    for a, b in zip(_eval(fast, images), _eval(plain, images)):
        assert a["boxes"].shape == b["boxes"].shape and a["grasps"].shape == b["grasps"].shape
        for key in ("boxes", "scores", "grasps", "grasp_scores"):
            assert torch.allclose(a[key], b[key], atol=1e-3), key
    losses = [_losses(model, images, targets) for model in (fast, plain)]
    assert losses[0].keys() == losses[1].keys()
    assert all(math.isclose(losses[0][k], losses[1][k], rel_tol=1e-4, abs_tol=1e-5) for k in losses[0])


def _losses(model, images, targets) -> dict[str, float]:
    model.train()
    torch.manual_seed(0)
    return {k: float(v.detach()) for k, v in model(images, targets).items()}


@pytest.mark.parametrize("kind", ["roigd", "cascade"])
def test_no_detection_gives_empty_grasps(kind: str, make_config, scenes) -> None:
    images, _ = scenes
    model = build_model(kind, 2, make_config(box_score_thresh=1.0, grasp_top_k=3, cascade_grasp_thresh=0.0))
    for det in _eval(model, images):
        assert det["boxes"].shape == (0, 4) and det["grasps"].shape[0] == 0 and det["grasps"].shape[2] == 5
        assert det["grasp_scores"].shape == det["grasps"].shape[:2]


def test_eval_outputs_are_in_original_pixels(make_config, make_scene) -> None:
    image, _ = make_scene([(10, 20, 70, 50)], [1])
    big = torch.nn.functional.interpolate(image[None], scale_factor=2.0, mode="nearest")[0]
    model = build_model("roigd", 2, make_config(box_score_thresh=0.0)).eval()
    small_out, big_out = _eval(model, [image]), _eval(model, [big])
    # the 256 px image is resized to 128 px: same network input, outputs twice as large
    torch.testing.assert_close(big_out[0]["boxes"], 2 * small_out[0]["boxes"], atol=0.5, rtol=0.02)
    g_small, g_big = small_out[0]["grasps"], big_out[0]["grasps"]
    torch.testing.assert_close(g_big[..., 2:4], 2 * g_small[..., 2:4], atol=0.5, rtol=0.02)
    torch.testing.assert_close(g_big[..., :2], 2 * g_small[..., :2] + 0.5, atol=0.5, rtol=0.02)


@pytest.mark.parametrize("mode", ["rgd", "rgbd"])
def test_depth_input_modes(mode: str, make_config, scenes) -> None:
    images, targets = scenes
    depth_images = [torch.cat([img, torch.rand(1, *img.shape[1:]) + 0.5]) for img in images]
    depth_images[0][3, :10] = 0.0  # missing depth
    model = build_model("roigd", 2, make_config(input_mode=mode)).train()
    first = model.backbone[0][0]
    assert first.in_channels == (4 if mode == "rgbd" else 3)
    losses = model(depth_images, targets)
    assert all(math.isfinite(v.item()) for v in losses.values())
    with pytest.raises(UsageError, match="needs 4 channels"):
        model(images, targets)


def test_bad_targets_raise_usage_error(make_config, scenes) -> None:
    images, targets = scenes
    model = build_model("roigd", 2, make_config()).train()
    with pytest.raises(UsageError, match="labels must lie in 1..2"):
        model(images, [{**targets[0], "labels": torch.tensor([0, 1])}, targets[1]])
    with pytest.raises(UsageError, match="grasp_owner"):
        model(images, [{**targets[0], "grasp_owner": targets[0]["grasp_owner"] + 5}, targets[1]])
    with pytest.raises(UsageError, match="needs targets"):
        model(images)
    with pytest.raises(UsageError, match="unknown model"):
        build_model("yolo", 2, make_config())


def test_config_round_trip_and_validation() -> None:
    config = ModelConfig(backbone="resnet34", rpn_anchor_sizes=(32, 64), grasp_positive_angle=20.0)
    again = ModelConfig.from_dict(config.to_dict())
    assert again == config
    assert config.positive_angle == 20.0 and ModelConfig(grasp_angles=6).positive_angle == 15.0
    assert config.resolved_norm_layer == "gn" and ModelConfig(weights="x.pt").resolved_norm_layer == "frozen_bn"
    assert config.replace(object_head="light").object_head == "light"
    with pytest.raises(UsageError, match="backbone"):
        ModelConfig(backbone="vgg16")
    with pytest.raises(UsageError, match="unknown field"):
        ModelConfig.from_dict({"colour": 1})
    for bad in ({"rpn_anchor_sizes": (32, 0)}, {"rpn_anchor_sizes": (-16,)}, {"rpn_aspect_ratios": (0.5, 0.0)}):
        with pytest.raises(UsageError, match="must be > 0"):
            ModelConfig(**bad)


def test_weights_file_is_loaded(tmp_path, make_config) -> None:
    import torchvision

    resnet = torchvision.models.resnet18(weights=None)
    torch.nn.init.constant_(resnet.layer3[0].conv1.weight, 0.25)
    path = tmp_path / "r18.pt"
    torch.save(resnet.state_dict(), path)
    model = build_model("roigd", 2, make_config(weights=str(path), input_mode="rgbd"))
    body = model.backbone
    assert torch.all(body[3][0].conv1.weight == 0.25)
    conv1 = body[0][0]
    torch.testing.assert_close(conv1.weight[:, :3], resnet.conv1.weight)
    torch.testing.assert_close(conv1.weight[:, 3], resnet.conv1.weight.mean(dim=1))
    assert not any(p.requires_grad for p in body[1].parameters())  # layer1 frozen with weights
    assert conv1.weight.requires_grad and not body[0][1].weight.requires_grad  # the new depth filter learns
    missing = make_config(weights=str(tmp_path / "missing.pt"))
    with pytest.raises(UsageError, match="not found"):
        build_model("roigd", 2, missing)
    # for checkpoints: same architecture (frozen batch norm), no file read
    shell = build_model("roigd", 2, missing, load_weights=False)
    assert isinstance(shell.backbone[0][1], FrozenBatchNorm2d)
    assert set(shell.state_dict()) == set(build_model("roigd", 2, make_config(weights=str(path))).state_dict())


def test_fcgn_all_grasps_threshold_and_order(make_config, scenes) -> None:
    images, _ = scenes
    model = build_model("fcgn", 2, make_config(fcgn_top_k=4)).eval()
    with torch.no_grad():
        every = model.all_grasps(images, score_thresh=0.0)
        top = model.all_grasps(images)
    for found, best, img in zip(every, top, images):
        h, w = img.shape[-2:]
        assert found.grasps.shape[0] == (h // 16) * (w // 16) * 4  # every anchor of the 8 x 8 C4 grid
        assert torch.all(found.scores[:-1] >= found.scores[1:])
        torch.testing.assert_close(best.grasps, found.grasps[:4])
        # the cut from this image alone: a batch of two need not give bit-equal scores (threads, padding)
        with torch.no_grad():
            cut = float(model.all_grasps([img], score_thresh=0.0)[0].scores[10])
            above = model.all_grasps([img], score_thresh=cut)[0]
        assert torch.all(above.scores > cut) and above.scores.shape[0] <= 10


@pytest.mark.parametrize("block, in_channels", [(BasicBlock, 256), (Bottleneck, 1024)])
def test_grasp_head_shapes_and_narrow_width(block, in_channels: int) -> None:
    head = GraspHead(in_channels, 64, block, num_blocks=3, num_angles=6, norm_layer=norm_layer_factory("gn"))
    logits, deltas = head(torch.randn(3, in_channels, 7, 5))
    assert logits.shape == (3, 7 * 5 * 6, 2) and deltas.shape == (3, 7 * 5 * 6, 5)
    assert isinstance(head.reduce, torch.nn.Sequential)
    assert isinstance(GraspHead(256, 256, BasicBlock, 3, 4, norm_layer_factory("gn")).reduce, torch.nn.Identity)


def test_narrow_grasp_head_in_models(make_config, scenes) -> None:
    images, targets = scenes
    config = make_config(grasp_head_channels=64)
    for kind in ("roigd", "fcgn"):
        model = build_model(kind, 2, config).train()
        assert model.grasp_head.regressor.in_channels == 64
        losses = model(images, targets)
        assert all(math.isfinite(v.item()) for v in losses.values())


def _losses_before_and_after(kind: str, config: ModelConfig, scenes, **changes) -> tuple[dict, dict]:
    """The training losses of one model on ``scenes`` with ``config`` and with ``changes`` to it, same seed."""
    images, targets = scenes
    model = build_model(kind, 2, config)
    model.train()
    torch.manual_seed(0)
    before = model(images, targets)
    model.config = model.config.replace(**changes)
    torch.manual_seed(0)
    return before, model(images, targets)


@pytest.mark.parametrize("kind", ["roigd", "fcgn"])
def test_ignore_zone_changes_only_the_mined_negatives(kind: str, make_config, scenes) -> None:
    paper, zoned = _losses_before_and_after(kind, make_config(), scenes, grasp_ignore_near=True)
    assert torch.equal(paper["loss_grasp_reg"], zoned["loss_grasp_reg"])
    assert not torch.equal(paper["loss_grasp_cls"], zoned["loss_grasp_cls"])


@pytest.mark.parametrize("kind", ["roigd", "fcgn"])
def test_positive_zone_reaches_the_grasp_losses(kind: str, make_config, scenes) -> None:
    paper, zoned = _losses_before_and_after(kind, make_config(), scenes, grasp_positive_iou=0.3)
    assert all(math.isfinite(v.item()) for v in zoned.values())
    assert not torch.equal(paper["loss_grasp_reg"], zoned["loss_grasp_reg"])
    for name in set(paper) - {"loss_grasp_cls", "loss_grasp_reg"}:  # the detector's losses do not move
        assert torch.equal(paper[name], zoned[name])


@pytest.mark.parametrize("kind", ["roigd", "fcgn"])
def test_rank_weight_adds_only_the_ranking_loss(kind: str, make_config, scenes) -> None:
    paper, ranked = _losses_before_and_after(kind, make_config(), scenes, grasp_rank_weight=0.5)
    assert set(ranked) - set(paper) == {"loss_grasp_rank"}
    assert ranked["loss_grasp_rank"].item() > 0.0 and math.isfinite(ranked["loss_grasp_rank"].item())
    for name in paper:  # the other losses do not move
        assert torch.equal(paper[name], ranked[name])
    with pytest.raises(UsageError, match="grasp_rank_weight"):
        make_config(grasp_rank_weight=-1.0)


def test_positive_iou_must_be_an_iou() -> None:
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(UsageError, match="grasp_positive_iou"):
            ModelConfig(grasp_positive_iou=bad)
    assert ModelConfig(grasp_positive_iou=1.0).grasp_positive_iou == 1.0

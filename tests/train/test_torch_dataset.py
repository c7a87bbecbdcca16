"""The torch Dataset's items follow the model's convention."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roigd.data.torch_dataset import GraspTorchDataset, ItemKey, LabelMap, collate, compose_input, make_target
from roigd.data.transforms import AugmentConfig
from roigd.errors import DataError


def test_label_map_is_sorted_and_round_trips(tiny_train):
    labels = LabelMap.from_dataset(tiny_train)
    assert labels.names == ("blue", "red")
    assert labels.label("blue") == 1 and labels.name(2) == "red" and labels.num_classes == 2
    assert LabelMap.from_dict(labels.to_dict()) == labels
    agnostic = LabelMap.from_dataset(tiny_train, agnostic=True)
    assert agnostic.names == ("object",) and agnostic.label("red") == 1


@pytest.mark.parametrize("mode,channels", [("rgb", 3), ("rgd", 4), ("rgbd", 4)])
def test_items_have_the_model_schema(tiny_train, mode, channels):
    ds = GraspTorchDataset(tiny_train, LabelMap.from_dataset(tiny_train), mode, AugmentConfig())
    for key in (0, ItemKey(1, seed=(0, 1, 2)), ItemKey(4, seed=(3,))):
        image, target = ds[key]
        assert image.dtype == torch.float32 and image.shape[0] == channels
        assert 0.0 <= float(image[:3].min()) and float(image[:3].max()) <= 1.0
        assert set(target) == {"boxes", "labels", "grasps", "grasp_owner"}
        n = target["boxes"].shape[0]
        assert target["boxes"].dtype == torch.float32 and target["boxes"].shape == (n, 4)
        assert target["labels"].dtype == torch.int64 and target["labels"].shape == (n,)
        assert target["grasps"].dtype == torch.float32 and target["grasps"].shape[1] == 5
        assert target["grasp_owner"].dtype == torch.int64
        assert target["grasps"].shape[0] == target["grasp_owner"].shape[0]
        if n:
            assert int(target["labels"].min()) >= 1 and int(target["grasp_owner"].max()) < n
    if channels == 4:
        assert float(image[3].max()) == pytest.approx(0.8, abs=2e-3)


def test_image_without_objects_gives_empty_targets(tiny_train):
    ds = GraspTorchDataset(tiny_train, LabelMap.from_dataset(tiny_train))
    image, target = ds[tiny_train.position("0004")]
    assert target["boxes"].shape == (0, 4) and target["grasps"].shape == (0, 5)
    images, targets = collate([ds[0], ds[tiny_train.position("0004")]])
    assert isinstance(images, list) and len(images) == 2 and len(targets) == 2


def test_same_key_same_item_and_augmentation_moves_grasps(tiny_train):
    ds = GraspTorchDataset(tiny_train, LabelMap.from_dataset(tiny_train), augment_config=AugmentConfig())
    a, ta = ds[ItemKey(0, seed=(5, 0, 0))]
    b, tb = ds[ItemKey(0, seed=(5, 0, 0))]
    assert torch.equal(a, b) and torch.equal(ta["grasps"], tb["grasps"])
    changed = [not torch.equal(ds[ItemKey(0, seed=(s,))][1]["grasps"], ds[0][1]["grasps"]) for s in range(8)]
    assert any(changed)


def test_unknown_class_is_a_data_error(tiny_train):
    ds = GraspTorchDataset(tiny_train, LabelMap(names=("blue",)))
    with pytest.raises(DataError, match="not in the label map"):
        for i in range(len(ds)):
            ds[i]


def test_tiny_objects_are_left_out_with_their_grasps():
    target = make_target(np.array([[0, 0, 0.5, 9], [5, 5, 20, 20]]), np.array([1, 2]),
                         np.array([[0.2, 4, 3, 2, 0], [10, 10, 5, 3, 0], [12, 12, 5, 3, 0]]), np.array([0, 1, 1]))
    assert target["boxes"].shape == (1, 4) and target["labels"].tolist() == [2]
    assert target["grasp_owner"].tolist() == [0, 0] and target["grasps"].shape == (2, 5)


def test_depth_missing_becomes_zero():
    image = np.zeros((2, 3, 3), dtype=np.uint8)
    depth = np.array([[np.nan, 1.0, -1.0], [0.5, np.inf, 2.0]], dtype=np.float32)
    out = compose_input(image, depth, "rgbd")
    assert out.shape == (4, 2, 3)
    assert out[3].tolist() == [[0.0, 1.0, 0.0], [0.5, 0.0, 2.0]]
    with pytest.raises(ValueError):
        compose_input(image, None, "rgd")
    # an RGB network with the reach check keeps the depth channel, and needs it
    kept = compose_input(image, depth, "rgb", keep_depth=True)
    assert kept.shape == (4, 2, 3) and kept[3].tolist() == out[3].tolist()
    assert compose_input(image, depth, "rgb").shape == (3, 2, 3)
    with pytest.raises(ValueError, match="reach check"):
        compose_input(image, None, "rgb", keep_depth=True)


def test_a_read_only_image_is_read_without_a_warning_and_left_as_it_is():
    """Arrays from ``np.asarray(PIL image)`` are read-only; torch warns on wrapping those, so the input is copied."""
    import warnings

    image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    image.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = compose_input(image, None, "rgb")
    torch.testing.assert_close(out, torch.from_numpy(image.copy()).permute(2, 0, 1).float() / 255.0)
    out[0, 0, 0] = 9.0
    assert image[0, 0, 0] == 0

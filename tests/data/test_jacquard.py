"""Jacquard reader on the 48 real samples, plus each bad input on its own."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from roigd.data.jacquard import JacquardDataset
from roigd.errors import DataError, UsageError
from roigd.geometry import angle_difference, finger_points

OBJECT = "1a9fa4c269cfcc1b738e43095496b061"
VIEW = f"0_{OBJECT}"


@pytest.fixture(scope="module")
def jacquard(shared_data: Path) -> JacquardDataset:
    return JacquardDataset(shared_data / "jacquard-samples", depth=None)


def _mask_of(ds: JacquardDataset, image_id: str) -> np.ndarray:
    return np.asarray(Image.open(ds.file_path(image_id, "_mask.png"))) > 0


def test_ids_and_objects(jacquard: JacquardDataset) -> None:
    assert len(jacquard) == 48
    assert VIEW in jacquard.ids
    assert len({jacquard.object_of(i) for i in jacquard.ids}) == 10
    assert all(i.split("_", 1)[1] == jacquard.object_of(i) for i in jacquard.ids)


def test_every_grasp_line_is_read_right(jacquard: JacquardDataset) -> None:
    total = 0
    for image_id in jacquard.ids:
        rows = [line.split(";") for line in jacquard.file_path(image_id, "_grasps.txt").read_text().splitlines()
                if line.strip()]
        expected = np.array(rows, dtype=np.float64)
        ann = jacquard.load_annotation(image_id)
        assert ann.grasps.shape == (len(rows), 5)
        np.testing.assert_array_equal(ann.grasps[:, 0], expected[:, 0])
        np.testing.assert_array_equal(ann.grasps[:, 1], expected[:, 1])
        np.testing.assert_array_equal(ann.grasps[:, 2], expected[:, 3])
        np.testing.assert_array_equal(ann.grasps[:, 3], expected[:, 4])
        assert np.all(angle_difference(ann.grasps[:, 4], -expected[:, 2]) < 1e-9)
        assert np.all((ann.grasps[:, 4] >= -90) & (ann.grasps[:, 4] < 90))
        np.testing.assert_array_equal(ann.grasp_owner, 0)
        assert ann.size == (1024, 1024) and ann.class_names == ["object"]
        total += len(rows)
    assert total == 4832


def test_box_is_the_mask_extent(jacquard: JacquardDataset) -> None:
    for image_id in jacquard.ids[::6]:
        mask = _mask_of(jacquard, image_id)
        ys, xs = np.nonzero(mask)
        box = jacquard.load_annotation(image_id).objects[0].box
        assert box.tolist() == [xs.min(), ys.min(), xs.max(), ys.max()]


def test_grasps_sit_on_their_object_with_fingers_off_it(jacquard: JacquardDataset) -> None:
    def on_mask(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
        cols = np.clip(np.round(points[..., 0]).astype(int), 0, mask.shape[1] - 1)
        rows = np.clip(np.round(points[..., 1]).astype(int), 0, mask.shape[0] - 1)
        return mask[rows, cols]

    count = centre_on = fingers_off = fingers_off_other_sign = 0
    for image_id in jacquard.ids:
        mask = _mask_of(jacquard, image_id)
        grasps = jacquard.load_annotation(image_id).grasps
        flipped = grasps.copy()
        flipped[:, 4] = -flipped[:, 4]
        count += grasps.shape[0]
        centre_on += on_mask(mask, grasps[:, :2]).sum()
        fingers_off += (~on_mask(mask, finger_points(grasps))).all(axis=1).sum()
        fingers_off_other_sign += (~on_mask(mask, finger_points(flipped))).all(axis=1).sum()
    assert centre_on / count > 0.8  # measured 0.87
    assert fingers_off / count > 0.7  # measured 0.80
    assert fingers_off_other_sign / count < 0.6  # measured 0.50: the sign flip matters


def test_samples_pixels_mask_and_both_depths(shared_data: Path) -> None:
    root = shared_data / "jacquard-samples"
    perfect = JacquardDataset(root)
    sample = perfect.load_sample(VIEW)
    assert sample.image.shape == (1024, 1024, 3) and sample.image.dtype == np.uint8
    assert sample.depth.shape == (1024, 1024) and sample.depth.dtype == np.float32
    assert np.isfinite(sample.depth).all()
    assert sample.mask.dtype == np.int32 and set(np.unique(sample.mask)) == {0, 1}
    np.testing.assert_array_equal(sample.mask == 1, _mask_of(perfect, VIEW))
    stereo = JacquardDataset(root, depth="stereo").load_sample(VIEW).depth
    raw = np.asarray(Image.open(perfect.file_path(VIEW, "_stereo_depth.tiff")))
    np.testing.assert_array_equal(np.isnan(stereo), raw == -1)
    assert np.isnan(stereo).any()
    assert JacquardDataset(root, depth=None).load_sample(VIEW).depth is None
    with pytest.raises(UsageError, match="depth must be one of"):
        JacquardDataset(root, depth="kinect")


def test_object_wise_folds(jacquard: JacquardDataset) -> None:
    tests = [jacquard.split_ids(f"ow-{k}-test") for k in range(5)]
    assert sorted(sum(tests, [])) == jacquard.ids
    for k in range(5):
        train = jacquard.split_ids(f"ow-{k}-train")
        assert {jacquard.object_of(i) for i in tests[k]}.isdisjoint(jacquard.object_of(i) for i in train)
        assert len({jacquard.object_of(i) for i in tests[k]}) == 2
    assert sorted(sum((jacquard.split_ids(f"iw-{k}-test") for k in range(5)), [])) == jacquard.ids
    with pytest.raises(DataError, match="unknown split 'test'"):
        jacquard.split_ids("test")


def _one_view(tmp_path: Path, shared_data: Path) -> Path:
    folder = tmp_path / "jacquard" / OBJECT
    shutil.copytree(shared_data / "jacquard-samples" / OBJECT, folder,
                    ignore=lambda _d, names: [n for n in names if not n.startswith("0_")])
    return tmp_path / "jacquard"


@pytest.mark.parametrize(("text", "line", "message"), [
    ("470.1;253.8;68.2;25.5;25.6\n470.1;253.8;68.2;25.5\n", 2, "expected 5 values, found 4"),
    ("470.1;253.8;68.2;25.5;25.6\n\n470.1;253.8;abc;25.5;25.6\n", 3, "'abc' is not a number"),
    ("470.1;253.8;68.2;0.3;25.6\n", 1, "degenerate grasp rectangle"),
    ("470.1;253.8;68.2;25.5;25.6\n470.1;nan;68.2;25.5;25.6\n", 2, "non-finite"),
])
def test_bad_grasp_line(tmp_path: Path, shared_data: Path, text: str, line: int, message: str) -> None:
    root = _one_view(tmp_path, shared_data)
    (root / OBJECT / f"{VIEW}_grasps.txt").write_text(text)
    with pytest.raises(DataError, match=message) as info:
        JacquardDataset(root).load_annotation(VIEW)
    assert info.value.line == line and info.value.path.endswith("_grasps.txt")


def test_empty_mask(tmp_path: Path, shared_data: Path) -> None:
    root = _one_view(tmp_path, shared_data)
    Image.fromarray(np.zeros((1024, 1024), dtype=np.uint8)).save(root / OBJECT / f"{VIEW}_mask.png")
    with pytest.raises(DataError, match="mask is empty"):
        JacquardDataset(root).load_annotation(VIEW)


def test_depth_and_mask_size_mismatch(tmp_path: Path, shared_data: Path) -> None:
    root = _one_view(tmp_path, shared_data)
    Image.fromarray(np.ones((1024, 1000), dtype=np.float32)).save(root / OBJECT / f"{VIEW}_perfect_depth.tiff")
    with pytest.raises(DataError, match="depth 1024x1000 does not match image 1024x1024"):
        JacquardDataset(root).load_sample(VIEW)
    Image.fromarray(np.full((1000, 1024), 255, dtype=np.uint8)).save(root / OBJECT / f"{VIEW}_mask.png")
    with pytest.raises(DataError, match="mask 1000x1024 does not match image 1024x1024"):
        JacquardDataset(root).load_annotation(VIEW)


def test_missing_and_truncated_files(tmp_path: Path, shared_data: Path) -> None:
    root = _one_view(tmp_path, shared_data)
    (root / OBJECT / f"{VIEW}_stereo_depth.tiff").unlink()
    with pytest.raises(DataError, match="no such file") as info:
        JacquardDataset(root, depth="stereo").load_sample(VIEW)
    assert info.value.path.endswith("_stereo_depth.tiff")
    rgb = root / OBJECT / f"{VIEW}_RGB.png"
    rgb.write_bytes(rgb.read_bytes()[:100_000])
    with pytest.raises(DataError, match="cannot read image"):
        JacquardDataset(root).load_sample(VIEW)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no Jacquard images"):
        JacquardDataset(tmp_path / "empty")

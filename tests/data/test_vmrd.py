"""VMRD layout: writer/reader round trip, a real VMRD JPEG with hand-written labels, bad files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from roigd.data.vmrd import VMRDDataset, write_image_sets, write_sample
from roigd.errors import DataError
from roigd.geometry import angle_difference
from roigd.records import Annotation, GraspObject, Sample


def _synthetic_sample(image_id: str = "scene_0001", height: int = 60, width: int = 80) -> Sample:
    rng = np.random.default_rng(3)
    ys, xs = np.mgrid[0:height, 0:width]
    image = np.stack([xs * 3 % 256, ys * 4 % 256, (xs + ys) % 256], axis=2).astype(np.uint8)
    objects = (
        GraspObject(index=1, name="box", box=np.array([5.0, 6.0, 40.0, 30.0]), parents=(), children=(2,)),
        GraspObject(index=2, name="mug", box=np.array([20.5, 10.0, 70.0, 55.25]), parents=(1,), children=(3,)),
        GraspObject(index=3, name="pen", box=np.array([30.0, 20.0, 50.0, 28.0]), parents=(2, 1), children=()),
    )
    grasps = np.array([
        [20.0, 18.0, 14.0, 6.0, 0.0],
        [25.3, 17.1, 9.7, 4.2, -33.7],
        [45.0, 32.0, 20.0, 8.0, 61.25],
        [40.0, 24.0, 6.5, 3.0, -89.0],
    ])
    owner = np.array([0, 0, 1, 2])
    depth = rng.uniform(0.4, 1.2, size=(height, width)).astype(np.float32)
    depth[0, :5] = np.nan
    mask = np.zeros((height, width), dtype=np.int32)
    mask[6:31, 5:41] = 1
    mask[10:56, 21:71] = 2
    mask[20:29, 30:51] = 3
    ann = Annotation(image_id=image_id, size=(height, width), objects=objects, grasps=grasps, grasp_owner=owner)
    return Sample(annotation=ann, image=image, depth=depth, mask=mask)


def test_round_trip_gives_back_the_same_values(tmp_path: Path) -> None:
    sample = _synthetic_sample()
    write_sample(tmp_path, sample)
    write_image_sets(tmp_path, {"trainval": [sample.image_id], "test": []})
    for name in ("JPEGImages/scene_0001.jpg", "Annotations/scene_0001.xml", "Grasps/scene_0001.txt",
                 "Depth/scene_0001.png", "Masks/scene_0001.png", "ImageSets/Main/trainval.txt"):
        assert (tmp_path / name).is_file(), name
    ds = VMRDDataset(tmp_path)
    assert ds.ids == ["scene_0001"]
    back = ds[0]
    assert back.annotation.size == (60, 80)
    assert [o.name for o in back.objects] == ["box", "mug", "pen"]
    assert [o.index for o in back.objects] == [1, 2, 3]
    assert [o.parents for o in back.objects] == [(), (1,), (2, 1)]
    assert [o.children for o in back.objects] == [(2,), (3,), ()]
    np.testing.assert_allclose(back.annotation.boxes, sample.annotation.boxes, atol=1e-9)
    np.testing.assert_array_equal(back.grasp_owner, sample.grasp_owner)
    np.testing.assert_allclose(back.grasps[:, :4], sample.grasps[:, :4], atol=2e-4)
    assert np.all(angle_difference(back.grasps[:, 4], sample.grasps[:, 4]) < 5e-3)
    assert back.depth.dtype == np.float32 and back.depth.shape == (60, 80)
    assert np.array_equal(np.isnan(back.depth), np.isnan(sample.depth))
    np.testing.assert_allclose(back.depth, sample.depth, atol=0.5e-3 + 1e-6, equal_nan=True)
    np.testing.assert_array_equal(back.mask, sample.mask)
    assert back.image.shape == (60, 80, 3) and back.image.dtype == np.uint8
    assert np.abs(back.image.astype(int) - sample.image.astype(int)).mean() < 3  # JPEG quality 95


def test_many_objects_mask_is_written_as_uint16(tmp_path: Path) -> None:
    sample = _synthetic_sample()
    mask = sample.mask.copy()
    mask[0, 0] = 300
    write_sample(tmp_path, Sample(annotation=sample.annotation, image=sample.image, mask=mask))
    from PIL import Image
    with Image.open(tmp_path / "Masks" / "scene_0001.png") as img:
        assert img.mode.startswith("I")
    back = VMRDDataset(tmp_path)[0]
    assert back.mask[0, 0] == 300 and back.depth is None


def test_splits_and_ids_without_image_sets(tmp_path: Path) -> None:
    for i in range(4):
        write_sample(tmp_path, _synthetic_sample(f"s{i}", 20, 30))
    assert VMRDDataset(tmp_path).ids == ["s0", "s1", "s2", "s3"]
    write_image_sets(tmp_path, {"train": ["s2", "s0"], "val": ["s1"], "test": ["s3"]})
    ds = VMRDDataset(tmp_path)
    assert ds.ids == ["s2", "s0", "s1", "s3"]
    assert ds.split_ids("trainval") == ["s2", "s0", "s1"]
    assert ds.split_ids("test") == ["s3"]
    assert VMRDDataset(tmp_path, split="val").ids == ["s1"]
    assert len(ds.split("train")) == 2 and ds.split("train")[0].image_id == "s2"
    with pytest.raises(DataError, match="unknown split 'nope'"):
        ds.split_ids("nope")


def _real_vmrd_folder(tmp_path: Path, shared_data: Path, grasp_text: str) -> Path:
    """A VMRD folder around a real VMRD JPEG (1040 x 780) with hand-written labels."""
    root = tmp_path / "vmrd"
    (root / "JPEGImages").mkdir(parents=True)
    shutil.copy(shared_data / "vmrd-images" / "01076.jpg", root / "JPEGImages" / "01076.jpg")
    (root / "Annotations").mkdir()
    (root / "Annotations" / "01076.xml").write_text(
        "<annotation>\n  <folder>VMRD</folder>\n  <filename>01076.jpg</filename>\n"
        "  <size><width>1040</width><height>780</height><depth>3</depth></size>\n"
        "  <object><name>knife</name><pose>Unspecified</pose><truncated>0</truncated>\n"
        "    <bndbox><xmin>101</xmin><ymin>201</ymin><xmax>400</xmax><ymax>260</ymax></bndbox>\n"
        "    <index>4</index><father><num>7</num></father><children></children><difficult>0</difficult></object>\n"
        "  <object><name>box</name><index>7</index>\n"
        "    <bndbox><xmin>51</xmin><ymin>151</ymin><xmax>600</xmax><ymax>500</ymax></bndbox>\n"
        "    <father/><children><num>4</num></children><difficult>0</difficult></object>\n"
        "</annotation>\n")
    (root / "Grasps").mkdir()
    (root / "Grasps" / "01076.txt").write_text(grasp_text)
    (root / "ImageSets" / "Main").mkdir(parents=True)
    (root / "ImageSets" / "Main" / "test.txt").write_text("01076\n")
    return root


GOOD_GRASPS = (
    "253 319.7 309 324 307 350 251 345.7 7 e\n"
    "\n"
    "200 220 220 220 220 240 200 240 4\n"
)


def test_real_vmrd_image_with_hand_written_labels(tmp_path: Path, shared_data: Path) -> None:
    root = _real_vmrd_folder(tmp_path, shared_data, GOOD_GRASPS)
    ds = VMRDDataset(root)
    assert ds.ids == ["01076"] and ds.split_ids("test") == ["01076"]
    sample = ds[0]
    assert sample.image.shape == (780, 1040, 3) and sample.depth is None and sample.mask is None
    assert [o.name for o in sample.objects] == ["knife", "box"]
    np.testing.assert_allclose(sample.objects[0].box, [100, 200, 399, 259])
    assert sample.objects[0].parents == (7,) and sample.objects[0].children == ()
    assert sample.objects[1].parents == () and sample.objects[1].children == (4,)
    np.testing.assert_array_equal(sample.grasp_owner, [1, 0])
    np.testing.assert_allclose(sample.grasps[0], [280, 334.85, 56.2, 26.1, -4.4], atol=0.06)
    np.testing.assert_allclose(sample.grasps[1], [210, 230, 20, 20, 0], atol=1e-9)
    assert ds.load_annotation("01076").size == (780, 1040)


@pytest.mark.parametrize(("text", "line", "message"), [
    ("253 319.7 309 324 307 350 251 345.7\n", 1, "expected at least 9 values, found 8"),
    ("200 220 220 220 220 240 200 240 4\n253 319.7 309 abc 307 350 251 345.7 7\n", 2, "'abc' is not a number"),
    ("200 220 220 220 220 240 200 240 4\n\n200 220 220 220 220 240 200 240 5\n", 3, "owner index 5 names no object"),
    ("200 220 220 220 220 220.2 200 220.2 4\n", 1, "degenerate grasp rectangle"),
    ("200 220 nan 220 220 240 200 240 4\n", 1, "non-finite"),
    ("200 220 220 220 220 240 200 240 4.5\n", 1, "is not an integer"),
])
def test_bad_grasp_line_names_file_and_line(tmp_path: Path, shared_data: Path, text: str, line: int,
                                            message: str) -> None:
    root = _real_vmrd_folder(tmp_path, shared_data, text)
    with pytest.raises(DataError, match=message) as info:
        VMRDDataset(root).load_annotation("01076")
    assert info.value.line == line
    assert info.value.path.endswith("01076.txt")
    assert f"01076.txt:{line}:" in str(info.value)


def test_missing_and_malformed_files(tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(DataError, match="no such folder"):
        VMRDDataset(tmp_path / "nowhere")
    root = _real_vmrd_folder(tmp_path, shared_data, GOOD_GRASPS)
    (root / "Grasps" / "01076.txt").unlink()
    with pytest.raises(DataError, match="no such file") as info:
        VMRDDataset(root).load_annotation("01076")
    assert info.value.path.endswith("01076.txt")
    (root / "Annotations" / "01076.xml").write_text("<annotation><object>")
    with pytest.raises(DataError, match="malformed XML"):
        VMRDDataset(root).load_annotation("01076")
    (root / "ImageSets" / "Main" / "test.txt").write_text("01076\nmissing_id\n")
    with pytest.raises(DataError, match="no Annotations/missing_id.xml") as info:
        VMRDDataset(root)
    assert info.value.line == 2


def test_a_missing_image_is_found_by_the_annotation_check(tmp_path: Path) -> None:
    write_sample(tmp_path, _synthetic_sample("scene_0001"))
    write_sample(tmp_path, _synthetic_sample("scene_0002"))
    dataset = VMRDDataset(tmp_path)
    dataset.check_annotations()
    image = tmp_path / "JPEGImages" / "scene_0002.jpg"
    image.unlink()
    assert dataset.load_annotation("scene_0002").size == (60, 80)  # the XML's size: the image is not read
    with pytest.raises(DataError, match="no such file") as info:
        dataset.check_annotations()
    assert info.value.path == str(image)


def test_depth_of_the_wrong_size_is_refused(tmp_path: Path) -> None:
    sample = _synthetic_sample()
    write_sample(tmp_path, sample)
    other = _synthetic_sample(height=50)
    write_sample(tmp_path / "other", Sample(annotation=other.annotation, image=other.image, depth=other.depth))
    shutil.copy(tmp_path / "other" / "Depth" / "scene_0001.png", tmp_path / "Depth" / "scene_0001.png")
    with pytest.raises(DataError, match="depth 50x80 does not match image 60x80"):
        VMRDDataset(tmp_path)[0]


def test_writer_refuses_inconsistent_samples(tmp_path: Path) -> None:
    sample = _synthetic_sample()
    objects = sample.objects
    twice = (objects[0], GraspObject(index=1, name="cup", box=objects[1].box))
    bad = Annotation(image_id="x", size=(60, 80), objects=twice, grasps=np.zeros((0, 5)), grasp_owner=[])
    with pytest.raises(ValueError, match="unique"):
        write_sample(tmp_path, Sample(annotation=bad, image=sample.image))
    zero = (GraspObject(index=0, name="cup", box=objects[0].box),)
    bad = Annotation(image_id="x", size=(60, 80), objects=zero, grasps=np.zeros((0, 5)), grasp_owner=[])
    with pytest.raises(ValueError, match="index 0"):
        write_sample(tmp_path, Sample(annotation=bad, image=sample.image, mask=sample.mask))
    with pytest.raises(ValueError, match="does not match annotation size"):
        write_sample(tmp_path, Sample(annotation=sample.annotation, image=sample.image[:50]))
    assert not (tmp_path / "Annotations").exists()

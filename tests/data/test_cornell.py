"""Cornell reader on the real samples, plus each bad input on its own."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from roigd.data.cornell import BackgroundSubtraction, CornellDataset, read_rectangles
from roigd.errors import DataError
from roigd.geometry import angle_difference


def _independent_rectangles(path: Path) -> list[tuple[float, float, float, float, float]]:
    """(x, y, w, h, theta) of each rectangle, computed here from the raw corner lines."""
    rows = [tuple(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]
    out = []
    for k in range(0, len(rows), 4):
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = rows[k:k + 4]
        w = (math.dist((x0, y0), (x1, y1)) + math.dist((x3, y3), (x2, y2))) / 2
        h = (math.dist((x1, y1), (x2, y2)) + math.dist((x0, y0), (x3, y3))) / 2
        theta = -math.degrees(math.atan2((y1 - y0) + (y2 - y3), (x1 - x0) + (x2 - x3)))
        theta = (theta + 90) % 180 - 90
        out.append(((x0 + x1 + x2 + x3) / 4, (y0 + y1 + y2 + y3) / 4, w, h, theta))
    return out


def test_every_real_rectangle_is_read_right(shared_data: Path) -> None:
    ds = CornellDataset(shared_data / "cornell-samples")
    assert ds.ids == ["pcd0100", "pcd0101"]
    total = 0
    for image_id in ds.ids:
        ann = ds.load_annotation(image_id)
        expected = np.array(_independent_rectangles(shared_data / "cornell-samples" / f"{image_id}cpos.txt"))
        assert ann.grasps.shape == expected.shape == (3, 5)
        np.testing.assert_allclose(ann.grasps[:, :4], expected[:, :4], atol=1e-9)
        assert np.all(angle_difference(ann.grasps[:, 4], expected[:, 4]) < 1e-9)
        assert ann.size == (480, 640) and ann.skipped_grasps == 0
        assert ann.class_names == ["object"] and ann.objects[0].index == 1
        np.testing.assert_array_equal(ann.grasp_owner, 0)
        total += ann.grasps.shape[0]
    assert total == 6


def test_formats_worked_example(tmp_path: Path) -> None:
    path = tmp_path / "pcd0000cpos.txt"
    path.write_text("253 319.7\n309 324\n307 350\n251 345.7\n")
    grasps, skipped = read_rectangles(path)
    np.testing.assert_allclose(grasps[0], [280, 334.85, 56.2, 26.1, -4.4], atol=0.05)
    assert skipped == 0


def test_real_sample_pixels_depth_and_box_from_grasps(shared_data: Path) -> None:
    ds = CornellDataset(shared_data / "cornell-samples")
    sample = ds[0]
    assert sample.image.shape == (480, 640, 3) and sample.image.dtype == np.uint8
    assert sample.depth.shape == (480, 640) and sample.depth.dtype == np.float32
    box = sample.objects[0].box
    corners_x = [float(line.split()[0]) for line in (shared_data / "cornell-samples" / "pcd0100cpos.txt")
                 .read_text().splitlines()]
    assert box[0] == pytest.approx(min(corners_x), abs=0.5) and box[2] == pytest.approx(max(corners_x), abs=0.5)
    assert np.all(box >= 0) and box[2] <= 639 and box[3] <= 479


def _cornell_copy(tmp_path: Path, shared_data: Path, cpos: str | None = None, depth: bool = True) -> Path:
    root = tmp_path / "cornell"
    root.mkdir()
    shutil.copy(shared_data / "cornell-samples" / "pcd0100r.png", root / "pcd0100r.png")
    if depth:
        shutil.copy(shared_data / "cornell-samples" / "pcd0100d.tiff", root / "pcd0100d.tiff")
    if cpos is None:
        shutil.copy(shared_data / "cornell-samples" / "pcd0100cpos.txt", root / "pcd0100cpos.txt")
    else:
        (root / "pcd0100cpos.txt").write_text(cpos)
    return root


GOOD_RECT = "253 319.7\n309 324\n307 350\n251 345.7\n"


def test_nan_rectangles_are_skipped_and_counted_and_cneg_read(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data, GOOD_RECT + "NaN NaN\n1 2\n3 4\n5 6\n" + GOOD_RECT)
    (root / "pcd0100cneg.txt").write_text("10 10\n30 10\n30 20\n10 20\n")
    ann = CornellDataset(root).load_annotation("pcd0100")
    assert ann.grasps.shape == (2, 5) and ann.skipped_grasps == 1
    np.testing.assert_allclose(ann.negative_grasps, [[20, 15, 20, 10, 0]], atol=1e-9)


def test_line_count_not_a_multiple_of_four(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data, GOOD_RECT + "\n1 2\n3 4\n")
    with pytest.raises(DataError, match="not a multiple of 4") as info:
        CornellDataset(root).load_annotation("pcd0100")
    assert info.value.line == 6


@pytest.mark.parametrize(("cpos", "line", "message"), [
    (GOOD_RECT + "1 2\n3 x\n5 6\n7 8\n", 6, "'x' is not a number"),
    (GOOD_RECT + "1 2\n3 4 5\n5 6\n7 8\n", 6, "expected 2 values, found 3"),
    (GOOD_RECT + "10 10\n30 10\n30 10.3\n10 10.3\n", 5, "degenerate grasp rectangle"),
])
def test_malformed_rectangle_names_line(tmp_path: Path, shared_data: Path, cpos: str, line: int,
                                        message: str) -> None:
    root = _cornell_copy(tmp_path, shared_data, cpos)
    with pytest.raises(DataError, match=message) as info:
        CornellDataset(root).load_annotation("pcd0100")
    assert info.value.line == line and "pcd0100cpos.txt" in info.value.path


def test_missing_cpos_and_missing_folder(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data)
    (root / "pcd0100cpos.txt").unlink()
    with pytest.raises(DataError, match="no such file"):
        CornellDataset(root).load_annotation("pcd0100")
    with pytest.raises(DataError, match="no such folder"):
        CornellDataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no Cornell images"):
        CornellDataset(tmp_path / "empty")


def test_depth_size_mismatch(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data, depth=False)
    Image.fromarray(np.ones((480, 600), dtype=np.float32)).save(root / "pcd0100d.tiff")
    with pytest.raises(DataError, match="depth 480x600 does not match image 480x640"):
        CornellDataset(root)[0]


def test_depth_from_point_cloud(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data, depth=False)
    header = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\n"
              "TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n")
    (root / "pcd0100.txt").write_text(header + "1924.064 -647.111 -119.4176 0 25547\n"
                                               "600 0 800 0 0\n0 0 1500 4.2e6 307199\n")
    depth = CornellDataset(root)[0].depth
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert np.isfinite(depth).sum() == 3
    assert depth[0, 0] == pytest.approx(1.0)
    assert depth[479, 639] == pytest.approx(1.5)
    assert depth[25547 // 640, 25547 % 640] == pytest.approx(math.hypot(1924.064, 647.111, 119.4176) / 1000)
    (root / "pcd0100.txt").write_text(header + "600 0 800 0 0\n600 0 800 0\n")
    with pytest.raises(DataError, match="expected 5 values, found 4") as info:
        CornellDataset(root)[0]
    assert info.value.line == 12
    (root / "pcd0100.txt").write_text(header + "600 0 800 0 307200\n")
    with pytest.raises(DataError, match="outside a 480x640 image"):
        CornellDataset(root)[0]


def test_box_file(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data)
    (tmp_path / "boxes.txt").write_text("pcd0100 10 20 300.5 400\n")
    assert CornellDataset(root, box_file=tmp_path / "boxes.txt")[0].objects[0].box.tolist() == [10, 20, 300.5, 400]
    (tmp_path / "boxes.txt").write_text("pcd0100 10 20 300.5\n")
    with pytest.raises(DataError, match="expected 'pcdXXXX x1 y1 x2 y2'") as info:
        CornellDataset(root, box_file=tmp_path / "boxes.txt")
    assert info.value.line == 1


def test_box_by_background_subtraction_and_object_map(tmp_path: Path, shared_data: Path) -> None:
    root = _cornell_copy(tmp_path, shared_data)
    backgrounds = tmp_path / "backgrounds"
    backgrounds.mkdir()
    background = np.asarray(Image.open(root / "pcd0100r.png").convert("RGB"))
    Image.fromarray(background).save(backgrounds / "pcdb0003r.png")
    scene = background.copy()
    scene[150:260, 200:351] = (250, 20, 20)
    Image.fromarray(scene).save(root / "pcd0100r.png")
    (tmp_path / "z.txt").write_text("0100 12 red_block some notes pcdb_0003r.png\n")
    ds = CornellDataset(root, background_dir=backgrounds, object_map=tmp_path / "z.txt")
    ann = ds.load_annotation("pcd0100")
    assert ann.objects[0].box.tolist() == [200, 150, 350, 259]
    assert ann.class_names == ["red_block"]
    np.testing.assert_array_equal(ds[0].objects[0].box, ann.objects[0].box)
    (backgrounds / "backgroundMapping.txt").write_text("pcd0100r.png pcdb_0003r.png\n")
    strict = CornellDataset(root, background_dir=backgrounds, background=BackgroundSubtraction(min_area=10**6))
    assert strict.load_annotation("pcd0100").objects[0].box[0] == pytest.approx(252.03, abs=0.01)  # grasp extent
    (backgrounds / "pcdb0003r.png").unlink()
    with pytest.raises(DataError, match="background of pcd0100"):
        CornellDataset(root, background_dir=backgrounds).load_annotation("pcd0100")


def _many_images(tmp_path: Path, count: int) -> Path:
    root = tmp_path / "many"
    root.mkdir()
    tiny = Image.new("RGB", (4, 3))
    for n in range(count):
        folder = root / f"{n // 10 + 1:02d}"
        folder.mkdir(exist_ok=True)
        tiny.save(folder / f"pcd{n + 100:04d}r.png")
    return root


def test_image_wise_folds(tmp_path: Path) -> None:
    ds = CornellDataset(_many_images(tmp_path, 23))
    assert len(ds) == 23 and ds.split_ids("all") == ds.ids
    tests = [ds.split_ids(f"iw-{k}-test") for k in range(5)]
    assert sorted(sum(tests, [])) == ds.ids
    assert sorted(len(t) for t in tests) == [4, 4, 5, 5, 5]
    for k in range(5):
        train = ds.split_ids(f"iw-{k}-train")
        assert set(train).isdisjoint(tests[k]) and len(train) + len(tests[k]) == 23
    assert ds.split_ids("iw-2-test") == CornellDataset(tmp_path / "many").split_ids("iw-2-test")
    assert tests[0] != ds.ids[: len(tests[0])]  # shuffled, not cut in order
    subset = ds.split("iw-1-train")
    assert subset.split_ids("iw-0-test") == [i for i in tests[0] if i in set(subset.ids)]
    with pytest.raises(DataError, match="unknown split 'iw-5-test'"):
        ds.split_ids("iw-5-test")


def test_object_wise_folds(tmp_path: Path) -> None:
    root = _many_images(tmp_path, 24)
    with pytest.raises(DataError, match="need an object map"):
        CornellDataset(root).split_ids("ow-0-test")
    lines = [f"{n + 100} obj{n // 3} thing{n // 3}\n" for n in range(24)]
    (tmp_path / "z.txt").write_text("".join(lines))
    ds = CornellDataset(root, object_map=tmp_path / "z.txt")
    objects_seen = []
    for k in range(5):
        test = ds.split_ids(f"ow-{k}-test")
        train = ds.split_ids(f"ow-{k}-train")
        test_objects = {ds.object_of(i) for i in test}
        assert test_objects.isdisjoint(ds.object_of(i) for i in train)
        assert len(test) + len(train) == 24
        objects_seen += sorted(test_objects)
    assert sorted(objects_seen) == sorted({f"obj{n}" for n in range(8)})
    (tmp_path / "z.txt").write_text("".join(lines[:-1]))
    with pytest.raises(DataError, match="no entry for image pcd0123"):
        CornellDataset(root, object_map=tmp_path / "z.txt").split_ids("ow-1-train")

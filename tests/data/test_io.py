"""Image, depth, mask and text helpers: right values, and one clear DataError per bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageFile

from roigd.data import io
from roigd.errors import DataError

JACQUARD_VIEW = "jacquard-samples/1a9fa4c269cfcc1b738e43095496b061/0_1a9fa4c269cfcc1b738e43095496b061"


def test_read_rgb_of_real_images(shared_data: Path) -> None:
    rgb = io.read_rgb(shared_data / "cornell-samples" / "pcd0100r.png")
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    jpeg = io.read_rgb(shared_data / "vmrd-images" / "01076.jpg")
    assert jpeg.shape == (780, 1040, 3) and jpeg.dtype == np.uint8
    assert io.image_size(shared_data / "vmrd-images" / "01076.jpg") == (780, 1040)
    assert io.image_size(shared_data / f"{JACQUARD_VIEW}_RGB.png") == (1024, 1024)


@pytest.mark.parametrize("mode", ["L", "RGBA", "P", "I;16"])
def test_read_rgb_converts_other_modes(tmp_path: Path, mode: str) -> None:
    base = np.zeros((4, 5, 3), dtype=np.uint8)
    base[1, 2] = (200, 200, 200)
    img = Image.fromarray(base)
    if mode == "I;16":
        img = Image.fromarray((base[..., 0].astype(np.uint16) * 257))
    elif mode == "P":
        img = img.convert("P", palette=Image.Palette.ADAPTIVE, colors=4)
    else:
        img = img.convert(mode)
    img.save(tmp_path / "x.png")
    rgb = io.read_rgb(tmp_path / "x.png")
    assert rgb.shape == (4, 5, 3) and rgb.dtype == np.uint8
    assert rgb[1, 2].tolist() == [200, 200, 200] and rgb[0, 0].tolist() == [0, 0, 0]


def test_missing_file(tmp_path: Path) -> None:
    for reader in (io.read_rgb, io.image_size, io.read_depth_tiff, io.read_depth_png_mm, io.read_mask,
                   io.read_text_lines):
        with pytest.raises(DataError, match="no such file") as info:
            reader(tmp_path / "absent.png")
        assert info.value.path == str(tmp_path / "absent.png")


def test_unreadable_image(tmp_path: Path) -> None:
    path = tmp_path / "broken.png"
    path.write_text("this is not an image\n")
    with pytest.raises(DataError, match="cannot read image") as info:
        io.read_rgb(path)
    assert "broken.png" in str(info.value)
    with pytest.raises(DataError, match="cannot read image header"):
        io.image_size(path)


@pytest.mark.parametrize("source", ["cornell-samples/pcd0100r.png", "vmrd-images/01121.jpg"])
@pytest.mark.parametrize("lenient_global", [False, True])
def test_truncated_image_is_refused(tmp_path: Path, shared_data: Path, monkeypatch: pytest.MonkeyPatch,
                                    source: str, lenient_global: bool) -> None:
    monkeypatch.setattr(ImageFile, "LOAD_TRUNCATED_IMAGES", lenient_global)
    data = (shared_data / source).read_bytes()
    path = tmp_path / Path(source).name
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="cannot read image") as info:
        io.read_rgb(path)
    assert Path(source).name in str(info.value)
    assert ImageFile.LOAD_TRUNCATED_IMAGES is lenient_global


def test_depth_tiffs_of_jacquard(shared_data: Path) -> None:
    perfect = io.read_depth_tiff(shared_data / f"{JACQUARD_VIEW}_perfect_depth.tiff")
    assert perfect.shape == (1024, 1024) and perfect.dtype == np.float32
    assert np.isfinite(perfect).all() and 1.0 < np.median(perfect) < 2.0
    raw = np.asarray(Image.open(shared_data / f"{JACQUARD_VIEW}_stereo_depth.tiff"))
    stereo = io.read_depth_tiff(shared_data / f"{JACQUARD_VIEW}_stereo_depth.tiff", missing_value=-1.0)
    assert (raw == -1).sum() > 0
    np.testing.assert_array_equal(np.isnan(stereo), raw == -1)
    np.testing.assert_array_equal(stereo[raw != -1], raw[raw != -1])


def test_depth_png_and_mask_round_trip(tmp_path: Path) -> None:
    depth = np.array([[0.5, np.nan], [1.2344, 0.0]], dtype=np.float32)
    io.write_depth_png_mm(tmp_path / "d.png", depth)
    assert np.asarray(Image.open(tmp_path / "d.png")).tolist() == [[500, 0], [1234, 0]]
    back = io.read_depth_png_mm(tmp_path / "d.png")
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, [[0.5, np.nan], [1.234, np.nan]], equal_nan=True, rtol=1e-6)
    with pytest.raises(DataError, match="beyond"):
        io.write_depth_png_mm(tmp_path / "far.png", np.full((2, 2), 70.0))
    Image.fromarray(np.full((2, 2), 200, dtype=np.uint8)).save(tmp_path / "picture.png")
    with pytest.raises(DataError, match=r"picture.png: depth PNG is 8-bit \(at most 255 mm\)"):
        io.read_depth_png_mm(tmp_path / "picture.png")
    mask = np.array([[0, 3], [7, 0]])
    io.write_mask_png(tmp_path / "m.png", mask)
    assert Image.open(tmp_path / "m.png").mode == "L"
    read = io.read_mask(tmp_path / "m.png")
    assert read.dtype == np.int32 and read.tolist() == mask.tolist()


def test_check_same_size_message() -> None:
    image = np.zeros((480, 600, 3), dtype=np.uint8)
    io.check_same_size(image, np.zeros((480, 600)), "d.tiff")
    with pytest.raises(DataError, match=r"^d\.tiff: depth 480x640 does not match image 480x600$"):
        io.check_same_size(image, np.zeros((480, 640)), "d.tiff")


def test_text_lines_and_numbers(tmp_path: Path) -> None:
    path = tmp_path / "t.txt"
    path.write_text("1 2 3\n\n  4 5 6  \n7 x 9\n1 2\n")
    lines = io.read_text_lines(path)
    assert [line.number for line in lines] == [1, 3, 4, 5]
    assert lines[1].tokens == ("4", "5", "6")
    np.testing.assert_array_equal(io.parse_numbers(lines[0], path, 3), [1, 2, 3])
    np.testing.assert_array_equal(io.parse_numbers(lines[0], path, 2, allow_extra=True), [1, 2])
    with pytest.raises(DataError, match=r"t\.txt:4: 'x' is not a number"):
        io.parse_numbers(lines[2], path, 3)
    with pytest.raises(DataError, match=r"t\.txt:5: expected 3 values, found 2"):
        io.parse_numbers(lines[3], path, 3)
    np.testing.assert_array_equal(io.parse_table(lines[:2], path, 3), [[1, 2, 3], [4, 5, 6]])
    with pytest.raises(DataError) as info:
        io.parse_table(lines, path, 3)
    assert info.value.line == 4
    assert io.parse_index("3", path, 1) == 3
    with pytest.raises(DataError, match=r":2: '2.5' is not an integer"):
        io.parse_index("2.5", path, 2)


def test_check_grasp() -> None:
    io.check_grasp(np.array([1.0, 2.0, 3.0, 0.6, 10.0]), "g.txt", 1)
    with pytest.raises(DataError, match=r"g\.txt:7: degenerate"):
        io.check_grasp(np.array([1.0, 2.0, 3.0, 0.5, 10.0]), "g.txt", 7)
    with pytest.raises(DataError, match=r"g\.txt:8: grasp holds a non-finite"):
        io.check_grasp(np.array([1.0, np.inf, 3.0, 4.0, 10.0]), "g.txt", 8)

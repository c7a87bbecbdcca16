"""``roigd show`` on the real samples, and its errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from roigd.cli.main import main
from roigd.data.registry import open_dataset
from roigd.geometry import grasps_to_corners
from roigd.viz import object_colour


def test_show_draws_grasps_in_owner_colour(shared_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "pcd0100.png"
    assert main(["show", "--data", str(shared_data / "cornell-samples"), "--format", "cornell",
                 "--image", "pcd0100", "--out", str(out)]) == 0
    drawn = np.asarray(Image.open(out).convert("RGB")).astype(int)
    original = open_dataset(shared_data / "cornell-samples", "cornell").load_sample("pcd0100")
    assert drawn.shape == original.image.shape
    # The midpoint of each opening edge (p1 -> p2) is painted in the object's colour.
    for corners in grasps_to_corners(original.grasps):
        mid = np.round((corners[1] + corners[2]) / 2).astype(int)
        assert np.array_equal(drawn[mid[1], mid[0]], object_colour(0))


def test_show_by_index_on_jacquard(shared_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "j.png"
    assert main(["show", "--data", str(shared_data / "jacquard-samples"), "--format", "jacquard",
                 "--index", "3", "--out", str(out)]) == 0
    assert Image.open(out).size == (1024, 1024)


def test_show_errors(shared_data: Path, tmp_path: Path, capsys) -> None:
    base = ["show", "--data", str(shared_data / "cornell-samples"), "--format", "cornell",
            "--out", str(tmp_path / "x.png")]
    assert main(base + ["--image", "pcd9999"]) == 2
    assert "pcd9999" in capsys.readouterr().err
    assert main(base + ["--index", "7"]) == 2
    assert "out of range" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()

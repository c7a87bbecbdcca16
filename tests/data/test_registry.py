"""open_dataset: every format by name, splits, and clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from roigd.data.cornell import CornellDataset
from roigd.data.jacquard import JacquardDataset
from roigd.data.registry import FORMATS, open_dataset
from roigd.data.vmrd import VMRDDataset, write_image_sets
from roigd.errors import DataError


def test_formats_table() -> None:
    assert FORMATS == {"cornell": CornellDataset, "jacquard": JacquardDataset, "vmrd": VMRDDataset}
    assert all(cls.format_name == name for name, cls in FORMATS.items())


def test_open_real_samples(shared_data: Path) -> None:
    cornell = open_dataset(shared_data / "cornell-samples", "cornell")
    assert isinstance(cornell, CornellDataset) and len(cornell) == 2
    jacquard = open_dataset(shared_data / "jacquard-samples", "jacquard", split="ow-3-test", depth="stereo")
    assert isinstance(jacquard, JacquardDataset) and jacquard.depth_kind == "stereo"
    assert jacquard.ids == JacquardDataset(shared_data / "jacquard-samples").split_ids("ow-3-test")


def test_open_vmrd_split(tmp_path: Path) -> None:
    (tmp_path / "Annotations").mkdir()
    (tmp_path / "Annotations" / "a.xml").write_text("<annotation><size><width>4</width><height>3</height></size>"
                                                    "</annotation>")
    write_image_sets(tmp_path, {"test": ["a"], "trainval": []})
    ds = open_dataset(tmp_path, "vmrd", split="test")
    assert ds.ids == ["a"] and ds.load_annotation("a").size == (3, 4)
    with pytest.raises(DataError, match="no images in split 'trainval'"):
        open_dataset(tmp_path, "vmrd", split="trainval")


def test_errors(tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(DataError, match="unknown data-set format 'coco'"):
        open_dataset(shared_data / "cornell-samples", "coco")
    with pytest.raises(DataError, match="no such folder"):
        open_dataset(tmp_path / "absent", "jacquard")
    for fmt in FORMATS:
        with pytest.raises(DataError, match="no .*images|not a VMRD-layout"):
            open_dataset(tmp_path, fmt)
    with pytest.raises(DataError, match="unknown split 'test' for cornell"):
        open_dataset(shared_data / "cornell-samples", "cornell", split="test")

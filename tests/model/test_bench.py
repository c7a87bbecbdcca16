"""``roigd bench``: the library call and the CLI's JSON contract, on a tiny input."""

from __future__ import annotations

import json

import pytest

from roigd.cli.main import main
from roigd.model.bench import BenchSettings, run_benchmark

KINDS = ("roigd", "faster-rcnn", "fcgn", "cascade")


def test_run_benchmark_times_all_four_models() -> None:
    settings = BenchSettings(width=96, height=64, proposals=10, objects=3, runs=2, warmup=0, threads=1)
    result = run_benchmark(settings)
    assert set(result.ms) == set(KINDS) and all(v > 0 for v in result.ms.values())
    assert all(len(result.runs_ms[k]) == 2 and result.min_ms[k] <= result.ms[k] for k in KINDS)
    assert result.grasp_rois == 3
    assert all(result.gflops[k] > 0 for k in KINDS)
    assert result.gflops["roigd"] > result.gflops["faster-rcnn"]  # the grasp head on 3 ROIs
    assert result.ratios["roigd/cascade"] == pytest.approx(result.ms["roigd"] / result.ms["cascade"])


def test_cli_json(capsys) -> None:
    code = main(["bench", "--size", "96x64", "--runs", "1", "--proposals", "8", "--objects", "2",
                 "--threads", "1", "--json"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert all(isinstance(data[k], float) for k in KINDS)
    assert {"roigd/faster-rcnn", "roigd/cascade"} <= set(data["ratios"])
    assert data["grasp_rois"] == 2 and data["size"] == "96x64"


def test_cli_table_and_bad_size(capsys) -> None:
    assert main(["bench", "--size", "64x64", "--runs", "1", "--proposals", "4", "--objects", "1",
                 "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "roigd/cascade" in out and "grasp head on 1 kept ROIs" in out
    assert main(["bench", "--size", "640-480"]) == 2
    assert "--size must look like" in capsys.readouterr().err


def test_cli_preset_with_overrides(capsys) -> None:
    code = main(["bench", "--size", "96x64", "--preset", "synth", "--min-size", "64", "--max-size", "96",
                 "--grasp-channels", "32", "--runs", "1", "--objects", "2", "--threads", "1", "--json"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["network_input"] == "min 64 / max 96" and data["grasp_head_channels"] == 32
    assert data["object_head"] == "light" and data["backbone"] == "efficientnet_lite0" and data["norm_layer"] == "gn"


def test_cli_times_the_detector_on_a_real_image(shared_data, tiny_checkpoint, tmp_path, capsys) -> None:
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt")
    image = sorted((shared_data / "vmrd-images").glob("*.jpg"))[0]
    assert main(["bench", "--size", "64x64", "--runs", "2", "--proposals", "4", "--objects", "1", "--threads", "1",
                 "--detector", "--checkpoint", str(checkpoint), "--image", str(image), "--json"]) == 0
    detector = json.loads(capsys.readouterr().out)["detector"]
    assert detector["ms"] > 0 and detector["min_ms"] <= detector["ms"] and detector["runs"] == 2
    assert detector["image"] == str(image) and detector["objects"] >= 1  # the tiny model keeps every detection
    width, height = (int(v) for v in detector["size"].split("x"))
    assert width > 64 and height > 64  # the real picture, not the random input
    assert detector["test_flips"] == detector["box_test_flips"] == [] and detector["test_rois"] == 1
    assert detector["grasp_roi"] == "proposal"
    assert main(["bench", "--size", "64x64", "--runs", "1", "--proposals", "4", "--objects", "1", "--threads", "1",
                 "--detector", "--checkpoint", str(checkpoint), "--test-flips", "h",
                 "--box-test-flips", "mirrors", "--test-rois", "3", "--grasp-roi", "box"]) == 0
    out = capsys.readouterr().out
    assert "Detector (real weights)" in out
    assert "flips of the grasps h, of the objects h,v,hv, ROI votes 3 ROIs, grasp ROI box\n" in out
    for option in (["--test-flips", "all"], ["--test-rois", "2"], ["--grasp-roi", "box"]):
        assert main(["bench", "--size", "64x64", "--runs", "1", *option]) == 2
        assert "add --detector" in capsys.readouterr().err


def test_fcgn_grasp_head_width_of_its_own() -> None:
    settings = BenchSettings(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1,
                             grasp_channels=32, fcgn_grasp_channels=16)
    assert settings.model_config_for("roigd").grasp_head_channels == 32
    assert settings.model_config_for("fcgn").grasp_head_channels == 16
    assert settings.model_config_for("cascade").grasp_head_channels == 16
    narrow = run_benchmark(settings)
    same = run_benchmark(BenchSettings(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1,
                                       grasp_channels=32))
    assert narrow.gflops["roigd"] == pytest.approx(same.gflops["roigd"])
    assert narrow.gflops["faster-rcnn"] == pytest.approx(same.gflops["faster-rcnn"])
    assert narrow.gflops["fcgn"] < same.gflops["fcgn"] and narrow.gflops["cascade"] < same.gflops["cascade"]
    info = narrow.to_dict()
    assert info["grasp_head_channels"] == 32 and info["fcgn_grasp_head_channels"] == 16


def test_the_stride_8_and_4_branches_are_roigds_alone(capsys) -> None:
    fine = BenchSettings(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1, grasp_fine=True)
    assert fine.model_config_for("roigd").grasp_fine
    assert not any(fine.model_config_for(kind).grasp_fine for kind in ("faster-rcnn", "fcgn", "cascade"))
    with_branch = run_benchmark(fine)
    plain = run_benchmark(BenchSettings(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1))
    assert with_branch.gflops["roigd"] > plain.gflops["roigd"]
    assert with_branch.gflops["cascade"] == pytest.approx(plain.gflops["cascade"])
    assert with_branch.to_dict()["grasp_fine"] and not plain.to_dict()["grasp_fine"]
    assert main(["bench", "--size", "96x64", "--runs", "1", "--proposals", "8", "--objects", "2", "--threads", "1",
                 "--grasp-fine"]) == 0
    assert "ROI-GD's with the stride-8 branch" in capsys.readouterr().out
    finer = run_benchmark(BenchSettings(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1,
                                        grasp_fine=True, grasp_finer=True))
    assert finer.gflops["roigd"] > with_branch.gflops["roigd"] and finer.to_dict()["grasp_finer"]
    assert not any(BenchSettings(grasp_finer=True).model_config_for(kind).grasp_finer
                   for kind in ("faster-rcnn", "fcgn", "cascade"))
    assert main(["bench", "--size", "96x64", "--runs", "1", "--proposals", "8", "--objects", "2", "--threads", "1",
                 "--grasp-finer"]) == 0
    assert "ROI-GD's with the stride-4 branch" in capsys.readouterr().out


def test_a_grid_of_its_own_is_roigds_alone_and_costs_its_flops(capsys) -> None:
    small = dict(width=96, height=64, proposals=8, objects=2, runs=1, warmup=0, threads=1)
    grid = BenchSettings(**small, grasp_grid=14)
    assert grid.model_config_for("roigd").grasp_grid == 14
    assert all(grid.model_config_for(kind).grasp_grid is None for kind in ("faster-rcnn", "fcgn", "cascade"))
    finer, plain = run_benchmark(grid), run_benchmark(BenchSettings(**small))
    assert finer.gflops["roigd"] > plain.gflops["roigd"]
    assert finer.gflops["faster-rcnn"] == pytest.approx(plain.gflops["faster-rcnn"])
    assert finer.to_dict()["grasp_grid"] == 14 and plain.to_dict()["grasp_grid"] is None
    assert main(["bench", "--size", "96x64", "--runs", "1", "--proposals", "8", "--objects", "2", "--threads", "1",
                 "--grasp-grid", "14"]) == 0
    assert "ROI-GD's on a 14 x 14 grid" in capsys.readouterr().out
    assert main(["bench", "--size", "96x64", "--runs", "1", "--grasp-grid", "0"]) == 2

"""The synth and synth-verify subcommands."""

from __future__ import annotations

import json

import pytest

from roigd.cli.main import main
from roigd.cli.synth import parse_range, parse_size
from roigd.errors import UsageError


def test_parse_helpers():
    assert parse_range("3-8") == (3, 8) and parse_range("4") == (4, 4)
    assert parse_size("320x240") == (320, 240)
    with pytest.raises(UsageError):
        parse_range("a-b")
    with pytest.raises(UsageError):
        parse_size("320")


@pytest.mark.parametrize("argv, message", [
    (["--scenes", "1", "--objects", "0-0"], "impossible"),
    (["--scenes", "1", "--objects", "5-2"], "impossible"),
    (["--scenes", "1", "--size", "0x0"], "size"),
    (["--scenes", "1", "--size", "640"], "WxH"),
])
def test_bad_arguments_exit_2(argv, message, tmp_path, capsys):
    assert main(["synth", str(tmp_path / "out"), *argv]) == 2
    assert message in capsys.readouterr().err


def test_output_file_exit_2(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    assert main(["synth", str(target), "--scenes", "1"]) == 2
    assert "is a file" in capsys.readouterr().err


def test_stats_json_and_preview(small_set, tmp_path, capsys):
    preview = tmp_path / "sheet.png"
    assert main(["synth", str(small_set), "--stats", "--json", "--preview", str(preview)]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["scenes"] == 3 and stats["objects"] == sum(stats["categories"].values())
    assert 0.0 <= stats["overlapping_share"] <= 1.0
    assert 0 <= stats["covered_objects"] <= stats["objects"]  # the set has Masks/
    assert stats["covered_share"] == stats["covered_objects"] / stats["objects"]
    assert preview.stat().st_size > 1000


def test_stats_table(small_set, capsys):
    assert main(["synth", str(small_set), "--stats"]) == 0
    out = capsys.readouterr().out
    assert "objects per scene" in out and "objects whose box centre shows another object" in out


def test_stats_without_masks_leave_the_covered_count_out(small_set, tmp_path, capsys):
    import shutil

    copy = tmp_path / "no-masks"
    shutil.copytree(small_set, copy)
    shutil.rmtree(copy / "Masks")
    assert main(["synth", str(copy), "--stats", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["covered_objects"] is None and stats["covered_share"] is None
    assert main(["synth", str(copy), "--stats"]) == 0
    assert "box centre shows another object" not in capsys.readouterr().out

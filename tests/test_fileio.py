"""Atomic writes: the whole new file or the old one, nothing left beside it, the usual permissions;
and the one-line reasons for files torch will not load."""

from __future__ import annotations

import os
import stat
from fractions import Fraction
from pathlib import Path

import pytest
import torch

from roigd.errors import UsageError
from roigd.fileio import atomic_open, atomic_write_bytes, atomic_write_text, torch_load_problem
from roigd.model.backbone import read_state_dict


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_a_new_file_gets_the_permissions_open_gives_not_those_of_a_temporary_file(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.json", "{}")
        os.umask(0o027)
        atomic_write_bytes(tmp_path / "b.pt", b"\x00")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.json") == 0o644
    assert _mode(tmp_path / "b.pt") == 0o640
    assert (tmp_path / "a.json").read_text() == "{}"


def test_a_replaced_file_keeps_its_permissions(tmp_path):
    target = tmp_path / "ckpt.pt"
    target.write_bytes(b"old")
    target.chmod(0o640)
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    assert _mode(target) == 0o640


def test_a_failed_write_leaves_the_old_file_and_no_temporary_file(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as handle:
            handle.write("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]


def _problem(path: Path) -> str:
    try:
        torch.load(path, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever torch raises
        return torch_load_problem(exc)
    raise AssertionError(f"{path} loaded")


def test_files_torch_refuses_get_one_line_that_does_not_suggest_running_their_code(tmp_path):
    text, pickled, cut = tmp_path / "notes.txt", tmp_path / "pickled.pt", tmp_path / "cut.pt"
    text.write_text("not a checkpoint at all\n")
    torch.save({"value": Fraction(1, 3)}, pickled)
    torch.save({"w": torch.zeros(100)}, cut)
    cut.write_bytes(cut.read_bytes()[:200])
    assert _problem(text) == "not a torch.save file, or truncated or corrupt"
    assert _problem(pickled) == "holds pickled Python objects, which roigd does not load"
    assert "\n" not in _problem(cut) and _problem(cut)
    assert torch_load_problem(RuntimeError("first line\nsecond")) == "first line"
    assert torch_load_problem(RuntimeError("reader failed: no directory. This is an internal error. If you")) == \
        "reader failed: no directory"
    assert torch_load_problem(EOFError()) == "EOFError"
    with pytest.raises(UsageError, match=r"notes.txt: not a readable state dict \(not a torch.save file") as info:
        read_state_dict(text)
    assert "\n" not in str(info.value)

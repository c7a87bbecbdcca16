"""Atomic file writing (a file is either the old one or the whole new one), and why torch refused to load one."""

from __future__ import annotations

import contextlib
import os
import pickle
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success it replaces ``path``.

    On an exception the temporary file is removed and ``path`` is untouched. The new file gets the
    permissions of the one it replaces, or those ``open`` would give a new file (0o666 less the umask),
    not the owner-only 0o600 of a temporary file.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, mode) as handle:
            os.chmod(tmp, _mode_for(target))
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _mode_for(target: Path) -> int:
    """Permission bits for a file written to ``target``: its present ones, else 0o666 less the umask."""
    with contextlib.suppress(FileNotFoundError):
        return stat.S_IMODE(target.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path, "w") as handle:
        handle.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)


PICKLED_OBJECTS = "holds pickled Python objects, which roigd does not load"
""":func:`torch_load_problem` for a torch file that holds more than tensors and plain values."""
NOT_A_TORCH_FILE = "not a torch.save file, or truncated or corrupt"
""":func:`torch_load_problem` for a file torch cannot unpickle at all."""


def torch_load_problem(exc: BaseException) -> str:
    """One line on why ``torch.load(..., weights_only=True)`` refused a file.

    torch's own text runs to many lines and suggests ``weights_only=False``,
    which would run any code the file holds; roigd never does that. Of any
    other text only the first sentence of the first line is kept (the zip
    reader's runs on for four more sentences of advice on one line).
    """
    text = str(exc).strip()
    if isinstance(exc, pickle.UnpicklingError) and text.startswith("Weights only load failed"):
        if "can still be loaded" in text:
            return PICKLED_OBJECTS
        return NOT_A_TORCH_FILE
    if not text:
        return exc.__class__.__name__
    return text.splitlines()[0].split(". ")[0].rstrip(".")

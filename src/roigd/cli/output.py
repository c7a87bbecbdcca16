"""Output helpers shared by subcommands: JSON on stdout, tables for people."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from typing import Any


def _clean(value: Any) -> Any:
    """Make numpy scalars and non-finite floats JSON-safe (NaN -> null)."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def emit_json(obj: dict) -> None:
    """Print one JSON object on stdout (the ``--json`` contract)."""
    sys.stdout.write(json.dumps(_clean(obj), sort_keys=False) + "\n")
    sys.stdout.flush()


def percent(share: float) -> str:
    """A share in [0, 1] as a percentage with one decimal, ``-`` when it is NaN (nothing to count)."""
    return "-" if not math.isfinite(share) else f"{100 * share:.1f}%"


def roi_votes_text(rois: int) -> str:
    """For people: ROI-GD's ROI votes (``grasp_test_rois``, :mod:`roigd.model.roi_votes`), "off" for the paper's 1."""
    return "off" if rois == 1 else f"{rois} ROIs"


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain-text table with aligned columns; floats printed with 4 digits."""
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else f"{v:.4f}"
        return str(v)

    text_rows = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in text_rows)) if text_rows else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in text_rows]
    return "\n".join(lines)

"""The predictions file that ``roigd eval`` writes and ``roigd score`` reads.

Format (see ``docs/formats.md``)::

    {"images": [
      {"image": "<image id>",
       "detections": [
         {"label": "mug", "score": 0.93, "box": [x1, y1, x2, y2],
          "grasps": [{"x": 0, "y": 0, "w": 0, "h": 0, "theta": 0, "score": 0.9}]}]}]}

A file may also carry ``"made_by"``, an object saying what wrote it (roigd's
own files: the command, the model kind, its step and checkpoint, and the
inference settings, e.g. ``{"command": "roigd eval", "model": "roigd", "step":
3000, "checkpoint": "...", "checks": {...}, "roigd": "0.1.0"}``); readers
that only score ignore it (:func:`read_predictions_file` returns it).

Grasps are in roigd's convention (:mod:`roigd.geometry`: pixels of the
original image, theta in degrees) and listed best first, so their scores never
increase. ``label`` and ``box`` may be left out (or null) for single-object
data sets. Detections of an image may come in any order; the highest-scoring
one (the first of equals) is the image's best.

The reader is strict: any other key, a missing key, a value of the wrong type,
a non-finite number, a box that is not 4 numbers with x1 <= x2 and y1 <= y2, a
negative grasp size, grasps out of best-first order or an image listed twice
is a :class:`roigd.errors.DataError` that names the file and the place, e.g.
``preds.json: images[3].detections[0].box: expected 4 numbers, got 3``.

Shapes: K grasps of a detection; grasps (K, 5) float64 rows
``(x, y, w, h, theta)``, grasp scores (K,).
"""

from __future__ import annotations

import json
import math
import operator
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from roigd.errors import DataError
from roigd.fileio import atomic_write_text
from roigd.geometry import GRASP_FIELDS, as_grasps, normalize_angle
from roigd.records import Annotation

PICK_RULES = ("object", "joint")
"""Which one detection's first grasp a robot executes when any object will do
(:meth:`ImagePredictions.pick`): ``object``, the highest-scoring detection
(the image's top-1 grasp, which ``grasp_accuracy`` judges); ``joint``, the
highest product of detection score and first-grasp score (with calibrated
scores, the chance that the object is real times the chance its grasp is right)."""

_GRASP_KEYS = (*GRASP_FIELDS, "score")
_DETECTION_REQUIRED = ("score", "grasps")
_DETECTION_OPTIONAL = ("label", "box")
_IMAGE_KEYS = ("image", "detections")


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object and its grasps, best first.

    label: class name, or None (single-object data sets).
    score: detection confidence.
    box: (4,) float64 ``x1, y1, x2, y2`` in pixels, or None.
    grasps: (K, 5) float64 ``(x, y, w, h, theta)`` in pixels and degrees,
        best first; theta is stored normalised to ``[-90, 90)``.
    grasp_scores: (K,) float64 confidences, never increasing.

    The arrays are read-only copies: a Detection never changes. Detections
    compare by identity (arrays have no single truth value).

    Raises ValueError for wrong shapes, non-finite values, negative grasp
    sizes or grasps that are not best first. Build it with keywords, e.g.
    ``Detection(label="mug", score=0.9, box=box, grasps=g, grasp_scores=s)``.
    """

    label: str | None
    score: float
    box: np.ndarray | None
    grasps: np.ndarray
    grasp_scores: np.ndarray

    def __post_init__(self) -> None:
        score = float(self.score)
        if not math.isfinite(score):
            raise ValueError("detection score must be finite")
        if self.label is not None and not isinstance(self.label, str):
            raise ValueError(f"label must be a string or None, got {type(self.label).__name__}")
        box = None if self.box is None else np.array(self.box, dtype=np.float64).reshape(-1)
        if box is not None:
            if box.shape != (4,) or not np.isfinite(box).all():
                raise ValueError(f"box must be 4 finite numbers, got {self.box!r}")
            if box[2] < box[0] or box[3] < box[1]:
                raise ValueError(f"box must have x1 <= x2 and y1 <= y2, got {box.tolist()}")
        grasps = np.array(as_grasps(self.grasps))
        scores = np.array(self.grasp_scores, dtype=np.float64).reshape(-1)
        if scores.shape[0] != grasps.shape[0]:
            raise ValueError(f"{grasps.shape[0]} grasps but {scores.shape[0]} grasp scores")
        if grasps.size:
            if not (np.isfinite(grasps).all() and np.isfinite(scores).all()):
                raise ValueError("grasps and grasp scores must be finite")
            if (grasps[:, 2:4] < 0).any():
                raise ValueError("grasp w and h must be >= 0")
            if (scores[1:] > scores[:-1]).any():
                raise ValueError("grasps must be best first (grasp scores never increasing)")
            grasps[:, 4] = normalize_angle(grasps[:, 4])
        for array in (box, grasps, scores):
            if array is not None:
                array.flags.writeable = False
        for name, value in (("score", score), ("box", box), ("grasps", grasps), ("grasp_scores", scores)):
            object.__setattr__(self, name, value)

    @classmethod
    def _checked(cls, label: str | None, score: float, box: np.ndarray | None, grasps: np.ndarray,
                 grasp_scores: np.ndarray) -> "Detection":
        """A detection from values the predictions reader has already checked (no second check)."""
        det = object.__new__(cls)
        for name, value in (("label", label), ("score", score), ("box", box), ("grasps", grasps),
                            ("grasp_scores", grasp_scores)):
            object.__setattr__(det, name, value)
        return det

    @property
    def top_grasp(self) -> np.ndarray | None:
        """(5,) the best grasp, or None when the detection has no grasp."""
        return self.grasps[0] if self.grasps.shape[0] else None

    def to_json_dict(self) -> dict[str, Any]:
        """The detection as it appears in a predictions file."""
        out: dict[str, Any] = {}
        if self.label is not None:
            out["label"] = self.label
        out["score"] = self.score
        if self.box is not None:
            out["box"] = [float(v) for v in self.box]
        out["grasps"] = [
            {**{k: float(v) for k, v in zip(GRASP_FIELDS, g)}, "score": float(s)}
            for g, s in zip(self.grasps, self.grasp_scores)
        ]
        return out


@dataclass(frozen=True)
class ImagePredictions:
    """All detections of one image (``detections`` is stored as a tuple)."""

    image_id: str
    detections: Sequence[Detection]

    def __post_init__(self) -> None:
        if not isinstance(self.image_id, str) or not self.image_id:
            raise ValueError("image_id must be a non-empty string")
        detections = tuple(self.detections)
        if not all(isinstance(d, Detection) for d in detections):
            raise TypeError("detections must be Detection objects")
        object.__setattr__(self, "detections", detections)

    def best(self) -> Detection | None:
        """The highest-scoring detection (the first of equals), or None."""
        if not self.detections:
            return None
        return max(self.detections, key=lambda d: d.score)

    def pick(self, rule: str = "object") -> Detection | None:
        """The detection whose first grasp is executed when any object will do (:data:`PICK_RULES`).

        ``object``: :meth:`best`. ``joint``: of the detections with a grasp, the
        one with the highest ``score * grasp_scores[0]`` (the first of equals);
        None when no detection has a grasp. ValueError for an unknown rule.
        """
        if rule == "object":
            return self.best()
        if rule != "joint":
            raise ValueError(f"unknown pick rule {rule!r}; choose one of {', '.join(PICK_RULES)}")
        k = joint_pick([d.score for d in self.detections], [d.grasp_scores for d in self.detections])
        return None if k is None else self.detections[k]

    @property
    def top_grasp(self) -> np.ndarray | None:
        """(5,) the image's top-1 grasp (the first grasp of its best detection), or None."""
        best = self.best()
        return best.top_grasp if best is not None else None

    def to_json_dict(self) -> dict[str, Any]:
        """The image's entry in a predictions file."""
        return {"image": self.image_id, "detections": [d.to_json_dict() for d in self.detections]}


def joint_pick(scores: Sequence[float], grasp_scores: Sequence[np.ndarray]) -> int | None:
    """Index of the object with the highest ``scores[i] * grasp_scores[i][0]`` (the first of equals).

    scores: N detection scores; grasp_scores: N arrays (K_i,), best first.
    Objects without a grasp (K_i = 0) take no part; None when none has one.
    """
    joint = [float(s) * float(g[0]) if len(g) else -math.inf for s, g in zip(scores, grasp_scores)]
    if not joint or max(joint) == -math.inf:
        return None
    return int(np.argmax(joint))


def ground_truth_predictions(annotation: Annotation, with_objects: bool = True) -> ImagePredictions:
    """An image's ground truth written as predictions (a check of the scoring path).

    Each object becomes a detection with score 1, its own grasps (file order)
    with grasp score 1, and, when ``with_objects``, its class name and box;
    without, detections carry no label or box (single-object scoring).
    """
    detections = []
    for position, obj in enumerate(annotation.objects):
        grasps = annotation.grasps_of(position)
        detections.append(Detection(label=obj.name if with_objects else None, score=1.0,
                                    box=obj.box if with_objects else None, grasps=grasps,
                                    grasp_scores=np.ones(grasps.shape[0])))
    return ImagePredictions(annotation.image_id, detections)


def _as_list(preds: Mapping[str, ImagePredictions] | Iterable[ImagePredictions]) -> list[ImagePredictions]:
    items = list(preds.values()) if isinstance(preds, Mapping) else list(preds)
    seen: set[str] = set()
    for item in items:
        if item.image_id in seen:
            raise ValueError(f"image {item.image_id!r} appears twice")
        seen.add(item.image_id)
    return items


def to_json_dict(preds: Mapping[str, ImagePredictions] | Iterable[ImagePredictions],
                 made_by: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The whole predictions file as a JSON-ready dict (ValueError on a repeated image)."""
    head = {} if made_by is None else {"made_by": dict(made_by)}
    return {**head, "images": [p.to_json_dict() for p in _as_list(preds)]}


def write_predictions(path: str | Path,
                      preds: Mapping[str, ImagePredictions] | Iterable[ImagePredictions],
                      made_by: Mapping[str, Any] | None = None) -> None:
    """Write a predictions file atomically (one image per line, in the given order), ``made_by`` first."""
    images = [json.dumps(p.to_json_dict(), allow_nan=False) for p in _as_list(preds)]
    head = "" if made_by is None else '"made_by": ' + json.dumps(dict(made_by), allow_nan=False) + ",\n"
    body = "[\n" + ",\n".join(images) + "\n]" if images else "[]"
    atomic_write_text(path, "{" + head + '"images": ' + body + "}\n")


@dataclass(frozen=True)
class PredictionsFile:
    """A predictions file read and checked: its images (by id, in file order) and its ``made_by`` (None: absent)."""

    images: dict[str, ImagePredictions]
    made_by: dict[str, Any] | None


# ----------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------

class _Checker:
    """Type checks that raise one-line DataErrors naming the file and the place."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, message: str) -> DataError:
        return DataError(self.path, f"{where}: {message}" if where else message)

    def keys(self, value: Any, where: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, got {_type_name(value)}")
        for key in required:
            if key not in value:
                raise self.fail(where, f"missing key {key!r}")
        unknown = [k for k in value if k not in required and k not in optional]
        if unknown:
            raise self.fail(where, f"unknown key {unknown[0]!r}")
        return value

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {_type_name(value)}")
        number = _to_float(value)
        if not math.isfinite(number):
            raise self.fail(where, f"not a finite number ({value})")
        return number

    def array(self, value: Any, where: str) -> list:
        if not isinstance(value, list):
            raise self.fail(where, f"expected an array, got {_type_name(value)}")
        return value


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    return {bool: "true/false", str: "a string", list: "an array", dict: "an object",
            int: "a number", float: "a number"}.get(type(value), type(value).__name__)


_NUMBER_TYPES = frozenset((int, float))
_NO_BOX = (math.nan,) * 4
_GRASP_VALUES = operator.itemgetter(*_GRASP_KEYS)


def _to_float(value: int | float) -> float:
    """``float(value)``, or infinity for an integer too large for a float."""
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _fast_grasp_row(item: Any) -> tuple | None:
    """The 6 values of a well-formed grasp object, or None (then the slow check says what is wrong)."""
    if type(item) is not dict or len(item) != len(_GRASP_KEYS):
        return None
    try:
        row = _GRASP_VALUES(item)
    except KeyError:
        return None
    return row if _NUMBER_TYPES.issuperset(map(type, row)) else None


def _checked_grasp_row(check: _Checker, item: Any, where: str) -> tuple:
    grasp = check.keys(item, where, _GRASP_KEYS)
    return tuple(check.number(grasp[key], f"{where}.{key}") for key in _GRASP_KEYS)


def _read_box(check: _Checker, value: Any, where: str) -> list[float] | None:
    if value is None:
        return None
    items = check.array(value, where)
    if len(items) != 4:
        raise check.fail(where, f"expected 4 numbers [x1, y1, x2, y2], got {len(items)}")
    box = [check.number(v, f"{where}[{i}]") for i, v in enumerate(items)]
    if box[2] < box[0] or box[3] < box[1]:
        raise check.fail(where, f"needs x1 <= x2 and y1 <= y2, got {box}")
    return box


class _Collector:
    """Gathers a file's detections; grasp values are checked for all detections at once."""

    def __init__(self, check: _Checker) -> None:
        self.check = check
        self.where: list[str] = []
        self.fields: list[tuple[str | None, float, list[float] | None]] = []
        self.counts: list[int] = []
        self.rows: list[tuple] = []

    def add(self, value: Any, where: str) -> None:
        check = self.check
        det = check.keys(value, where, _DETECTION_REQUIRED, _DETECTION_OPTIONAL)
        label = det.get("label")
        if label is not None and not isinstance(label, str):
            raise check.fail(f"{where}.label", f"expected a string or null, got {_type_name(label)}")
        score = check.number(det["score"], f"{where}.score")
        box = _read_box(check, det.get("box"), f"{where}.box")
        items = check.array(det["grasps"], f"{where}.grasps")
        for j, item in enumerate(items):
            row = _fast_grasp_row(item)
            self.rows.append(row if row is not None else _checked_grasp_row(check, item, f"{where}.grasps[{j}]"))
        self.where.append(where)
        self.fields.append((label, score, box))
        self.counts.append(len(items))

    def _grasp_where(self, row: int, starts: np.ndarray) -> str:
        d = int(np.searchsorted(starts, row, side="right")) - 1
        return f"{self.where[d]}.grasps[{row - starts[d]}]"

    def _grasp_table(self, starts: np.ndarray) -> np.ndarray:
        """(G, 6) all grasp rows, checked: finite, w and h >= 0, best first within each detection."""
        try:
            table = np.array(self.rows, dtype=np.float64).reshape(-1, 6)
        except OverflowError:
            table = np.array([[_to_float(v) for v in row] for row in self.rows], dtype=np.float64)
        bad = ~np.isfinite(table)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise self.check.fail(f"{self._grasp_where(r, starts)}.{_GRASP_KEYS[c]}",
                                  f"not a finite number ({self.rows[r][c]})")
        negative = np.nonzero((table[:, 2:4] < 0).any(axis=1))[0]
        if negative.size:
            raise self.check.fail(self._grasp_where(negative[0], starts), "w and h must be >= 0")
        owner = np.repeat(np.arange(len(self.counts)), np.asarray(self.counts, dtype=np.int64))
        rises = (table[1:, 5] > table[:-1, 5]) & (owner[1:] == owner[:-1])
        if rises.any():
            r = int(np.nonzero(rises)[0][0]) + 1
            raise self.check.fail(self._grasp_where(r, starts), f"grasps must be best first, but score "
                                                                f"{table[r, 5]} follows {table[r - 1, 5]}")
        table[:, 4] = normalize_angle(table[:, 4])
        return table

    def detections(self) -> list[Detection]:
        """All detections gathered, in order; their arrays are read-only views of two tables."""
        starts = np.concatenate([[0], np.cumsum(self.counts, dtype=np.int64)])
        table = self._grasp_table(starts)
        boxes = np.array([_NO_BOX if box is None else box for _, _, box in self.fields]).reshape(-1, 4)
        table.flags.writeable = boxes.flags.writeable = False
        spans = zip(starts[:-1].tolist(), starts[1:].tolist())
        return [Detection._checked(label, score, None if box is None else boxes[d], table[a:b, :5], table[a:b, 5])
                for d, ((label, score, box), (a, b)) in enumerate(zip(self.fields, spans))]


def parse_predictions(data: Any, path: str | Path) -> dict[str, ImagePredictions]:
    """Validate decoded JSON ``data`` of the file ``path`` (used in messages)."""
    return parse_predictions_file(data, path).images


def parse_predictions_file(data: Any, path: str | Path) -> PredictionsFile:
    """:func:`parse_predictions` with the file's ``made_by`` (which must be an object if present)."""
    check = _Checker(Path(path))
    top = check.keys(data, "", ("images",), ("made_by",))
    made_by = top.get("made_by")
    if made_by is not None and not isinstance(made_by, dict):
        raise check.fail("made_by", f"expected an object, got {_type_name(made_by)}")
    collector = _Collector(check)
    first_at: dict[str, int] = {}
    n_detections: list[int] = []
    for i, item in enumerate(check.array(top["images"], "images")):
        where = f"images[{i}]"
        entry = check.keys(item, where, _IMAGE_KEYS)
        image_id = entry["image"]
        if not isinstance(image_id, str) or not image_id:
            raise check.fail(f"{where}.image", f"expected a non-empty string, got {_type_name(image_id)}")
        if image_id in first_at:
            raise check.fail(where, f"image {image_id!r} listed twice (first at images[{first_at[image_id]}])")
        first_at[image_id] = i
        detections = check.array(entry["detections"], f"{where}.detections")
        for k, det in enumerate(detections):
            collector.add(det, f"{where}.detections[{k}]")
        n_detections.append(len(detections))
    found = iter(collector.detections())
    images = {image_id: ImagePredictions(image_id, [next(found) for _ in range(n)])
              for image_id, n in zip(first_at, n_detections)}
    return PredictionsFile(images=images, made_by=made_by)


def read_predictions(path: str | Path) -> dict[str, ImagePredictions]:
    """Read and validate a predictions file; keys are image ids, in file order.

    Raises DataError (one line: file, place, problem) on anything that does
    not follow the format, including JSON that does not parse (with its line).
    """
    return read_predictions_file(path).images


def read_predictions_file(path: str | Path) -> PredictionsFile:
    """:func:`read_predictions` with the file's ``made_by``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read ({exc.__class__.__name__}: {exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(path, f"not valid JSON: {exc.msg} (column {exc.colno})", line=exc.lineno) from None
    return parse_predictions_file(data, path)

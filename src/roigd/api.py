"""The Python API: load a detector, run it on any picture, pick a grasp.

Usage::

    from roigd.api import Detector

    det = Detector.load()                  # the shipped default model, or Detector.load("run/best.pt")
    result = det("table.jpg")              # a path, a PIL image or a numpy array, any size
    for obj in result.objects:             # best-scored first
        print(obj.name, obj.score, obj.box, obj.grasps[0])
    choice = result.grasp_for("mug")       # the paper's rule; None when there is no mug
    any_choice = result.best_grasp()       # any object: the highest object score x grasp score
    result.draw().save("table-grasps.png")

    # with depth, the camera's intrinsics and its pose in the robot's frame (z up, the table top at z = 0):
    # each object's grasps whose fingers would come down on something last (roigd.robot.finger_room)
    from roigd.robot.finger_room import FingerRoom, SceneView
    from roigd.robot.pose import load_extrinsics, load_intrinsics

    view = SceneView.of_camera(depth, load_intrinsics("K.json").K, load_extrinsics("T.json"))
    result = FingerRoom().prefer_free_objects(det("table.jpg", depth=depth), view).result

Images: (H, W, 3) uint8 RGB, (H, W) uint8 grey, (H, W, 4) uint8 RGBA (alpha is
dropped), a PIL image of any mode, or a path Pillow reads. Depth: (H, W) float
z-depth in metres (NaN or <= 0 where missing), or a depth file (see
:func:`read_depth_file`); the model receives it as a 4th channel when its
input mode is ``rgd`` or ``rgbd``. Boxes ``x1, y1, x2, y2`` and grasps
``(x, y, w, h, theta)`` are in the input image's pixels (theta in degrees,
:mod:`roigd.geometry`'s convention).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from roigd.data.io import check_same_size, read_depth_png_mm, read_depth_tiff, read_rgb
from roigd.data.torch_dataset import AGNOSTIC_NAME, LabelMap, compose_input
from roigd.errors import DataError, UsageError
from roigd.evaluation.predictions import Detection, ImagePredictions, joint_pick
from roigd.model.fold import fold_frozen_batch_norm
from roigd.model.inference_options import InferenceOptions
from roigd.train.checkpoint import LoadedModel, load_model
from roigd.train.evaluate import resolve_checkpoint, to_image_predictions

GRASP_SCORE_THRESHOLD = 0.5
"""The paper's grasp-score threshold for choosing a grasp (Zhang et al. 2019, Sec. IV)."""

ANY_TARGET = "any"
"""``roigd predict --target any``: any object will do (:meth:`DetectionResult.best_grasp`)."""

GRASP_RULES = ("centre", "score")
"""How :meth:`DetectionResult.grasp_for` picks among the grasps above the threshold:
``centre`` (the paper's: closest to the object's box centre) or ``score`` (the best-scored)."""


def check_class_name(name: str, class_names: tuple[str, ...], option: str | None = None) -> None:
    """Raise UsageError, listing the known classes, unless ``name`` is one of ``class_names``.

    option: the command-line option that gave ``name``, named first in the message.
    """
    if name not in class_names:
        where = f"{option}: " if option else ""
        raise UsageError(f"{where}unknown class {name!r}; this model knows: {', '.join(class_names)}")

ImageInput = np.ndarray | Image.Image | str | Path


@dataclass(frozen=True, eq=False)
class DetectedObject:
    """One detected object and its own grasps.

    name: class name (None for a class-agnostic model).
    score: detection confidence in [0, 1].
    box: (4,) ``x1, y1, x2, y2`` pixels (the whole image for a class-agnostic model).
    grasps: (K, 5) ``(x, y, w, h, theta)`` pixels and degrees, best first.
    grasp_scores: (K,) confidences, never increasing.
    """

    name: str | None
    score: float
    box: np.ndarray
    grasps: np.ndarray
    grasp_scores: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """(2,) the box centre ``(x, y)`` in pixels."""
        return np.array([(self.box[0] + self.box[2]) / 2.0, (self.box[1] + self.box[3]) / 2.0])


@dataclass(frozen=True, eq=False)
class GraspChoice:
    """The grasp :meth:`DetectionResult.grasp_for` (or :meth:`~DetectionResult.best_grasp`) chose.

    obj: the object it belongs to. grasp: (5,) pixels and degrees. score: its confidence.
    above_threshold: False when no grasp of the object passed ``min_score``
        and the best-scored one was taken instead (``fallback=True``; for
        ``best_grasp``: the grasp's score is not above 0.5).
    """

    obj: DetectedObject
    grasp: np.ndarray
    score: float
    above_threshold: bool = True


@dataclass(frozen=True, eq=False)
class DetectionResult:
    """What a :class:`Detector` found in one image.

    objects: detections, best-scored first.
    image: (H, W, 3) uint8 the RGB image the model saw (for drawing).
    depth: (H, W) float32 metres or None.
    class_names: the classes the model knows.
    """

    objects: list[DetectedObject]
    image: np.ndarray
    depth: np.ndarray | None
    class_names: tuple[str, ...]

    def objects_named(self, name: str) -> list[DetectedObject]:
        """The detected objects of class ``name``, best-scored first (class-agnostic ones are ``AGNOSTIC_NAME``)."""
        return [o for o in self.objects if (o.name or AGNOSTIC_NAME) == name]

    def grasp_for(self, name: str, min_score: float = GRASP_SCORE_THRESHOLD,
                  fallback: bool = False, rule: str = "centre",
                  min_object_score: float = 0.0) -> GraspChoice | None:
        """The grasp to execute on the object of class ``name``, chosen as the paper does.

        Of the best-scored object of that class, among its grasps with score
        > ``min_score``, the one whose centre is closest to the object's box
        centre (``rule="centre"``, the paper's), or the best-scored one
        (``rule="score"``: the box centre of a long object such as a knife
        can lie where it cannot be held). Returns None when no object of that class was detected or it
        has no grasp above ``min_score`` (normal outcomes for a robot, which
        then looks again); raises UsageError for a class the model does not know.

        ``fallback=True`` takes the object's best-scored grasp when none passes
        ``min_score`` (``above_threshold`` is then False). A model trained with
        3:1 hard-negative mining and little data scores its grasps near the
        mined base rate (0.25) even when it ranks them well, so the paper's
        0.5 assumes a confident, well-trained classifier.

        ``min_object_score`` (0-1) leaves out detections scored below it, as
        if they had not been made (``roigd predict --min-score``).
        """
        check_class_name(name, self.class_names)
        if rule not in GRASP_RULES:
            raise UsageError(f"unknown grasp rule {rule!r}; choose one of {', '.join(GRASP_RULES)}")
        candidates = [o for o in self.objects_named(name) if o.score >= min_object_score]
        if not candidates:
            return None
        obj = candidates[0]
        keep = obj.grasp_scores > min_score
        if not keep.any():
            if not fallback or obj.grasps.shape[0] == 0:
                return None
            return GraspChoice(obj=obj, grasp=obj.grasps[0].copy(), score=float(obj.grasp_scores[0]),
                               above_threshold=False)
        grasps, scores = obj.grasps[keep], obj.grasp_scores[keep]
        if rule == "score":
            k = int(np.argmax(scores))
        else:
            k = int(np.argmin(np.hypot(grasps[:, 0] - obj.centre[0], grasps[:, 1] - obj.centre[1])))
        return GraspChoice(obj=obj, grasp=grasps[k].copy(), score=float(scores[k]))

    def best_grasp(self, min_object_score: float = 0.0) -> GraspChoice | None:
        """The grasp to execute when any object will do: the highest object score x grasp score.

        Of the objects scoring ``min_object_score`` or more, the one whose score
        times its best grasp's score is highest, and that grasp (with ROI-GD's
        calibrated scores: the chance that the object is there times the chance
        that the grasp is right by the rectangle metric). ``above_threshold``
        says whether that grasp scores above the paper's 0.5. None when no such
        object has a grasp. On 300 held-out high-overlap scenes the grasp so
        chosen lifted its object in simulation far more often than the
        best-scored object's best grasp (docs/experiments.md, "Picking any object").
        """
        candidates = [o for o in self.objects if o.score >= min_object_score]
        k = joint_pick([o.score for o in candidates], [o.grasp_scores for o in candidates])
        if k is None:
            return None
        obj = candidates[k]
        score = float(obj.grasp_scores[0])
        return GraspChoice(obj=obj, grasp=obj.grasps[0].copy(), score=score,
                           above_threshold=score > GRASP_SCORE_THRESHOLD)

    def draw(self, grasps_per_object: int = 1, min_score: float = 0.0) -> Image.Image:
        """The image with each object's box, ``name score`` label and its best grasps drawn.

        Objects scoring below ``min_score`` are left out.
        """
        from roigd.viz import DrawnObject, draw_objects

        drawn = [DrawnObject(box=o.box, label=f"{o.name or 'object'} {o.score:.2f}",
                             grasps=o.grasps[:grasps_per_object])
                 for o in self.objects if o.score >= min_score]
        return draw_objects(self.image, drawn)

    def to_predictions(self, image_id: str) -> ImagePredictions:
        """The predictions-file record of this result (see :mod:`roigd.evaluation.predictions`)."""
        return ImagePredictions(image_id=image_id, detections=[
            Detection(label=o.name, score=o.score, box=None if o.name is None else o.box, grasps=o.grasps,
                      grasp_scores=o.grasp_scores) for o in self.objects])


def as_rgb(image: ImageInput) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an array, a PIL image or a path (see the module docstring)."""
    if isinstance(image, (str, Path)):
        rgb = read_rgb(image)
    elif isinstance(image, Image.Image):
        rgb = np.asarray(image.convert("RGB"), dtype=np.uint8).copy()
    elif isinstance(image, np.ndarray):
        rgb = _rgb_from_array(image)
    else:
        raise UsageError(f"an image must be a numpy array, a PIL image or a path, got {type(image).__name__}")
    if rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise UsageError(f"empty image of size {rgb.shape[1]}x{rgb.shape[0]}")
    return rgb


def _rgb_from_array(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8:
        raise UsageError(f"image arrays must be uint8 (0-255), got {image.dtype}; "
                         "scale floats with (image * 255).astype(np.uint8)")
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] in (1, 3, 4):
        channels = image[..., :3] if image.shape[2] != 1 else np.repeat(image, 3, axis=2)
        return np.ascontiguousarray(channels)
    raise UsageError(f"image array must be (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")


def read_depth_file(path: str | Path) -> np.ndarray:
    """(H, W) float32 metres (NaN missing) from a float TIFF (metres), a uint16 PNG
    (millimetres, 0 missing) or a ``.npy`` array (metres)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        return read_depth_tiff(path)
    if suffix == ".png":
        return read_depth_png_mm(path)
    if suffix == ".npy":
        if not path.is_file():
            raise DataError(path, "no such file")
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(path, f"cannot read depth array ({exc})") from None
        if depth.ndim != 2 or depth.dtype.kind != "f":
            raise DataError(path, f"depth must be a 2-D float array in metres, got {depth.dtype} {depth.shape}")
        return depth.astype(np.float32)
    raise DataError(path, f"unknown depth file type {suffix!r} (use .tiff metres, .png millimetres or .npy metres)")


def as_depth(depth: np.ndarray | str | Path, rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres, NaN where missing, checked against the image's size."""
    source = depth if isinstance(depth, (str, Path)) else "<depth>"
    array = read_depth_file(depth) if isinstance(depth, (str, Path)) else np.asarray(depth)
    if array.ndim != 2 or array.dtype.kind != "f":
        raise DataError(source, f"depth must be a 2-D float array of metres (convert millimetres first), "
                                f"got {array.dtype} {array.shape}")
    check_same_size(rgb, array, source)
    out = array.astype(np.float32)
    out[~np.isfinite(out) | (out <= 0)] = np.nan
    return out


def _objects(predictions: ImagePredictions, size: tuple[int, int]) -> list[DetectedObject]:
    whole = np.array([0.0, 0.0, size[1] - 1.0, size[0] - 1.0])
    return [DetectedObject(name=d.label, score=float(d.score), box=whole if d.box is None else d.box,
                           grasps=d.grasps, grasp_scores=d.grasp_scores) for d in predictions.detections]


class Detector:
    """A trained network ready to run on pictures (see the module docstring)."""

    def __init__(self, loaded: LoadedModel, device: str | torch.device = "cpu") -> None:
        self.loaded = loaded
        self.device = torch.device(device)
        loaded.model.to(self.device).eval()

    @classmethod
    def load(cls, path: str | Path | None = None, device: str | torch.device = "cpu",
             min_grasp_height: float | None = None, fold_batch_norm: bool = False,
             test_flips: tuple[str, ...] | None = None,
             box_test_flips: tuple[str, ...] | None = None, test_rois: int | None = None,
             grasp_roi: str | None = None) -> "Detector":
        """Load a checkpoint (None: the shipped default model; UsageError if not installed).

        min_grasp_height: metres; pass over grasps whose centre lies less than
        this above the table (the reach check, :mod:`roigd.model.reach`; the
        detector then needs a depth image). None: the checkpoint's setting.
        fold_batch_norm: fold the backbone's frozen batch norm into its
            convolutions (:mod:`roigd.model.fold`): the same detections (to
            about 1e-4 px), a faster network on a CPU; off by default.
        test_flips: average the grasp head over the image and these mirror
            images of it (some of ``"h"``, ``"v"``, ``"hv"``;
            :mod:`roigd.model.test_flips`); None: the checkpoint's setting (off).
        box_test_flips: the same for the object head (class scores and boxes).
        test_rois: rank each object's grasps by the grasp head's class scores
            over this many ROIs of it (:mod:`roigd.model.roi_votes`; ROI-GD);
            None: the checkpoint's setting (1, off).
        grasp_roi: the ROI the grasp head sees, ``"proposal"`` (the paper) or
            ``"box"`` (the detection's refined box; ROI-GD); None: the
            checkpoint's setting (``"proposal"``).
        """
        options = InferenceOptions(min_grasp_height=min_grasp_height, test_flips=test_flips,
                                   box_test_flips=box_test_flips, test_rois=test_rois, grasp_roi=grasp_roi)
        loaded = load_model(resolve_checkpoint(path), device=device, changes=options.changes())
        if fold_batch_norm:
            fold_frozen_batch_norm(loaded.model)
        return cls(loaded, device=device)

    @property
    def label_map(self) -> LabelMap:
        return self.loaded.label_map

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.loaded.label_map.names

    @property
    def needs_depth(self) -> bool:
        """True when the model's input mode (``rgd``, ``rgbd``) or its reach check uses depth."""
        return self.loaded.config.needs_depth

    @torch.no_grad()
    def __call__(self, image: ImageInput, depth: np.ndarray | str | Path | None = None) -> DetectionResult:
        """Detect objects and their grasps in one image (depth: see the module docstring)."""
        rgb = as_rgb(image)
        metres = None if depth is None else as_depth(depth, rgb)
        mode = self.loaded.config.input_mode
        if self.needs_depth and metres is None:
            raise UsageError(f"this model's {self.loaded.config.depth_use}: it needs a depth image "
                             "(depth=... in Python, --depth on the command line)")
        tensor = compose_input(rgb, metres, mode, keep_depth=self.needs_depth).to(self.device)
        output = self.loaded.model([tensor])[0]
        predictions = to_image_predictions(output, "image", self.label_map)
        return DetectionResult(objects=_objects(predictions, rgb.shape[:2]), image=rgb, depth=metres,
                               class_names=self.class_names)

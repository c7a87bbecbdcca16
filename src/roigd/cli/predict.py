"""``roigd predict``: objects and their grasps in pictures, drawn and as JSON (with 3-D poses).

Files: with ``--out DIR``, ``DIR/<stem>.png`` per image (boxes, labels and
each object's best grasp) and ``DIR/predictions.json`` (the predictions file
of ``docs/formats.md``, image ids = file stems, readable by ``roigd score``).

``--json`` prints one object: ``{"images": [...], "poses": {...}}``, where
``images`` is exactly the predictions file's list and ``poses`` (present,
possibly empty, only with ``--depth`` and ``--intrinsics``) maps each image id
to a list parallel to its detections, each a list parallel to that
detection's grasps of ``{"position": [x, y, z] (m), "approach": [3],
"closing": [3], "width": m, "jaw": m, "matrix": 4x4}`` in the camera frame
(x right, y down, z forward), or with ``--extrinsics`` in the robot frame it
gives, or null where the rectangle holds no valid depth. With
``--max-blockage`` (and depth, intrinsics and extrinsics) the finger-room
check of :mod:`roigd.robot.finger_room` first puts each object's grasps whose
fingers would come down on something last (score 0), and each pose also
holds ``"blockage"``: metres the highest surface inside either finger's
footprint rises above the finger tips' target (null: nothing seen there).
With ``--target CLASS`` it also holds ``"targets"``: for each image id, null
when no object of that class scored ``--min-score`` or more, else the grasp a robot asked for that
class would execute (:meth:`roigd.api.DetectionResult.grasp_for`, the paper's
rule with ``fallback=True``): ``{"class", "detection" (index into the image's
detections), "object_score", "grasp": [x, y, w, h, theta], "score",
"above_threshold"}``, with depth and intrinsics also ``"pose"`` (as above, or
null). ``--target any`` asks for any object: the grasp of the highest object
score x grasp score (:meth:`roigd.api.DetectionResult.best_grasp`), ``"class"``
then naming the object chosen.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from roigd.cli.args import (
    add_checkpoint_arg,
    add_finger_room_args,
    add_grasp_roi_args,
    add_reach_arg,
    add_test_flips_arg,
    inference_options,
)
from roigd.cli.output import emit_json, format_table
from roigd.errors import UsageError

if TYPE_CHECKING:
    from roigd.api import DetectionResult
    from roigd.robot.pose import Intrinsics


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "predict", help="detect objects and their grasps in pictures",
        description="Run a trained network on pictures: draw each object's box and best grasp, write the "
                    "predictions JSON, and with depth and camera intrinsics add 3-D grasp poses.")
    parser.add_argument("images", nargs="+", type=Path, metavar="IMAGE", help="picture files (any size)")
    parser.add_argument("--depth", nargs="+", type=Path, metavar="D",
                        help="one depth file per image (.tiff metres, .png millimetres or .npy metres)")
    parser.add_argument("--intrinsics", type=Path, metavar="K.json",
                        help='camera intrinsics {"fx","fy","cx","cy","width","height"} or {"K","width","height"}')
    parser.add_argument("--extrinsics", type=Path, metavar="T.json",
                        help='camera pose in a robot frame {"cam_to_world": 4x4} (metres; the robot frame\'s z up, '
                             'the table top at z = 0): poses in that frame instead of the camera\'s')
    add_finger_room_args(parser, "--depth, --intrinsics and --extrinsics")
    add_checkpoint_arg(parser)
    parser.add_argument("--out", type=Path, metavar="DIR", help="write DIR/<stem>.png and DIR/predictions.json")
    parser.add_argument("--min-score", type=float, default=0.3, help="objects drawn and listed from this score (0.3)")
    parser.add_argument("--target", metavar="CLASS",
                        help="also report the grasp to execute on the best-scored object of this class "
                             "scoring at least --min-score (the paper's choice: of its grasps scoring > 0.5, "
                             "the one closest to its box centre); 'any': on whichever object scoring at least "
                             "--min-score has the highest object score x grasp score")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device (default: cpu)")
    add_reach_arg(parser)
    add_test_flips_arg(parser)
    add_grasp_roi_args(parser)
    parser.add_argument("--fold-bn", action="store_true",
                        help="fold the backbone's frozen batch norm into its convolutions: the same detections, "
                             "a faster network on a CPU (about a third off the default model's time here)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    stems = [p.stem for p in args.images]
    if len(set(stems)) != len(stems):
        raise UsageError("two images share a file name stem; their outputs would collide")
    if args.depth is not None and len(args.depth) != len(args.images):
        raise UsageError(f"--depth needs one file per image: {len(args.images)} images, {len(args.depth)} depth files")
    if args.intrinsics is not None and args.depth is None:
        raise UsageError("--intrinsics needs --depth (poses come from depth)")
    if args.min_grasp_height is not None and args.depth is None:
        raise UsageError("--min-grasp-height needs --depth (grasp heights come from depth)")
    if args.extrinsics is not None and args.intrinsics is None:
        raise UsageError("--extrinsics needs --intrinsics and --depth (poses come from depth)")
    if args.max_blockage is not None and args.extrinsics is None:
        raise UsageError("--max-blockage needs --depth, --intrinsics and --extrinsics (the check keeps the "
                         "finger tips above the table top, z = 0 of the robot frame)")


def run(args: argparse.Namespace) -> int:
    from roigd.api import ANY_TARGET, Detector, as_depth, as_rgb, check_class_name
    from roigd.evaluation.predictions import to_json_dict, write_predictions
    from roigd.robot.finger_room import SceneView, asked_finger_room
    from roigd.robot.pose import load_extrinsics, load_intrinsics, result_poses
    from roigd.train.evaluate import grasp_checks, made_by
    from roigd.viz import save_png

    _check_args(args)
    intrinsics = load_intrinsics(args.intrinsics) if args.intrinsics is not None else None
    cam_to_world = load_extrinsics(args.extrinsics) if args.extrinsics is not None else None
    room = asked_finger_room(args.max_blockage, args.opening_margin)
    detector = Detector.load(args.checkpoint, device=args.device, fold_batch_norm=args.fold_bn,
                             **asdict(inference_options(args)))
    if args.target not in (None, ANY_TARGET):  # before any image is read: grasp_for would say so on the first
        check_class_name(args.target, detector.class_names, "--target")
    if args.target == ANY_TARGET and ANY_TARGET in detector.class_names:
        raise UsageError(f"this model has a class named {ANY_TARGET!r}: --target {ANY_TARGET} would be ambiguous")
    predictions, poses, targets, tables = [], {}, {}, []
    for k, path in enumerate(args.images):
        rgb = as_rgb(path)
        depth = as_depth(args.depth[k], rgb) if args.depth is not None else None
        if intrinsics is not None:
            intrinsics.check_fits(rgb.shape, args.intrinsics)
        result = detector(rgb, depth=depth)
        if room is not None:
            checked = room.prefer_free_objects(result, SceneView.of_camera(depth, intrinsics.K, cam_to_world))
            result = checked.result
        predictions.append(result.to_predictions(path.stem))
        if intrinsics is not None:
            poses[path.stem] = result_poses(result.objects, depth, intrinsics, cam_to_world, source=args.depth[k])
            if room is not None:
                add_blockages(poses[path.stem], checked.blockages)
        if args.target is not None:
            targets[path.stem] = target_record(result, args.target, args.min_score,
                                               depth if intrinsics is not None else None, intrinsics,
                                               None if args.depth is None else args.depth[k], cam_to_world)
        if args.out is not None:
            save_png(args.out / f"{path.stem}.png", result.draw(min_score=args.min_score))
        tables.append((path, object_rows(result, poses.get(path.stem), args.min_score, room is not None)))
    record = made_by("roigd predict", detector.loaded, grasp_checks(detector.loaded.config, room))
    if args.out is not None:
        write_predictions(args.out / "predictions.json", predictions, record)
    if args.json:
        out = to_json_dict(predictions, record)
        if intrinsics is not None:
            out["poses"] = poses
        if args.target is not None:
            out["targets"] = targets
        emit_json(out)
        return 0
    for path, (headers, rows) in tables:
        print(f"{path}: {len(rows)} objects with score >= {args.min_score}")
        if rows:
            print(format_table(headers, rows))
        if args.target is not None:
            print(target_line(args.target, targets[path.stem]))
    return 0


def add_blockages(poses: list[list[dict | None]], blockages: list[np.ndarray]) -> None:
    """Write each grasp's finger-room ``blockage`` (metres; None where nothing was seen) into its pose dict
    (``blockages``: per object (G,), parallel to ``poses``)."""
    for object_poses, object_blockages in zip(poses, blockages):
        for pose, blockage in zip(object_poses, object_blockages):
            if pose is not None:
                pose["blockage"] = float(blockage) if np.isfinite(blockage) else None


def target_record(result: DetectionResult, name: str, min_score: float, depth: np.ndarray | None,
                  intrinsics: Intrinsics | None, source: Path | None,
                  cam_to_world: np.ndarray | None = None) -> dict | None:
    """The ``targets`` entry of one image (see the module docstring); None when no ``name`` scored ``min_score``.

    name: a class, or ``"any"`` (:meth:`roigd.api.DetectionResult.best_grasp`).
    depth, intrinsics: both or neither; with them the chosen grasp's pose is added (in the frame of
    ``cam_to_world``, the camera's when None).
    """
    from roigd.api import ANY_TARGET
    from roigd.data.torch_dataset import AGNOSTIC_NAME
    from roigd.robot.pose import grasp_pose_dict

    if name == ANY_TARGET:
        choice = result.best_grasp(min_object_score=min_score)
    else:
        choice = result.grasp_for(name, fallback=True, min_object_score=min_score)
    if choice is None:
        return None
    record = {"class": choice.obj.name or AGNOSTIC_NAME,
              "detection": next(i for i, o in enumerate(result.objects) if o is choice.obj),
              "object_score": float(choice.obj.score), "grasp": [float(v) for v in choice.grasp],
              "score": choice.score, "above_threshold": choice.above_threshold}
    if intrinsics is not None:
        record["pose"] = grasp_pose_dict(choice.grasp, depth, intrinsics, cam_to_world, source=source)
    return record


def target_line(name: str, record: dict | None) -> str:
    """One line for people: the grasp chosen for class ``name`` (pixels, degrees; metres with a pose)."""
    if record is None:
        return f"target {name}: not found"
    chosen = f" ({record['class']})" if record["class"] != name else ""
    line = (f"target {name}: detection {record['detection']}{chosen} (score {record['object_score']:.2f}), "
            f"grasp x y w h theta {_spaced(record['grasp'], 1)} (score {record['score']:.2f}"
            f"{'' if record['above_threshold'] else ', none above 0.5: best-scored taken'})")
    pose = record.get("pose")
    if pose is not None:
        line += f", point {_spaced(pose['position'], 3)} m, opening {pose['width']:.3f} m"
    elif "pose" in record:
        line += ", no valid depth in the rectangle"
    return line


def object_rows(result, poses: list | None, min_score: float,
                blockage: bool = False) -> tuple[list[str], list[tuple]]:
    """A table of objects and their best grasps (and its 3-D pose where known; with ``blockage`` the
    finger-room check's blockage of that grasp, metres, from the poses)."""
    headers = ["object", "score", "box x1 y1 x2 y2", "best grasp x y w h theta", "grasp score"]
    if poses is not None:
        headers += ["grasp point (m)", "opening (m)"] + (["blockage (m)"] if blockage else [])
    rows = []
    for k, obj in enumerate(result.objects):
        if obj.score < min_score:
            continue
        grasp = _spaced(obj.grasps[0], 1) if len(obj.grasps) else "-"
        row = [obj.name or "object", obj.score, _spaced(obj.box, 0), grasp,
               float(obj.grasp_scores[0]) if len(obj.grasps) else float("nan")]
        if poses is not None:
            pose = poses[k][0] if poses[k] else None
            row += [_spaced(pose["position"], 3) if pose else "-",
                    pose["width"] if pose else float("nan")]
            if blockage:
                row.append("-" if pose is None or pose["blockage"] is None else f"{pose['blockage']:.3f}")
        rows.append(tuple(row))
    return headers, rows


def _spaced(values: Iterable[float], digits: int) -> str:
    """``values`` (numbers) written with ``digits`` decimals, separated by spaces."""
    return " ".join(f"{v:.{digits}f}" for v in values)

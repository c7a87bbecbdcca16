"""``roigd bench``: milliseconds per image of ROI-GD, Faster R-CNN, FCGN and the cascade."""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from roigd.cli.args import add_grasp_roi_args, add_test_flips_arg, inference_options
from roigd.cli.output import emit_json, format_table, roi_votes_text
from roigd.errors import UsageError
from roigd.model.config import BACKBONES, NORM_LAYERS, OBJECT_HEADS
from roigd.model.inference_options import InferenceOptions
from roigd.train.presets import PRESETS, get_preset

if TYPE_CHECKING:
    from roigd.model.bench import BenchResult


def register(subparsers) -> None:
    """Add the ``bench`` subcommand."""
    parser = subparsers.add_parser(
        "bench", help="time ROI-GD, Faster R-CNN, FCGN and the cascade on one input",
        description="Time the four networks (random weights, one model config: same backbone, object head "
                    "and proposals) on one random image; print milliseconds per image and the ratios.")
    parser.add_argument("--size", default="640x480", help="input size WxH in pixels (default 640x480)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="start from a training preset's model config (default: ResNet-18, light "
                             "object head, 100 proposals, no resizing)")
    parser.add_argument("--backbone", choices=BACKBONES, default=None)
    parser.add_argument("--object-head", choices=OBJECT_HEADS, default=None,
                        help="object head of the detector in ROI-GD and the cascade")
    parser.add_argument("--proposals", type=int, default=None, help="RPN proposals kept at test time")
    parser.add_argument("--grasp-channels", type=int, default=None,
                        help="width of the grasp head in ROI-GD and FCGN (FCGN's: see --fcgn-grasp-channels)")
    parser.add_argument("--fcgn-grasp-channels", type=int, default=None,
                        help="width of FCGN's grasp head (alone and in the cascade) where it differs from "
                             "ROI-GD's (default: --grasp-channels)")
    parser.add_argument("--grasp-fine", action="store_true",
                        help="ROI-GD's grasp head also sees the stride-8 features, as the shipped model's does "
                             "(the other networks have no such branch)")
    parser.add_argument("--grasp-finer", action="store_true",
                        help="ROI-GD's grasp head also sees the stride-4 features (with or without --grasp-fine)")
    parser.add_argument("--grasp-grid", type=int, default=None, metavar="N",
                        help="ROI-GD's grasp head on an N x N grid of each ROI (default: the object head's)")
    parser.add_argument("--norm", choices=NORM_LAYERS, default=None, help="normalisation layers")
    parser.add_argument("--min-size", type=int, default=None, help="resize the shorter side to this")
    parser.add_argument("--max-size", type=int, default=None, help="longest side after resizing")
    parser.add_argument("--objects", type=int, default=10,
                        help="detections kept per image, i.e. ROIs the grasp head runs on (default 10)")
    parser.add_argument("--runs", type=int, default=5, help="timed runs per model (median reported)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fold-bn", action="store_true",
                        help="fold frozen batch norm into the convolutions before it in all four networks (and "
                             "in --detector), as `roigd predict --fold-bn` does")
    parser.add_argument("--detector", action="store_true",
                        help="also time roigd.Detector end to end (real weights: the default model or "
                             "--checkpoint; pre- and post-processing included) on --image or the random input")
    parser.add_argument("--checkpoint", type=Path, help="checkpoint for --detector (default: the shipped model)")
    parser.add_argument("--image", type=Path, help="image for --detector (default: the random input of --size)")
    add_test_flips_arg(parser, " (with --detector)")
    add_grasp_roi_args(parser, ", with --detector")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480) (width, height); UsageError otherwise."""
    parts = text.lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise UsageError(f"--size must look like 640x480 (WxH), got {text!r}") from None
    if width < 32 or height < 32:
        raise UsageError(f"--size must be at least 32x32, got {text!r}")
    return width, height


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print a table (or JSON)."""
    from roigd.model.bench import BenchSettings, run_benchmark

    width, height = parse_size(args.size)
    if not args.detector and (args.test_flips is not None or args.box_test_flips is not None
                              or args.test_rois is not None or args.grasp_roi is not None):
        raise UsageError("--test-flips, --box-test-flips, --test-rois and --grasp-roi time the real detector: "
                         "add --detector")
    for name in ("proposals", "objects", "runs", "threads", "min_size", "max_size", "grasp_channels",
                 "fcgn_grasp_channels", "grasp_grid"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1")
    settings = BenchSettings(width=width, height=height,
                             base=get_preset(args.preset).model if args.preset else None,
                             backbone=args.backbone, object_head=args.object_head, proposals=args.proposals,
                             grasp_channels=args.grasp_channels,
                             fcgn_grasp_channels=args.fcgn_grasp_channels, grasp_fine=args.grasp_fine,
                             grasp_finer=args.grasp_finer, grasp_grid=args.grasp_grid,
                             norm_layer=args.norm,
                             min_size=args.min_size, max_size=args.max_size, objects=args.objects,
                             runs=args.runs, threads=args.threads, seed=args.seed,
                             fold_batch_norm=args.fold_bn)
    with tqdm(total=settings.warmup + settings.runs, desc="bench rounds", file=sys.stderr) as bar:
        result = run_benchmark(settings, progress=bar.update)
    detector = _time_detector(args, settings) if args.detector else None
    if args.json:
        emit_json({**result.to_dict(), **({"detector": detector} if detector else {})})
    else:
        print(_report(result))
        if detector:
            print("\n" + _detector_report(detector))
    return 0


def _time_detector(args: argparse.Namespace, settings) -> dict:
    """``roigd.Detector`` timings on ``--image`` (or the random input), as a JSON-able dict."""
    from roigd.api import Detector
    from roigd.model.bench import time_detector
    from roigd.train.evaluate import resolve_checkpoint

    checkpoint = resolve_checkpoint(args.checkpoint)
    detector = Detector.load(checkpoint, fold_batch_norm=settings.fold_batch_norm, **asdict(inference_options(args)))
    if args.image is not None:
        from roigd.data.io import read_rgb

        image = read_rgb(args.image)
    else:
        image = settings.random_image()
    timing = time_detector(detector, image, runs=settings.runs, warmup=settings.warmup, threads=settings.threads)
    inference = InferenceOptions.in_use(detector.loaded.config).to_dict()
    return {"checkpoint": str(checkpoint), "image": str(args.image) if args.image else "random", **inference, **timing}


def _detector_report(detector: dict) -> str:
    rows = [["Detector (real weights)", detector["ms"], detector["min_ms"], 1000.0 / detector["ms"],
             detector["objects"]]]
    return (format_table(["call", "ms/image (median)", "ms/image (min)", "images/s", "objects found"], rows)
            + f"\n{detector['size']} image ({detector['image']}), {detector['checkpoint']}, test-time flips of the "
            f"grasps {','.join(detector['test_flips']) or 'off'}, of the objects "
            f"{','.join(detector['box_test_flips']) or 'off'}, ROI votes {roi_votes_text(detector['test_rois'])}, "
            f"grasp ROI {detector['grasp_roi']}")


def _fcgn_width(info: dict) -> str:
    """``" (FCGN 128)"`` where FCGN's grasp head width differs from ROI-GD's, else ``""``."""
    fcgn = info["fcgn_grasp_head_channels"]
    return "" if fcgn == info["grasp_head_channels"] else f" (FCGN {fcgn or 'C4'})"


def _report(result: BenchResult) -> str:
    rows = [[kind, ms, result.min_ms[kind], result.cpu_ms[kind], result.gflops[kind], 1000.0 / ms]
            for kind, ms in result.ms.items()]
    info = result.to_dict()
    lines = [format_table(["model", "ms/image (median)", "ms/image (min)", "CPU ms/image", "GFLOP", "images/s"],
                          rows), "",
             format_table(["ratio", "value"], [[k, v] for k, v in result.ratios.items()]), "",
             f"{info['size']} input (network {info['network_input']}), {info['backbone']}, "
             f"{info['object_head']} object head, {info['proposals']} proposals, grasp head width "
             f"{info['grasp_head_channels'] or 'C4'}{_fcgn_width(info)}"
             + (", ROI-GD's with the stride-8 branch" if info["grasp_fine"] else "")
             + (", ROI-GD's with the stride-4 branch" if info["grasp_finer"] else "")
             + (f", ROI-GD's on a {info['grasp_grid']} x {info['grasp_grid']} grid" if info["grasp_grid"] else "")
             + f", {info['norm_layer']}; "
             f"grasp head on {result.grasp_rois} kept ROIs; {info['threads']} threads, median of {info['runs']} runs"
             + ("; frozen batch norm folded" if info["fold_batch_norm"] else "")]
    return "\n".join(lines)

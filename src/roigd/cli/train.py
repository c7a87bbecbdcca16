"""``roigd train``: train ROI-GD or a baseline on a data set (also under torchrun)."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.args import add_data_args, parse_test_flips
from roigd.cli.output import emit_json, format_table
from roigd.model.config import BACKBONES, DEPTH_ENCODINGS, INPUT_MODES, MODEL_KINDS
from roigd.train.config import TRAIN_ONLY
from roigd.train.presets import PRESETS

_TRAIN_FIELDS = {"steps": "steps", "epochs": "epochs", "batch_size": "batch_size", "micro_batch": "micro_batch",
                 "lr": "lr", "seed": "seed", "workers": "workers", "val_every": "val_every",
                 "val_max_images": "val_max_images", "checkpoint_every": "checkpoint_every",
                 "log_every": "log_every", "warmup_steps": "warmup_steps", "train_only": "train_only",
                 "average_from": "average_from", "branch_lr_factor": "branch_lr_factor"}
_MODEL_FIELDS = {"backbone": "backbone", "input_mode": "input_mode", "depth_encoding": "depth_encoding",
                 "min_size": "min_size", "max_size": "max_size", "grasp_rank_weight": "grasp_rank_weight",
                 "rpn_anchor_sizes": "rpn_anchor_sizes", "grasp_anchor_size": "grasp_anchor_size",
                 "grasp_head_channels": "grasp_head_channels", "grasp_distill_weight": "grasp_distill_weight",
                 "grasp_distill_flips": "grasp_distill_flips", "grasp_depth": "grasp_depth",
                 "grasp_fine": "grasp_fine", "grasp_finer": "grasp_finer",
                 "grasp_grid": "grasp_grid"}


def _anchor_sizes(text: str) -> tuple[int, ...]:
    """``--rpn-anchor-sizes`` ``48,96,192,384`` -> ``(48, 96, 192, 384)``: positive whole pixels."""
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not comma-separated whole pixels: {text!r}") from None
    if any(size <= 0 for size in sizes):
        raise argparse.ArgumentTypeError(f"anchor sizes must be > 0: {text!r}")
    return sizes


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train", help="train a network (roigd, fcgn, faster-rcnn, cascade)",
        description="Train a network on a data set into a run folder (run.json, log.csv, curves.png, "
                    "latest.pt, best.pt; averaged.pt with --average-from). Start from a preset and change "
                    "single settings; --resume continues a stopped run exactly. Under `torchrun "
                    "--nproc_per_node N` the batch is shared over N processes (DDP: gloo on CPU, nccl on GPU).")
    add_data_args(parser, "data set folder; repeat to train on several (image ids become FOLDER/ID)", repeat=True)
    parser.add_argument("--model", choices=MODEL_KINDS, help="network (default: roigd)")
    parser.add_argument("--out", required=True, type=Path, help="run folder")
    parser.add_argument("--preset", choices=sorted(PRESETS), help="settings to start from (default: synth)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from latest.pt")
    parser.add_argument("--init", type=Path, metavar="CHECKPOINT",
                        help="fine-tune: start from this checkpoint's network, settings and classes "
                             "(new optimiser and schedule; the preset gives the training settings)")
    parser.add_argument("--split", help="training split (default: trainval for vmrd, iw-0-train otherwise)")
    parser.add_argument("--val-split", help="validation split (default: no validation)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device (default: cpu)")
    parser.add_argument("--steps", type=int,
                        help="optimiser steps of the whole run (with --resume: a new total, and the learning-rate "
                             "schedule of the steps left follows the new total, so a longer cosine restarts higher)")
    parser.add_argument("--epochs", type=float, help="epochs of the whole run (replaces --steps)")
    parser.add_argument("--batch-size", type=int, help="images per step over all processes")
    parser.add_argument("--micro-batch", type=int, help="images per forward pass (gradients averaged)")
    parser.add_argument("--lr", type=float, help="base learning rate")
    parser.add_argument("--warmup-steps", type=int, help="steps of linear learning-rate warm-up")
    parser.add_argument("--seed", type=int, help="random seed")
    parser.add_argument("--workers", type=int, help="data-loading processes per training process")
    parser.add_argument("--val-every", type=int, help="validate every N steps (0: only at the end)")
    parser.add_argument("--val-max-images", type=int,
                        help="validate on at most this many images (evenly spaced over the split)")
    parser.add_argument("--checkpoint-every", type=int, help="write latest.pt every N steps")
    parser.add_argument("--log-every", type=int, help="add a CSV row every N steps")
    parser.add_argument("--average-from", type=int, metavar="STEP",
                        help="also keep the mean of the weights after each step past STEP (0: the whole run; "
                             "stochastic weight averaging, beyond the paper) and write it to averaged.pt with each "
                             "latest.pt; evaluate and calibrate it like any checkpoint (default: off)")
    parser.add_argument("--no-augment", action="store_true", help="no photometric, flip or rotation changes")
    parser.add_argument("--no-val-score", action="store_true", help="validate by loss only (no scoring)")
    parser.add_argument("--agnostic-labels", action="store_true",
                        help="one class 'object' for every object (single-object data sets)")
    parser.add_argument("--backbone", choices=BACKBONES, help="ResNet depth")
    parser.add_argument("--weights", help="backbone weights: none, imagenet (needs the internet once) or a file")
    parser.add_argument("--input-mode", choices=INPUT_MODES, help="rgb, rgd or rgbd")
    parser.add_argument("--depth-encoding", choices=DEPTH_ENCODINGS,
                        help="depth channel: standardised per image (default) or height above the table")
    parser.add_argument("--min-size", type=int, help="shorter input side in pixels")
    parser.add_argument("--max-size", type=int, help="longest input side in pixels")
    parser.add_argument("--rpn-anchor-sizes", type=_anchor_sizes, metavar="PX,PX,...",
                        help="the RPN's anchor sides in input pixels, e.g. 48,96,192,384 (as many as the "
                             "checkpoint's with --init: the layers keep their shapes)")
    parser.add_argument("--grasp-anchor-size", type=float, metavar="PX",
                        help="side of the grasp head's square oriented anchors in input pixels (synth: 12)")
    parser.add_argument("--grasp-head-channels", type=int, metavar="N",
                        help="width of the grasp head's residual blocks (synth: 128); with --init a new width "
                             "gives a new grasp head (weights from --seed) on the checkpoint's other layers")
    parser.add_argument("--grasp-depth", action="store_const", const=True,
                        help="ROI-GD's grasp head also sees each ROI's height above the table, from the depth "
                             "image (beyond the paper; the data need depth, and so does the trained model at "
                             "inference); with --init its new branch starts at zero, so the head starts as the "
                             "checkpoint's")
    parser.add_argument("--grasp-fine", action="store_const", const=True,
                        help="ROI-GD's grasp head also sees each ROI's stride-8 backbone features (beyond the "
                             "paper; finer than C4's stride 16); with --init its new branch starts at zero, so the "
                             "head starts as the checkpoint's")
    parser.add_argument("--grasp-finer", action="store_const", const=True,
                        help="ROI-GD's grasp head also sees each ROI's stride-4 backbone features (beyond the "
                             "paper; with or without --grasp-fine); with --init its new branch starts at zero")
    parser.add_argument("--grasp-grid", type=int, metavar="N",
                        help="ROI-GD's grasp head works on an N x N grid of each ROI, C4 pooled again for it "
                             "(beyond the paper; default: the object head's 7 x 7); the head has no weights that "
                             "depend on it, so with --init it starts from the checkpoint's head on the new grid")
    parser.add_argument("--branch-lr-factor", "--height-lr-factor", type=float, metavar="F",
                        dest="branch_lr_factor",
                        help="with --grasp-depth, --grasp-fine or --grasp-finer: the new branches (which start at "
                             "zero) learn at "
                             "F x --lr (default 1)")
    parser.add_argument("--train-only", choices=TRAIN_ONLY,
                        help="train only this part (grasp-head: ROI-GD's or FCGN's grasp head; detector: the RPN "
                             "and object head of ROI-GD or Faster R-CNN, the backbone frozen, so ROI-GD's grasps on "
                             "any ROI stay the same; object-head: the box head and box predictor alone, the RPN "
                             "frozen too, so the proposals stay the same); the rest keeps its weights, e.g. when "
                             "fine-tuning with --init")
    parser.add_argument("--grasp-rank-weight", type=float,
                        help="weight of the grasp ranking loss (default 0: off, as in the paper)")
    parser.add_argument("--grasp-distill-weight", type=float, metavar="W",
                        help="with --init: also learn the --init checkpoint's grasp head outputs, with this weight "
                             "(default 0: off; e.g. for a narrower head from --grasp-head-channels)")
    parser.add_argument("--grasp-distill-flips", type=parse_test_flips, metavar="F",
                        help="with --grasp-distill-weight: the teacher's outputs averaged over the image and these "
                             "views of it, as --test-flips does at test time (none, mirrors, all or a comma list "
                             "of h, v, hv, t, ht, vt, hvt; one more backbone pass each, without gradients), so the "
                             "one-pass head learns the flip-averaged one (default: none)")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the result")
    parser.set_defaults(func=run)


def _changes(args: argparse.Namespace) -> tuple[dict, dict]:
    train = {field: getattr(args, arg) for arg, field in _TRAIN_FIELDS.items() if getattr(args, arg) is not None}
    if args.no_augment:
        train["augment"] = None
    if args.no_val_score:
        train["val_score"] = False
    if args.agnostic_labels:
        train["agnostic_labels"] = True
    model = {field: getattr(args, arg) for arg, field in _MODEL_FIELDS.items() if getattr(args, arg) is not None}
    if args.weights is not None:
        model["weights"] = None if args.weights.lower() == "none" else args.weights
    return model, train


def run(args: argparse.Namespace) -> int:
    from roigd.train.distributed import context_from_env
    from roigd.train.session import TrainRequest, run_training

    model_changes, train_changes = _changes(args)
    request = TrainRequest(data=tuple(args.data), fmt=args.format, out=args.out, model_kind=args.model,
                           preset=args.preset, resume=args.resume, init=args.init, split=args.split,
                           val_split=args.val_split,
                           device=args.device, model_changes=model_changes, train_changes=train_changes)
    result = run_training(request)
    if not context_from_env().is_main:
        return 0
    summary = {"run": str(result.run_dir), "step": result.step, "total_steps": result.total_steps,
               "images_per_s": result.images_per_s, "best_metric": result.best_metric,
               "best_step": result.best_step,
               "averaged": None if result.averaged is None else str(result.averaged),
               "validation": result.last_validation}
    if args.json:
        emit_json(summary)
    else:
        rows = [[k, v] for k, v in summary.items() if k != "validation"]
        rows += [[k, v] for k, v in result.last_validation.items()]
        print(format_table(["", "value"], rows))
    return 0

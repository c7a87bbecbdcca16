"""Options several commands share, spelled once: ``--data`` / ``--format``, ``--checkpoint``,
``--min-grasp-height``, the finger-room check, ``--test-flips`` and ``--rank``.

Imports no torch (parsers are built before any command runs).
"""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

from roigd.data.registry import FORMATS
from roigd.evaluation.metrics import RANKINGS
from roigd.model.config import GRASP_TEST_ROIS, TEST_FLIPS, TEST_MIRRORS, valid_flips
from roigd.model.inference_options import InferenceOptions
from roigd.robot.defaults import DEFAULT_MAX_BLOCKAGE, DEFAULT_OPENING_MARGIN

DEFAULT_CHECKPOINT_HELP = "checkpoint file (default: the shipped default model)"


def add_data_args(parser: argparse.ArgumentParser, data_help: str = "data set folder", repeat: bool = False) -> None:
    """``--data FOLDER`` (required; with ``repeat`` given once or more, a list) and ``--format F``."""
    if repeat:
        parser.add_argument("--data", required=True, type=Path, action="append", help=data_help)
    else:
        parser.add_argument("--data", required=True, type=Path, help=data_help)
    parser.add_argument("--format", required=True, choices=sorted(FORMATS), help="data set format")


def add_checkpoint_arg(parser: argparse.ArgumentParser, help: str = DEFAULT_CHECKPOINT_HELP,
                       required: bool = False) -> None:
    """``--checkpoint FILE`` (optional unless ``required``: the shipped default model otherwise)."""
    parser.add_argument("--checkpoint", required=required, type=Path, help=help)


def add_reach_arg(parser: argparse.ArgumentParser) -> None:
    """``--min-grasp-height M``: the reach check at inference (:mod:`roigd.model.reach`)."""
    parser.add_argument("--min-grasp-height", type=float, metavar="M",
                        help="pass over grasps whose centre lies less than M metres above the table, read from "
                             "the depth image (then needed), e.g. 0.006 for the synthetic gripper; "
                             "default: off, as in the paper")


def parse_test_flips(text: str) -> tuple[str, ...]:
    """``--test-flips`` value: ``none``, ``mirrors``, ``all`` or a comma list of views -> a tuple of views."""
    named = {"none": (), "mirrors": TEST_MIRRORS, "all": TEST_FLIPS}
    if text in named:
        return named[text]
    flips = tuple(part.strip() for part in text.split(","))
    if not valid_flips(flips):
        raise argparse.ArgumentTypeError(f"expected none, mirrors, all or distinct values of "
                                         f"{', '.join(TEST_FLIPS)} separated by commas, got {text!r}")
    return flips


def add_test_flips_arg(parser: argparse.ArgumentParser, note: str = "") -> None:
    """``--test-flips F`` and ``--box-test-flips F``: test-time flips of the grasp head and of the object head
    (:mod:`roigd.model.test_flips`)."""
    parser.add_argument("--test-flips", type=parse_test_flips, metavar="F",
                        help=f"average the grasp head over the image and its mirror images{note} (beyond the paper): "
                             "mirrors (h, v, hv), all (the seven), or a comma list of h (left-right), v (up-down), "
                             "hv (both), t, ht, vt, hvt (the same, then x and y swapped: quarter turns and "
                             "diagonal mirrors); one more backbone pass each; the objects stay those of the "
                             "image itself; default: the checkpoint's setting (off)")
    parser.add_argument("--box-test-flips", type=parse_test_flips, metavar="F",
                        help="the same for the object head (class scores and boxes, the proposals mirrored "
                             "with the image); the backbone passes are shared with --test-flips; default: the "
                             "checkpoint's setting (off)")


def add_grasp_roi_args(parser: argparse.ArgumentParser, note: str = "") -> None:
    """``--grasp-roi R`` and ``--test-rois M``: the ROIs ROI-GD's grasp head sees at inference
    (``ModelConfig.grasp_test_roi``; :mod:`roigd.model.roi_votes`)."""
    parser.add_argument("--grasp-roi", choices=GRASP_TEST_ROIS,
                        help=f"ROI-GD{note}: the ROI each object's grasps are found in: proposal (the paper: the "
                             "RPN proposal the object head scored) or box (beyond the paper: the object's refined "
                             "box); default: the checkpoint's setting (proposal)")
    parser.add_argument("--test-rois", type=_at_least_one, metavar="M",
                        help=f"ROI-GD{note} (beyond the paper): rank each object's grasps by the grasp head's "
                             "class scores averaged over M ROIs of it (its own ROI, the other of its proposal and "
                             "its refined box, then the proposals overlapping that box), each at the same place; "
                             "1: the paper's one ROI; default: the checkpoint's setting (1)")


def inference_options(args: argparse.Namespace) -> InferenceOptions:
    """The settings of inference a command was given (``--min-grasp-height``, :func:`add_test_flips_arg`,
    :func:`add_grasp_roi_args`); those it does not take, or was not given, stay None (the checkpoint's)."""
    return InferenceOptions(**{option.name: getattr(args, option.name, None) for option in fields(InferenceOptions)})


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def add_finger_room_args(parser: argparse.ArgumentParser, needs: str, cascade_note: str = "") -> None:
    """``--max-blockage M`` and ``--opening-margin M``: the finger-room check (:mod:`roigd.robot.finger_room`).

    needs: what the check needs, in the help; cascade_note: what it does to a cascade, if anything.
    """
    parser.add_argument("--max-blockage", type=float, metavar="M",
                        help=f"finger-room check (beyond the paper; default off; needs {needs}): put each object's "
                             "grasps whose fingers would come down on a surface more than M metres above their "
                             f"tips' target last{cascade_note}, e.g. {DEFAULT_MAX_BLOCKAGE:g} as the simulated robot")
    parser.add_argument("--opening-margin", type=float, metavar="M",
                        help="with --max-blockage: metres the gripper opens beyond a grasp's width "
                             f"(default {DEFAULT_OPENING_MARGIN:g})")


def add_rank_arg(parser: argparse.ArgumentParser) -> None:
    """``--rank {object,pair}``: how mAP with grasp ranks the detections (:mod:`roigd.evaluation.metrics`)."""
    parser.add_argument("--rank", choices=RANKINGS, default="object",
                        help="how mAP with grasp ranks the detections: object (default, the paper's: by "
                             "object score) or pair (by object score x top-1 grasp score, the confidence "
                             "that both are right); object mAP always ranks by object score")

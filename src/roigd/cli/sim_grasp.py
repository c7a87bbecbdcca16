"""``roigd sim-grasp``: the simulated robot experiment (detect, choose, execute, count)."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.args import add_checkpoint_arg
from roigd.cli.output import emit_json, format_table, percent
from roigd.robot.defaults import DEFAULT_MAX_BLOCKAGE, DEFAULT_MIN_HEIGHT, DEFAULT_OPENING_MARGIN


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "sim-grasp", help="simulated robot grasping benchmark (pybullet)",
        description="Build scenes in pybullet (one object alone, or a target among objects that touch or lie on "
                    "each other), render RGB-D, ask for the target's class (or, with --pick any, for any object), "
                    "detect, choose the grasp as the paper does, compute its 3-D pose and execute it with a simulated "
                    "gripper. Reports per class and in total the prediction success (the chosen grasp lies on the "
                    "target) and the grasp success (the target lifted at least 10 cm and held, nothing else "
                    "lifted).")
    parser.add_argument("--scenes", choices=("single", "multi"), default="single", help="scene kind (single)")
    parser.add_argument("--trials", type=int, default=80, help="number of trials (80)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (0)")
    add_checkpoint_arg(parser)
    parser.add_argument("--oracle", action="store_true",
                        help="use the labelled grasps instead of a network (validates the experiment itself)")
    parser.add_argument("--pick", choices=("target", "any"), default="target",
                        help="ask for the target's class (target, the paper's experiment) or take any object: "
                             "the grasp of the highest object score x grasp score, success when the object its "
                             "detection found is lifted alone (any)")
    parser.add_argument("--min-score", type=float,
                        help="grasp-score threshold of the paper's choice rule (0.5)")
    parser.add_argument("--no-fallback", action="store_true",
                        help="when no grasp of the target passes --min-score, count 'no grasp chosen' instead of "
                             "executing its best-scored grasp")
    parser.add_argument("--rule", choices=("centre", "score"),
                        help="which grasp above --min-score: closest to the object's centre (the paper's) or "
                             "the best-scored (centre)")
    parser.add_argument("--opening-margin", type=float, metavar="M",
                        help="metres added to the predicted opening before the approach "
                             f"(default {DEFAULT_OPENING_MARGIN:g})")
    parser.add_argument("--min-height", type=float, metavar="M",
                        help="skip grasps whose centre lies less than M metres above the floor "
                             f"(default {DEFAULT_MIN_HEIGHT:g}; 0: keep all)")
    parser.add_argument("--max-blockage", type=float, metavar="M",
                        help="skip grasps where the depth image shows a surface more than M metres above a "
                             f"finger tip's target inside that finger's footprint (default {DEFAULT_MAX_BLOCKAGE:g})")
    parser.add_argument("--no-blockage-check", action="store_true", help="do not check the fingers' footprints")
    parser.add_argument("--size", default="640x480", metavar="WxH", help="rendered image size (640x480)")
    parser.add_argument("--picture", type=Path, metavar="FILE.png", help="write a picture of the first trials")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device of the network (cpu)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.api import Detector
    from roigd.cli.synth import parse_size
    from roigd.errors import UsageError
    from roigd.robot.sim_grasp import SimGraspConfig, sim_grasp
    from roigd.viz import save_png

    width, height = parse_size(args.size)
    if args.no_blockage_check and args.max_blockage is not None:
        raise UsageError("--max-blockage and --no-blockage-check exclude each other")
    if args.pick == "any" and (args.min_score is not None or args.rule is not None or args.no_fallback):
        raise UsageError("--min-score, --rule and --no-fallback choose among the target's grasps; "
                         "--pick any takes the highest object score x grasp score")
    given = _given(args, "opening_margin", "min_height", "max_blockage", "min_score", "rule")
    if args.no_blockage_check:
        given["max_blockage"] = None
    config = SimGraspConfig(scenes=args.scenes, trials=args.trials, seed=args.seed, width=width, height=height,
                            oracle=args.oracle, pictures=6 if args.picture else 0,
                            fallback=not args.no_fallback, pick=args.pick, **given)
    config.validate()
    detector = None if args.oracle else Detector.load(args.checkpoint, device=args.device)
    result = sim_grasp(config, detector)
    if args.picture and result.picture is not None:
        save_png(args.picture, result.picture)
    summary = result.report.to_dict()
    if args.json:
        emit_json(summary)
        return 0
    rows = [(name, row["trials"], percent(row["prediction_success"]), percent(row["grasp_success"]))
            for name, row in summary["by_class"].items()]
    rows.append(("total", summary["trials"], percent(summary["prediction_success"]),
                 percent(summary["grasp_success"])))
    picked = "any object" if summary["pick"] == "any" else "a target class"
    print(f"sim-grasp: {summary['scenes']} scenes, {summary['mode']}, seed {summary['seed']}, asking for {picked}")
    print(format_table(["target" if summary["pick"] == "target" else "object picked", "trials",
                        "prediction success", "grasp success"], rows))
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items()))
    if summary["pick"] == "target":
        print(f"grasps executed below the score threshold {summary['min_score']} (best-scored fallback): "
              f"{summary['below_threshold']}")
    else:
        print(f"grasps executed scoring 0.5 or less: {summary['below_threshold']}")
    return 0


def _given(args: argparse.Namespace, *names: str) -> dict:
    """The options among ``names`` given on the command line (the others keep SimGraspConfig's defaults)."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}



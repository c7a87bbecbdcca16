"""The shipped ROI-GD against the shipped cascade on held-out synthetic sets, in one command.

Usage: python benchmarks/bench_heldout.py [--data-dir data] [--sets test,test-v2,seed21,single,single-v2]
                                           [--roigd CKPT] [--cascade models/cascade-synth.pt] [--resamples 1000]
                                           [--min-grasp-height 0.006] [--dense] [--label-draws N] [--json]

Makes each set that is not in ``--data-dir`` yet (``roigd synth``, the README's seeds: never used
in training), runs ``roigd eval`` with the default model (or ``--roigd``) and with the cascade (``--cascade``; the
shipped ``models/cascade-synth.pt`` follows the paper's closest-grasp rule; predictions files beside
the sets, in ``DATA_DIR/heldout-predictions/``, named by the checkpoint), and ``roigd compare``
on each pair. Prints one table (mAP with grasp and the lead with its 95% bootstrap interval,
found-object and top-1 grasp accuracy, and on masked sets the accuracy on objects whose box
centre another object covers), or with ``--json`` one JSON object. About 15 minutes for the
five sets on 2 CPU cores with the pair of 320 px, most of it making the sets (a second run reuses
them); the pair of 480 px (shipped since session 17) takes about twice as long in ``roigd eval``. With
``--label-draws N`` each set is also labelled N more times with its own settings from other random
candidates (``roigd synth-relabel --draw K`` into ``FOLDER-drawK``, or ``FOLDER-dense-drawK``; made
once) and ``roigd compare --labels`` averages over all of them: the labeller's luck, like the
choice of scenes, moves a lead by a few points.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from roigd.cli.output import format_table

REPO = Path(__file__).resolve().parents[1]
CASCADE = REPO / "models" / "cascade-synth.pt"

#: name -> (folder, `roigd synth` arguments); seeds as in the README, none used in training.
SETS: dict[str, tuple[str, list[str]]] = {
    "test": ("synth-test", ["--scenes", "300", "--seed", "2", "--overlap", "high"]),
    "test-v2": ("synth-test-v2", ["--scenes", "300", "--seed", "12", "--overlap", "high"]),
    "seed21": ("synth-aff21", ["--scenes", "600", "--seed", "21", "--overlap", "high"]),
    "val-multi": ("synth-val-multi", ["--scenes", "300", "--seed", "8", "--overlap", "high"]),
    "val41": ("synth-val41", ["--scenes", "300", "--seed", "41", "--overlap", "high"]),
    "single": ("synth-single", ["--scenes", "200", "--seed", "4", "--objects", "1-1", "--overlap", "none"]),
    "single-v2": ("synth-single-v2", ["--scenes", "200", "--seed", "11", "--objects", "1-1", "--overlap", "none"]),
    "single61": ("synth-single61", ["--scenes", "600", "--seed", "61", "--objects", "1-1", "--overlap", "none"]),
    "val-single": ("synth-val-single", ["--scenes", "500", "--seed", "7", "--objects", "1-1", "--overlap", "none"]),
}
DEFAULT_SETS = "test,test-v2,seed21,single,single-v2,single61"
ROWS = ("map_grasp", "found_grasp_accuracy", "grasp_accuracy", "covered_grasp_accuracy", "free_grasp_accuracy")


def roigd(*args: str) -> str:
    """Run ``python -m roigd ARGS`` (progress bars to our stderr); its stdout. Exits on failure."""
    done = subprocess.run([sys.executable, "-m", "roigd", *args], stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        sys.exit(f"bench_heldout: `roigd {' '.join(args)}` failed (exit {done.returncode})")
    return done.stdout


def _data_args(root: Path) -> list[str]:
    """The ``--data ... --format vmrd --split test`` arguments of a held-out set's folder."""
    return ["--data", str(root), "--format", "vmrd", "--split", "test"]


def _relabelled(root: Path, out: Path, *args: str) -> Path:
    """``out``: ``root`` relabelled by ``roigd synth-relabel ROOT OUT ARGS`` (made if missing)."""
    if not (out / "meta.json").is_file():
        print(f"relabelling {root} into {out}", file=sys.stderr)
        roigd("synth-relabel", str(root), str(out), *args, "--workers", "2")
    return out


def _label_draws(root: Path, judged: Path, draws: int, dense: bool) -> list[Path]:
    """``draws`` more labellings of ``root``'s scenes with ``judged``'s settings (module doc)."""
    if dense:
        settings: list[str] = []
    else:
        labels = json.loads((root / "meta.json").read_text())["labels"]
        settings = ["--label-tries", str(labels["tries_per_object"]), "--label-max", str(labels["max_per_object"])]
    return [_relabelled(root, judged.with_name(f"{judged.name}-draw{k}"), *settings, "--draw", str(k))
            for k in range(1, draws + 1)]


def _model_name(model: Path | None) -> str:
    """The name ROI-GD's predictions files carry: ``roigd`` for the default model, else the file's stem."""
    return "roigd" if model is None else model.stem


def heldout(name: str, data_dir: Path, resamples: int, cascade: Path = CASCADE,
            min_grasp_height: float | None = None, dense: bool = False, label_draws: int = 0,
            model: Path | None = None) -> dict:
    """Make set ``name`` if needed, evaluate ``model`` (None: the default model) and ``cascade`` on it and
    compare them
    (both with the reach check at ``min_grasp_height`` metres if given; with ``dense`` the predictions
    are judged against the set's dense labels, ``FOLDER-dense`` made by ``roigd synth-relabel`` if missing;
    with ``label_draws`` N against N more labellings too, see the module doc)."""
    folder, synth_args = SETS[name]
    root = data_dir / folder
    if not (root / "meta.json").is_file():
        print(f"making {root}", file=sys.stderr)
        roigd("synth", str(root), *synth_args, "--workers", "2", "--test-fraction", "1")
    out = data_dir / "heldout-predictions"
    out.mkdir(parents=True, exist_ok=True)
    data = _data_args(root)
    reach = [] if min_grasp_height is None else ["--min-grasp-height", str(min_grasp_height)]
    tag = "" if min_grasp_height is None else f"-reach{min_grasp_height:g}"
    roigd_preds = out / f"{_model_name(model)}-{name}{tag}.json"
    cascade_preds = out / f"{cascade.stem}-{name}{tag}.json"
    checkpoint = [] if model is None else ["--checkpoint", str(model)]
    roigd("eval", *checkpoint, *data, *reach, "--predictions", str(roigd_preds), "--json")
    roigd("eval", "--checkpoint", str(cascade), *data, *reach, "--predictions", str(cascade_preds), "--json")
    judged = _relabelled(root, data_dir / f"{folder}-dense") if dense else root
    others = [arg for path in _label_draws(root, judged, label_draws, dense) for arg in ("--labels", str(path))]
    compared = json.loads(roigd("compare", str(cascade_preds), str(roigd_preds), *_data_args(judged), *others,
                                "--resamples", str(resamples), "--json"))
    return {"set": name, "folder": str(judged), "images": compared["images"], "labellings": compared["labellings"],
            "metrics": compared["metrics"]}


def _cell(metric: dict | None) -> str:
    if metric is None or any(metric[k] is None for k in ("a", "b", "low", "high")):
        return "-"  # not on this set (no masks), or nothing to count (NaN: null in JSON)
    return (f"{100 * metric['b']:.1f} / {100 * metric['a']:.1f} "
            f"({100 * metric['difference']:+.1f}, {100 * metric['low']:+.1f}..{100 * metric['high']:+.1f})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=REPO / "data", help="where the sets are (made if missing)")
    parser.add_argument("--sets", default=DEFAULT_SETS, help=f"comma-separated, of {', '.join(SETS)}")
    parser.add_argument("--roigd", type=Path, metavar="CKPT",
                        help="the ROI-GD checkpoint (default: the shipped default model; predictions are "
                             "named by the file's stem, so give two checkpoints different names)")
    parser.add_argument("--cascade", type=Path, default=CASCADE, help="the cascade checkpoint to compare with")
    parser.add_argument("--resamples", type=int, default=1000, help="bootstrap draws of `roigd compare`")
    parser.add_argument("--min-grasp-height", type=float, metavar="M",
                        help="both models with the reach check (`roigd eval --min-grasp-height M`, e.g. 0.006)")
    parser.add_argument("--dense", action="store_true",
                        help="judge against the sets' dense labels (made into FOLDER-dense by `roigd synth-relabel`)")
    parser.add_argument("--label-draws", type=int, default=0, metavar="N",
                        help="also judge against N more labellings of each set from other random candidates "
                             "(`roigd synth-relabel --draw K`, made once) and average (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.label_draws < 0:
        parser.error(f"--label-draws must be 0 or more, got {args.label_draws}")
    names = [n.strip() for n in args.sets.split(",") if n.strip()]
    unknown = [n for n in names if n not in SETS]
    if unknown or not names:
        parser.error(f"--sets: unknown {', '.join(unknown) or '(none given)'}; known: {', '.join(SETS)}")
    for flag, path in (("--roigd", args.roigd), ("--cascade", args.cascade)):
        if path is not None and not path.is_file():
            parser.error(f"{flag}: {path} is not a file")
    if _model_name(args.roigd) == args.cascade.stem:
        parser.error(f"--roigd and --cascade have one name, {args.cascade.stem}: their predictions would share a file")
    results = [heldout(name, args.data_dir, args.resamples, args.cascade, args.min_grasp_height, args.dense,
                       args.label_draws, args.roigd) for name in names]
    if args.json:
        print(json.dumps({"roigd": "default model" if args.roigd is None else str(args.roigd),
                          "cascade": str(args.cascade),
                          "min_grasp_height": args.min_grasp_height, "dense": args.dense,
                          "label_draws": args.label_draws, "sets": results}))
        return 0
    rows = [[r["set"], r["images"], *(_cell(r["metrics"].get(m)) for m in ROWS)] for r in results]
    reach = "" if args.min_grasp_height is None else f", both with the reach check at {args.min_grasp_height:g} m"
    labels = (", dense labels" if args.dense else "") + (
        f", the mean over {args.label_draws + 1} labellings of each set" if args.label_draws else "")
    print(f"ROI-GD / cascade (ROI-GD - cascade, 95% of bootstrap draws), in %{reach}{labels}")
    print(format_table(["set", "images", "mAP with grasp", "found-object grasp acc.", "top-1 grasp acc.",
                        "covered centre: grasp acc.", "other found: grasp acc."], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Build the paper's baseline from separately trained parts.

The paper trains its baseline's two networks apart: Faster R-CNN for objects,
FCGN for grasps. :func:`combine_cascade` puts a detector (a ``faster-rcnn``
checkpoint, or the ``detector`` of a ``cascade``) and a grasper (an ``fcgn``
checkpoint, or the ``grasper`` of a ``cascade``) into one ``cascade``
checkpoint that ``roigd eval`` / ``predict`` / ``bench`` read like any other.
A cascade trained in one run is the same thing: its two parts share no
weights and their losses are summed, so each part learns as if alone.

The two model configs must agree on everything but the grasp-training fields
(``GRASP_TRAINING_FIELDS``, which only shape FCGN's loss); the result takes
the grasper's values there. The label map is the detector's (FCGN is
class-agnostic).
"""

from __future__ import annotations

from pathlib import Path

from roigd.errors import DataError, UsageError
from roigd.model.config import ModelConfig, first_difference
from roigd.train.checkpoint import Checkpoint, load_checkpoint, model_from_checkpoint, save_checkpoint

#: Model-config fields that only change how the grasp head is trained.
GRASP_TRAINING_FIELDS = ("grasp_positive_angle", "grasp_hard_negative_ratio", "grasp_ignore_near",
                         "grasp_positive_iou", "grasp_loss_weight", "grasp_reg_weight")

#: Model-config fields in which two fine-tunes of one network may differ and still be one network (a weight
#: average, :mod:`roigd.train.average`; an ensemble, :mod:`roigd.train.ensemble`): training and calibration only.
TRAINING_ONLY_FIELDS = (*GRASP_TRAINING_FIELDS, "grasp_rank_weight", "grasp_distill_weight", "grasp_distill_flips",
                        "grasp_score_calibration")

#: The parts of a cascade: network kind and state-dict key prefix.
PARTS = {"detector": ("faster-rcnn", "detector."), "grasper": ("fcgn", "grasper.")}


def part_state(checkpoint: Checkpoint, part: str, path: Path) -> dict:
    """The state dict of ``part`` ("detector" / "grasper") from a single-part or cascade checkpoint."""
    kind, prefix = PARTS[part]
    if checkpoint.model_kind == kind:
        return dict(checkpoint.model)
    if checkpoint.model_kind == "cascade":
        return {key[len(prefix):]: value for key, value in checkpoint.model.items() if key.startswith(prefix)}
    raise DataError(path, f"a {checkpoint.model_kind} checkpoint has no {part}; give a {kind} or cascade checkpoint")


def _merged_config(detector: dict, grasper: dict, grasper_path: Path) -> ModelConfig:
    differ = first_difference(detector, grasper, ignore=GRASP_TRAINING_FIELDS)
    if differ is not None:
        name, det_value, grasp_value = differ
        raise UsageError(f"{grasper_path}: model config differs from the detector's in {name} "
                         f"({grasp_value!r} against {det_value!r}); the two parts must share it")
    det, grasp = ModelConfig.from_dict(detector).to_dict(), ModelConfig.from_dict(grasper).to_dict()
    return ModelConfig.from_dict({**det, **{name: grasp[name] for name in GRASP_TRAINING_FIELDS}})


def combine_cascade(detector_path: str | Path, grasper_path: str | Path, target: str | Path,
                    grasp_thresh: float | None = None) -> Checkpoint:
    """Write a ``cascade`` checkpoint of a detector and a grasper to ``target``; returns it.

    grasp_thresh: the cascade's ``cascade_grasp_thresh`` (FCGN grasps with a
    graspable score above it are candidates); None keeps the grasper's
    config value (the paper's 0.25 unless changed). It depends on how FCGN's
    scores are spread, so choose it on held-out images, not the test set.

    The result is checked by rebuilding the network and loading its weights
    before it is written (atomically). Its ``step`` is the larger of the two
    parts' steps; ``metrics`` records both (``detector_step``,
    ``grasper_step``) and the source files.
    """
    detector_path, grasper_path = Path(detector_path), Path(grasper_path)
    det, grasp = load_checkpoint(detector_path), load_checkpoint(grasper_path)
    state = {**{f"detector.{k}": v for k, v in part_state(det, "detector", detector_path).items()},
             **{f"grasper.{k}": v for k, v in part_state(grasp, "grasper", grasper_path).items()}}
    config = _merged_config(det.model_config, grasp.model_config, grasper_path)
    if grasp_thresh is not None:
        if not 0.0 <= float(grasp_thresh) < 1.0:
            raise UsageError(f"the grasp threshold must be in [0, 1), got {grasp_thresh}")
        config = config.replace(cascade_grasp_thresh=float(grasp_thresh))
    combined = Checkpoint(model_kind="cascade", model_config=config.to_dict(), label_map=det.label_map,
                          step=max(det.step, grasp.step), model=state,
                          metrics={"detector_step": det.step, "grasper_step": grasp.step,
                                   "detector": str(detector_path), "grasper": str(grasper_path)})
    model_from_checkpoint(combined, source=grasper_path)
    save_checkpoint(target, combined)
    return combined

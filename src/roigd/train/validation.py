"""Periodic validation: mean losses on a validation split and, optionally, scores.

Values are named ``val_loss``, ``val_loss_<part>`` and, when scored,
``val_grasp_accuracy``, ``val_map_grasp``, ``val_map_object`` (fractions).
The validation loss is computed with the network in training mode (it only
returns losses there) under ``no_grad``, with batch-norm statistics frozen
and a fixed torch seed, so validating changes nothing the training sees.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.utils.data import DataLoader

from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import GraspTorchDataset, collate
from roigd.errors import DataError
from roigd.evaluation.scoring import score
from roigd.train.evaluate import predict
from roigd.train.history import loss_column
from roigd.train.run_dir import RunSpec

_VAL_SEED = 20190831
_HEADLINES = ("val_map_grasp", "val_grasp_accuracy")
"""The values that pick the best checkpoint, first present first."""

_DETECTOR_HEADLINES = ("val_map_object",)
"""The same for ``faster-rcnn``, which predicts no grasps (its grasp values are always 0)."""


def _check_classes(dataset: GraspDataset, spec: RunSpec) -> None:
    if spec.label_map.agnostic:
        return
    known = set(spec.label_map.names)
    for i in range(len(dataset)):
        unknown = sorted(set(dataset.annotation(i).class_names) - known)
        if unknown:
            raise DataError(dataset.root, f"validation image {dataset.ids[i]!r} has class {unknown[0]!r}, "
                                          "which the training split does not have")


def spread_ids(ids: list[str], count: int) -> list[str]:
    """``count`` of ``ids`` evenly spaced from the first (all of them if there are no more), so that
    a validation subset of several joined folders draws from each in proportion."""
    if count >= len(ids):
        return list(ids)
    return [ids[int(k * len(ids) / count)] for k in range(count)]


class Validator:
    """Validates a network on ``val_max_images`` images of ``dataset``, evenly spaced (:func:`spread_ids`)."""

    def __init__(self, spec: RunSpec, dataset: GraspDataset, device: torch.device) -> None:
        cfg = spec.train_config
        self.data = dataset.subset(spread_ids(dataset.ids, cfg.val_max_images))
        _check_classes(self.data, spec)
        config = spec.model_config
        mode = config.input_mode
        self.loss_set = GraspTorchDataset(self.data, spec.label_map, mode, keep_depth=config.grasp_depth)
        self.predict_set = GraspTorchDataset(self.data, spec.label_map, mode, with_targets=False,
                                             keep_depth=config.needs_depth)
        self.batch_size = cfg.micro_batch or cfg.batch_size
        self.device = device
        self.scoring = cfg.val_score
        self.headlines = _DETECTOR_HEADLINES if spec.model_kind == "faster-rcnn" else _HEADLINES

    @torch.no_grad()
    def losses(self, model: nn.Module) -> dict[str, float]:
        """Mean losses per batch over the validation images."""
        model.train()
        for module in model.modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm):
                module.eval()
        rng = torch.get_rng_state()
        torch.manual_seed(_VAL_SEED)
        sums: dict[str, float] = {}
        batches = 0
        loader = DataLoader(self.loss_set, batch_size=self.batch_size, shuffle=False, collate_fn=collate)
        for images, targets in loader:
            losses = model([im.to(self.device) for im in images],
                           [{k: v.to(self.device) for k, v in t.items()} for t in targets])
            sums["val_loss"] = sums.get("val_loss", 0.0) + float(sum(losses.values()))
            for name, value in losses.items():
                key = loss_column(name, prefix="val_")
                sums[key] = sums.get(key, 0.0) + float(value)
            batches += 1
        torch.set_rng_state(rng)
        model.train()
        return {k: v / max(1, batches) for k, v in sums.items()}

    def scores(self, model: nn.Module) -> dict[str, float]:
        """Scores of the network's predictions (what ``roigd score`` would print)."""
        predictions = predict(model, self.predict_set, batch_size=self.batch_size, device=self.device,
                              progress=False)
        result = score(self.data, {p.image_id: p for p in predictions}).to_dict()
        return {f"val_{k}": float(result[k]) for k in ("grasp_accuracy", "map_grasp", "map_object")
                if result.get(k) is not None}

    def run(self, model: nn.Module, note: Callable[[str], None] = print) -> dict[str, float]:
        """Losses, and scores while scoring works (a DataError turns scoring off, with a note)."""
        values = self.losses(model)
        if self.scoring:
            try:
                values.update(self.scores(model))
            except DataError as exc:
                self.scoring = False
                note(f"validation scoring turned off: {exc}")
        return values

    def headline(self, values: dict[str, float]) -> tuple[str, float | None]:
        """The value that picks the best checkpoint (higher is better): mAP with grasp (grasp
        accuracy for single-object data), object mAP for a ``faster-rcnn``, else minus the loss."""
        for name in self.headlines:
            if name in values and values[name] == values[name]:
                return name, values[name]
        if "val_loss" in values:
            return "-val_loss", -values["val_loss"]
        return "none", None

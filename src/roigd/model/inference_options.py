"""Settings of inference that a trained network may run with instead of its checkpoint's own.

Each is a field of :class:`~roigd.model.config.ModelConfig` that changes what a
network predicts, never its weights, and none is used in training:

=================  ======================  =============================================
option             ``ModelConfig`` field   meaning
=================  ======================  =============================================
min_grasp_height   ``grasp_min_height``    metres, the reach check (:mod:`roigd.model.reach`)
test_flips         ``grasp_test_flips``    the grasp head's test-time flips (:mod:`roigd.model.test_flips`)
box_test_flips     ``box_test_flips``      the same for the object head
test_rois          ``grasp_test_rois``     ROIs per detection whose votes rank its grasps (:mod:`roigd.model.roi_votes`)
grasp_roi          ``grasp_test_roi``      the ROI ROI-GD's grasp head sees (``proposal`` or ``box``)
=================  ======================  =============================================

:class:`InferenceOptions` holds them in one place, so that ``roigd eval``,
``predict``, ``bench``, ``calibrate`` and :meth:`roigd.api.Detector.load` map
them onto the config, and report the ones in use, the same way. The option
names are also :meth:`roigd.api.Detector.load`'s keywords and the commands'
argument names (``--min-grasp-height`` is ``min_grasp_height``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from roigd.model.config import ModelConfig

CONFIG_FIELDS = {"min_grasp_height": "grasp_min_height", "test_flips": "grasp_test_flips",
                 "box_test_flips": "box_test_flips", "test_rois": "grasp_test_rois", "grasp_roi": "grasp_test_roi"}
"""Each option's field of :class:`ModelConfig`."""


@dataclass(frozen=True)
class InferenceOptions:
    """Settings of inference (see the module docstring); None: keep the checkpoint's.

    min_grasp_height: metres, or None. test_flips, box_test_flips: views of
    :data:`roigd.model.config.TEST_FLIPS` (``()``: off). test_rois: >= 1
    (1: off). grasp_roi: ``"proposal"`` (the paper) or ``"box"``. Values are
    validated when applied (:meth:`ModelConfig.replace`: UsageError if bad).
    """

    min_grasp_height: float | None = None
    test_flips: tuple[str, ...] | None = None
    box_test_flips: tuple[str, ...] | None = None
    test_rois: int | None = None
    grasp_roi: str | None = None

    def changes(self) -> dict[str, Any] | None:
        """The config fields these options set (``ModelConfig.replace`` keywords); None when none is set."""
        changes: dict[str, Any] = {}
        for option in fields(self):
            value = getattr(self, option.name)
            if value is not None:
                changes[CONFIG_FIELDS[option.name]] = _plain(option.name, value)
        return changes or None

    def applied_to(self, config: ModelConfig) -> ModelConfig:
        """``config`` with these options set (unchanged where an option is None)."""
        changes = self.changes()
        return config if changes is None else config.replace(**changes)

    @classmethod
    def in_use(cls, config: ModelConfig) -> InferenceOptions:
        """The options a network of ``config`` runs with (every one set)."""
        return cls(**{option: getattr(config, name) for option, name in CONFIG_FIELDS.items()})

    def to_dict(self) -> dict[str, Any]:
        """JSON-able values, keyed by option (flips as lists)."""
        return {option.name: _json(getattr(self, option.name)) for option in fields(self)}


def _plain(option: str, value: Any) -> Any:
    if option in ("test_flips", "box_test_flips"):
        return tuple(value)
    if option == "test_rois":
        return int(value)
    return value


def _json(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value

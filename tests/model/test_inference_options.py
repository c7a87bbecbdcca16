"""InferenceOptions: the settings of inference, mapped onto ModelConfig and read back the same way everywhere."""

from __future__ import annotations

from dataclasses import fields

import pytest

from roigd.cli.args import inference_options
from roigd.cli.main import build_parser
from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.inference_options import CONFIG_FIELDS, InferenceOptions

SET = InferenceOptions(min_grasp_height=0.006, test_flips=("h", "v"), box_test_flips=("hv",), test_rois=3,
                       grasp_roi="box")


def test_nothing_set_changes_nothing():
    config = ModelConfig()
    assert InferenceOptions().changes() is None
    assert InferenceOptions().applied_to(config) is config


def test_each_option_sets_its_config_field():
    assert set(CONFIG_FIELDS) == {f.name for f in fields(InferenceOptions)}
    assert set(CONFIG_FIELDS.values()) <= {f.name for f in fields(ModelConfig)}
    assert SET.changes() == {"grasp_min_height": 0.006, "grasp_test_flips": ("h", "v"), "box_test_flips": ("hv",),
                             "grasp_test_rois": 3, "grasp_test_roi": "box"}
    assert InferenceOptions(test_flips=()).changes() == {"grasp_test_flips": ()}  # () turns flips off: not None
    assert InferenceOptions(test_flips=["h"]).changes() == {"grasp_test_flips": ("h",)}


def test_applied_options_are_the_ones_in_use():
    config = SET.applied_to(ModelConfig())
    assert config.grasp_test_roi == "box" and config.grasp_test_rois == 3 and config.grasp_min_height == 0.006
    assert InferenceOptions.in_use(config) == SET
    assert InferenceOptions.in_use(ModelConfig()) == InferenceOptions(None, (), (), 1, "proposal")
    kept = InferenceOptions(grasp_roi="proposal").applied_to(config)  # the options not given keep the config's
    assert InferenceOptions.in_use(kept) == InferenceOptions(0.006, ("h", "v"), ("hv",), 3, "proposal")


def test_to_dict_is_json_able():
    assert SET.to_dict() == {"min_grasp_height": 0.006, "test_flips": ["h", "v"], "box_test_flips": ["hv"],
                             "test_rois": 3, "grasp_roi": "box"}


@pytest.mark.parametrize("bad", [InferenceOptions(grasp_roi="whole"), InferenceOptions(test_rois=0),
                                 InferenceOptions(test_flips=("x",)), InferenceOptions(min_grasp_height=0.5)])
def test_bad_values_are_refused_when_applied(bad):
    with pytest.raises(UsageError, match="model config"):
        bad.applied_to(ModelConfig())


def test_the_command_lines_options():
    parser = build_parser()
    given = parser.parse_args(["eval", "--data", "d", "--format", "vmrd", "--min-grasp-height", "0.006",
                               "--test-flips", "mirrors", "--grasp-roi", "box", "--test-rois", "2"])
    assert inference_options(given) == InferenceOptions(0.006, ("h", "v", "hv"), None, 2, "box")
    assert inference_options(parser.parse_args(["eval", "--data", "d", "--format", "vmrd"])) == InferenceOptions()
    bench = parser.parse_args(["bench", "--detector", "--test-flips", "h"])  # bench has no --min-grasp-height
    assert inference_options(bench) == InferenceOptions(test_flips=("h",))


def test_the_options_are_detector_loads_keywords():
    """The commands pass ``**asdict(options)`` to ``Detector.load``: every option must be one of its keywords."""
    import inspect

    from roigd.api import Detector

    assert {f.name for f in fields(InferenceOptions)} <= set(inspect.signature(Detector.load).parameters)

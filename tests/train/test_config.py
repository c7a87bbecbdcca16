"""Train configs, presets and learning-rate schedules."""

from __future__ import annotations

import math

import pytest

from roigd.errors import UsageError
from roigd.train.config import TrainConfig
from roigd.train.distributed import DistContext, step_keys, step_slots
from roigd.train.presets import PRESETS, get_preset
from roigd.train.schedule import LRFactor


def test_train_config_round_trips_and_validates():
    config = TrainConfig(lr_milestones=(0.5, 0.8), micro_batch=2)
    assert TrainConfig.from_dict(config.to_dict()) == config
    assert TrainConfig.from_dict(TrainConfig(augment=None).to_dict()).augment is None
    assert TrainConfig(epochs=2.5, batch_size=4).total_steps(10) == 7
    for bad in (dict(lr_schedule="wild"), dict(batch_size=0), dict(micro_batch=3), dict(lr=0.0)):
        with pytest.raises(UsageError):
            TrainConfig(**bad)
    with pytest.raises(UsageError, match="unknown field"):
        TrainConfig.from_dict({"lr": 0.1, "colour": "red"})
    older = {**TrainConfig().to_dict(), "height_lr_factor": 10.0}  # a run of session 35
    del older["branch_lr_factor"]
    assert TrainConfig.from_dict(older).branch_lr_factor == 10.0
    with pytest.raises(UsageError, match="branch_lr_factor must be > 0"):
        TrainConfig(branch_lr_factor=0.0)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_build(name):
    preset = get_preset(name)
    assert preset.train.lr > 0 and preset.model.min_size >= 320
    assert preset.train.momentum == 0.9


def test_paper_presets_follow_the_paper():
    vmrd, cornell, synth = get_preset("vmrd"), get_preset("cornell"), get_preset("synth")
    assert vmrd.model.backbone == "resnet101" and vmrd.model.min_size == 600 and vmrd.train.lr == 0.002
    assert cornell.model.min_size == 800 and cornell.train.agnostic_labels and cornell.train.lr_decay == 0.0002
    assert get_preset("jacquard").model.input_mode == "rgd"
    assert synth.model.backbone == "efficientnet_lite0" and synth.model.weights == "imagenet"
    assert synth.model.roi_batch_size_per_image == 64 and synth.model.resolved_mean_std == ((0.5,) * 3, (0.5,) * 3)
    with pytest.raises(UsageError, match="unknown preset"):
        get_preset("nope")


def test_lr_schedules():
    def factor(**changes):
        config = TrainConfig(warmup_steps=10, warmup_factor=0.1, **changes)
        return LRFactor.from_config(config, 100)
    step = factor(lr_schedule="step", lr_milestones=(0.5, 0.75), lr_gamma=0.1)
    assert step(0) == pytest.approx(0.1) and step(5) == pytest.approx(0.55) and step(10) == 1.0
    assert step(49) == 1.0 and step(50) == pytest.approx(0.1) and step(80) == pytest.approx(0.01)
    cosine = factor(lr_schedule="cosine")
    assert cosine(50) == pytest.approx(0.5) and cosine(100) == pytest.approx(0.0, abs=1e-12)
    inverse = factor(lr_schedule="inverse", lr_decay=0.01)
    assert inverse(50) == pytest.approx(1 / 1.5)
    assert factor(lr_schedule="constant")(99) == 1.0
    assert not math.isnan(cosine(1000))


def test_step_keys_share_a_step_between_processes():
    one = step_keys(seed=1, step=7, batch_size=4, num_images=5, slots=step_slots(4, DistContext()))
    halves = [step_keys(1, 7, 4, 5, step_slots(4, DistContext(rank=r, world_size=2))) for r in range(2)]
    assert halves[0] + halves[1] == one
    assert len({k.seed for k in one}) == 4
    epoch = [k.index for s in range(5) for k in step_keys(1, s, 1, 5, range(1))]
    assert sorted(epoch) == list(range(5))
    with pytest.raises(UsageError, match="multiple"):
        step_slots(3, DistContext(rank=0, world_size=2))
